//! `lfdrr bake --shard I/N` and `lfdrr bake --finish`: shards started at once into one store,
//! finished, are byte-identical to a bake in one process; a missing or damaged block is named
//! and rebaked by its shard alone; a shard of other settings is refused.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::path::Path;

use common::{lfdrr, run_status as run};

/// `lfdrr bake` of a fixed small 2PP layout in blocks of 4000 rays (15 blocks) to `out`.
fn bake(ct: &Path, out: &Path, extra: &[&str]) -> std::process::Command {
    let mut cmd = lfdrr();
    cmd.args(["bake", "--ct"]).arg(ct);
    cmd.args([
        "--z-st",
        "-60",
        "--z-uv",
        "60",
        "--st-step",
        "12",
        "--uv-step",
        "12",
    ]);
    cmd.args(["--sample", "u16", "--block-samples", "4000"]);
    cmd.args(extra).arg("--out").arg(out);
    cmd
}

#[test]
fn shards_at_once_then_finish_equal_one_bake() {
    let d = common::scratch("shards", "equal");
    let ct = common::thorax_mha(&d);
    let one = d.join("one.zarr");
    let (ok, err) = run(&mut bake(&ct, &one, &[]));
    assert!(ok, "{err}");

    // Three shards started at once: they create the store together.
    let sharded = d.join("sharded.zarr");
    let children: Vec<_> = (1..=3)
        .map(|i| {
            bake(&ct, &sharded, &["--shard", &format!("{i}/3")])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("lfdrr runs")
        })
        .collect();
    let mut said = String::new();
    for c in children {
        let out = c.wait_with_output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{text}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        said += &text;
    }
    assert_eq!(said.matches("baked 5 blocks").count(), 3, "{said}");
    assert!(!sharded.exists(), "a shard never finishes the store");

    // A block lost (its chunk removed) is named by --finish and rebaked by its shard alone.
    let chunk = sharded.with_extension("zarr.partial").join("samples/c/7/0");
    std::fs::remove_file(&chunk).unwrap();
    let out = lfdrr()
        .args(["bake", "--finish"])
        .arg(&sharded)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("1 of 15 blocks missing") && err.contains("[7]"),
        "{err}"
    );
    // Block 7 is shard 2's (7 mod 3 = 1).
    let out = bake(&ct, &sharded, &["--shard", "2/3"]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("baked 1 blocks") && text.contains("--finish"),
        "{text}"
    );

    let out = lfdrr()
        .args(["bake", "--finish"])
        .arg(&sharded)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("finished") && text.contains("15 blocks"),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (a, b) = (common::files(&one), common::files(&sharded));
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>(),
        "the same files"
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs");
    }
    // Finishing again verifies and says so.
    let out = lfdrr()
        .args(["bake", "--finish"])
        .arg(&sharded)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("already finished"),
        "{text}"
    );
}

#[test]
fn shards_of_another_bake_and_bad_shards_are_refused() {
    let d = common::scratch("shards", "refused");
    let ct = common::thorax_mha(&d);
    let store = d.join("f.zarr");
    let (ok, err) = run(&mut bake(&ct, &store, &["--shard", "1/2"]));
    assert!(ok, "{err}");
    let (ok, err) = run(&mut bake(
        &ct,
        &store,
        &["--shard", "2/2", "--step", "0.25"],
    ));
    assert!(
        !ok && err.contains("shard 2/2") && err.contains("another bake's") && err.contains("bake"),
        "{err}"
    );
    for (shard, words) in [
        ("0/2", "1 <= I <= N"),
        ("3/2", "1 <= I <= N"),
        ("2", "is not I/N"),
    ] {
        let (ok, err) = run(&mut bake(&ct, &store, &["--shard", shard]));
        assert!(!ok && err.contains(words), "{shard}: {err}");
    }
    let (ok, err) = run(&mut bake(
        &ct,
        &store,
        &["--shard", "2/2", "--mode", "overwrite"],
    ));
    assert!(
        !ok && err.contains("cannot bake with mode overwrite"),
        "{err}"
    );
    let (ok, err) = run(lfdrr().args(["bake", "--finish"]).arg(d.join("none.zarr")));
    assert!(!ok && err.contains("no unfinished bake"), "{err}");
    let (ok, err) = run(lfdrr()
        .args(["bake", "--finish"])
        .arg(&store)
        .arg("--ct")
        .arg(&ct));
    assert!(!ok && err.contains("--finish"), "{err}");
}
