//! Light-field store (Zarr v3): round trips per sample type, interrupted bakes that resume to
//! the identical store, and every damaged or mismatched store refused with an error naming the
//! file. The last test has zarr-python read a store. No GPU needed.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use lfdrr::lightfield::store::{self, SampleType, StoreLayout, StoreMode, StoreWriter};
use serde_json::json;

/// A fresh, empty scratch directory for one test.
fn scratch(name: &str) -> common::Scratch {
    common::scratch("store", name)
}

/// Ragged blocks (one empty, one all-zero), a few windows, attributes with a scale.
fn layout(sample_type: SampleType) -> StoreLayout {
    StoreLayout {
        sample_type,
        windows: vec![
            [0, 0, 0, 2, 3],
            [6, 1, 2, 3, 3],
            [15, -4, 7, 1, 5],
            [20, 9, 9, 1, 0],
        ],
        blocks: vec![(0, 5), (5, 5), (5, 17), (17, 20), (20, 26)],
        attributes: json!({"scale": 0.5, "ct_hash": "abc123", "planes": [1.0, -2.5]}),
    }
}

/// Little-endian samples of block `b` (block 0 is all zeros: its chunk must still be written).
fn block_bytes(t: SampleType, l: &StoreLayout, b: usize) -> Vec<u8> {
    let (s, e) = l.blocks[b];
    let mut out = Vec::new();
    for i in s..e {
        let x = if b == 0 { 0.0 } else { i as f32 * 0.25 - 3.0 };
        match t {
            SampleType::F32 => out.extend_from_slice(&x.to_le_bytes()),
            SampleType::F16 => out.extend_from_slice(&half::f16::from_f32(x).to_le_bytes()),
            SampleType::U16 => out.extend_from_slice(&((i * 2477 % 65536) as u16).to_le_bytes()),
        }
    }
    out
}

fn all_bytes(t: SampleType, l: &StoreLayout) -> Vec<u8> {
    (0..l.blocks.len())
        .flat_map(|b| block_bytes(t, l, b))
        .collect()
}

/// Bakes `l` uninterrupted into `path`.
fn bake(path: &Path, l: &StoreLayout) {
    let (w, todo) = StoreWriter::create_or_resume(path, l, StoreMode::Create).unwrap();
    assert_eq!(todo, (0..l.blocks.len()).collect::<Vec<_>>());
    for &b in &todo {
        w.write_block(b, &block_bytes(l.sample_type, l, b)).unwrap();
    }
    w.finish().unwrap();
}

fn partial(path: &Path) -> PathBuf {
    PathBuf::from(format!("{}.partial", path.display()))
}

fn chunk(path: &Path, b: usize) -> PathBuf {
    path.join(format!("samples/c/{b}/0"))
}

/// Every file under `dir`, relative path -> contents.
fn tree(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

fn flip_byte(file: &Path, at: usize) {
    let mut bytes = std::fs::read(file).unwrap();
    let at = at.min(bytes.len() - 1);
    bytes[at] ^= 0x5a;
    std::fs::write(file, bytes).unwrap();
}

fn err_text<T: std::fmt::Debug>(r: lfdrr::Result<T>) -> String {
    let e = r.expect_err("expected an error").to_string();
    eprintln!("ERR: {e}");
    e
}

#[test]
fn round_trip_each_sample_type() {
    let dir = scratch("roundtrip");
    for t in [SampleType::F32, SampleType::F16, SampleType::U16] {
        assert_eq!(t.name().parse::<SampleType>().unwrap(), t);
        let l = layout(t);
        let path = dir.join(format!("{}.zarr", t.name()));
        bake(&path, &l);
        assert!(!partial(&path).exists(), "PATH.partial renamed away");

        let f = store::open(&path).unwrap();
        assert_eq!(f.sample_type, t);
        assert_eq!(f.windows, l.windows);
        assert_eq!(f.blocks, l.blocks);
        assert_eq!(f.samples.len(), 26 * t.bytes());
        assert_eq!(f.samples, all_bytes(t, &l), "{t}");
        assert!(f.bytes_on_disk > 0);
        assert_eq!(f.attributes["scale"], json!(0.5));
        assert_eq!(f.attributes["planes"], json!([1.0, -2.5]));
        assert_eq!(f.attributes["format"], json!("lfdrr-lightfield-2"));
        assert_eq!(
            f.attributes["lfdrr_version"],
            json!(env!("CARGO_PKG_VERSION"))
        );
        assert_eq!(f.attributes["sample_type"], json!(t.name()));
        assert_eq!(store::read_attributes(&path).unwrap(), f.attributes);
    }
    assert!("f64".parse::<SampleType>().is_err());
}

#[test]
fn empty_field_round_trips() {
    let dir = scratch("empty");
    let path = dir.join("e.zarr");
    let l = StoreLayout {
        sample_type: SampleType::F16,
        windows: vec![],
        blocks: vec![],
        attributes: json!({}),
    };
    bake(&path, &l);
    let f = store::open(&path).unwrap();
    assert!(f.samples.is_empty() && f.windows.is_empty() && f.blocks.is_empty());
}

#[test]
fn many_windows_span_several_table_chunks() {
    let dir = scratch("bigtable");
    let path = dir.join("w.zarr");
    let n = 65536 * 2 + 17;
    let l = StoreLayout {
        sample_type: SampleType::U16,
        windows: (0..n as i64).map(|i| [i, i % 7, -i, 1, 1]).collect(),
        blocks: vec![(0, n as u64 / 2), (n as u64 / 2, n as u64)],
        attributes: json!({"scale": 1e-3}),
    };
    bake(&path, &l);
    let f = store::open(&path).unwrap();
    assert_eq!(f.windows, l.windows);
    assert_eq!(f.samples, all_bytes(SampleType::U16, &l));
}

#[test]
fn interrupted_bake_resumes_to_identical_store() {
    let dir = scratch("resume");
    let l = layout(SampleType::F32);
    let reference = dir.join("ref.zarr");
    bake(&reference, &l);

    let path = dir.join("lf.zarr");
    let (w, todo) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    assert_eq!(todo, vec![0, 1, 2, 3, 4]);
    w.write_block(0, &block_bytes(l.sample_type, &l, 0))
        .unwrap();
    w.write_block(2, &block_bytes(l.sample_type, &l, 2))
        .unwrap();
    drop(w); // the kill
    assert!(partial(&path).is_dir() && !path.exists());
    // A write killed before its rename leaves a temp file, no chunk.
    std::fs::create_dir_all(partial(&path).join("samples/c/3")).unwrap();
    std::fs::write(partial(&path).join("samples/c/3/0.999.lfdrr-tmp"), b"torn").unwrap();

    let (w, todo) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    assert_eq!(todo, vec![1, 3, 4], "exactly the missing blocks");
    w.write_block(1, &block_bytes(l.sample_type, &l, 1))
        .unwrap();
    w.write_block(3, &block_bytes(l.sample_type, &l, 3))
        .unwrap();
    drop(w); // killed again

    // Damage a chunk that was written: the resume must rewrite it.
    flip_byte(&chunk(&partial(&path), 2), 9);
    let (w, todo) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    assert_eq!(todo, vec![2, 4], "the damaged chunk and the missing one");
    // finish refuses while blocks are missing.
    let e = err_text(w.finish());
    assert!(e.contains("not written"), "{e}");

    let (w, todo) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    for &b in &todo {
        w.write_block(b, &block_bytes(l.sample_type, &l, b))
            .unwrap();
    }
    w.finish().unwrap();

    let (a, b) = (
        store::open(&path).unwrap(),
        store::open(&reference).unwrap(),
    );
    assert_eq!(a.samples, b.samples);
    assert_eq!(a.attributes, b.attributes);
    assert_eq!(tree(&path), tree(&reference), "byte-identical files");
}

#[test]
fn resume_with_other_settings_is_refused() {
    let dir = scratch("mismatch");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::F16);
    let (w, _) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    w.write_block(2, &block_bytes(l.sample_type, &l, 2))
        .unwrap();
    drop(w);

    let mut other = l.clone();
    other.attributes["scale"] = json!(0.25);
    let e = err_text(StoreWriter::create_or_resume(
        &path,
        &other,
        StoreMode::Create,
    ));
    assert!(e.contains("delete") && e.contains("scale"), "{e}");
    assert!(e.contains(&partial(&path).display().to_string()), "{e}");

    let mut other = l.clone();
    other.windows[1][3] = 4;
    let e = err_text(StoreWriter::create_or_resume(
        &path,
        &other,
        StoreMode::Create,
    ));
    assert!(e.contains("windows") && e.contains("delete"), "{e}");

    let mut other = l.clone();
    other.blocks = vec![(0, 10), (10, 26)];
    let e = err_text(StoreWriter::create_or_resume(
        &path,
        &other,
        StoreMode::Create,
    ));
    assert!(e.contains("delete"), "{e}");

    let mut other = l.clone();
    other.sample_type = SampleType::U16;
    let e = err_text(StoreWriter::create_or_resume(
        &path,
        &other,
        StoreMode::Create,
    ));
    assert!(e.contains("sample_type") && e.contains("delete"), "{e}");

    // The original settings still resume.
    let (_, todo) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    assert_eq!(todo, vec![0, 1, 3, 4]);
}

#[test]
fn existing_path_needs_overwrite() {
    let dir = scratch("exists");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::U16);
    bake(&path, &l);

    let e = err_text(StoreWriter::create_or_resume(&path, &l, StoreMode::Create));
    assert!(
        e.contains(&path.display().to_string()) && e.contains("exists"),
        "{e}"
    );

    // With overwrite, finish replaces the old store.
    let mut new = l.clone();
    new.attributes["ct_hash"] = json!("def456");
    new.sample_type = SampleType::F32;
    let (w, todo) = StoreWriter::create_or_resume(&path, &new, StoreMode::Overwrite).unwrap();
    for b in todo {
        w.write_block(b, &block_bytes(new.sample_type, &new, b))
            .unwrap();
    }
    w.finish().unwrap();
    let f = store::open(&path).unwrap();
    assert_eq!(f.attributes["ct_hash"], json!("def456"));
    assert_eq!(f.samples, all_bytes(SampleType::F32, &new));
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        1,
        "nothing left beside it"
    );
}

/// A finished store of the same settings is what `StoreMode::Resume` keeps; one of other
/// settings is refused naming the attribute that differs. Overwrite starts over from a partial
/// of other settings, and each mode has one spelling.
#[test]
fn store_modes_keep_replace_or_refuse() {
    let dir = scratch("modes");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::F16);
    bake(&path, &l);
    StoreWriter::check_finished(&path, &l).unwrap();
    let mut other = l.clone();
    other.attributes["ct_hash"] = json!("def456");
    let e = err_text(StoreWriter::check_finished(&path, &other));
    assert!(
        e.contains("different settings") && e.contains("ct_hash") && e.contains("overwrite"),
        "{e}"
    );
    let e = err_text(StoreWriter::create_or_resume(&path, &l, StoreMode::Create));
    assert!(e.contains("mode resume") && e.contains("overwrite"), "{e}");

    // A partial of other settings: refused by create, started over by overwrite.
    let p2 = dir.join("two.zarr");
    let (w, _) = StoreWriter::create_or_resume(&p2, &l, StoreMode::Create).unwrap();
    w.write_block(0, &block_bytes(l.sample_type, &l, 0))
        .unwrap();
    drop(w);
    let e = err_text(StoreWriter::create_or_resume(
        &p2,
        &other,
        StoreMode::Create,
    ));
    assert!(
        e.contains("interrupted bake") && e.contains("mode overwrite"),
        "{e}"
    );
    let (w, todo) = StoreWriter::create_or_resume(&p2, &other, StoreMode::Overwrite).unwrap();
    assert_eq!(todo.len(), other.blocks.len(), "started over");
    for b in todo {
        w.write_block(b, &block_bytes(other.sample_type, &other, b))
            .unwrap();
    }
    w.finish().unwrap();
    assert_eq!(
        store::open(&p2).unwrap().attributes["ct_hash"],
        json!("def456")
    );

    for m in StoreMode::ALL {
        assert_eq!(m.to_string().parse::<StoreMode>().unwrap(), m);
    }
    let e = err_text("append".parse::<StoreMode>());
    assert!(e.contains("create, resume or overwrite"), "{e}");
}

/// An overwrite killed between its steps (old store moved aside, new one renamed in, old one
/// removed) leaves `PATH.old-PID` beside the store, or in place of it. The next bake finishes
/// the job: it removes the orphan, or puts the old store back when no store is in place
/// (otherwise the orphan would stay for ever and, killed between the renames, the field would
/// be gone). Opening the missing field says where it is.
#[test]
fn an_interrupted_overwrite_leaves_no_orphan_and_loses_nothing() {
    let dir = scratch("old");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::F16);
    let old = dir.join("lf.zarr.old-424242");

    // Killed after the new store was renamed in: the old one is an orphan.
    bake(&path, &l);
    bake(&dir.join("other.zarr"), &l);
    std::fs::rename(dir.join("other.zarr"), &old).unwrap();
    let e = err_text(StoreWriter::create_or_resume(&path, &l, StoreMode::Create));
    assert!(e.contains("exists"), "{e}");
    assert!(!old.exists(), "the orphan was removed");
    assert!(store::open(&path).is_ok());

    // Killed between the renames: no store in place, the old one aside.
    std::fs::rename(&path, &old).unwrap();
    let e = err_text(store::open(&path));
    assert!(
        e.contains("interrupted overwrite") && e.contains("lf.zarr.old-424242"),
        "{e}"
    );
    let e = err_text(StoreWriter::create_or_resume(&path, &l, StoreMode::Create));
    assert!(e.contains("exists"), "{e}");
    assert!(!old.exists());
    let f = store::open(&path).expect("the old store is back");
    assert_eq!(f.samples, all_bytes(SampleType::F16, &l));
    assert_eq!(
        std::fs::read_dir(&dir).unwrap().count(),
        1,
        "nothing beside it"
    );
}

#[test]
fn bad_writes_are_refused() {
    let dir = scratch("badwrite");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::F32);
    fn send_sync<T: Send + Sync>() {}
    send_sync::<StoreWriter>();
    let (w, _) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    assert!(w.write_block(2, &[0u8; 12]).is_err(), "wrong length");
    assert!(w.write_block(5, &[]).is_err(), "no such block");
    let mut gap = l.clone();
    gap.blocks = vec![(0, 5), (6, 26)];
    let e = err_text(StoreWriter::create_or_resume(
        &dir.join("gap.zarr"),
        &gap,
        StoreMode::Create,
    ));
    assert!(e.contains("block 1"), "{e}");
    let mut bad = l.clone();
    bad.attributes = json!([1, 2]);
    assert!(StoreWriter::create_or_resume(&dir.join("b.zarr"), &bad, StoreMode::Create).is_err());
}

#[test]
fn corrupted_chunk_is_refused_naming_it() {
    let dir = scratch("corrupt");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::F32);
    bake(&path, &l);
    let c = chunk(&path, 2);
    flip_byte(&c, 12);
    let e = err_text(store::open(&path));
    assert!(e.contains(&c.display().to_string()), "{e}");

    // A missing chunk too.
    bake(&dir.join("m.zarr"), &l);
    let c = chunk(&dir.join("m.zarr"), 3);
    std::fs::remove_file(&c).unwrap();
    let e = err_text(store::open(&dir.join("m.zarr")));
    assert!(
        e.contains(&c.display().to_string()) && e.contains("missing"),
        "{e}"
    );

    // A damaged table chunk.
    bake(&dir.join("t.zarr"), &l);
    let c = dir.join("t.zarr/windows/c/0/0");
    flip_byte(&c, 3);
    let e = err_text(store::open(&dir.join("t.zarr")));
    assert!(e.contains(&c.display().to_string()), "{e}");
}

/// Writes `json` as the store's `zarr.json` with its `attributes_digest` recomputed: what a
/// consistent forgery (or a writer bug) would leave, so that the checks behind the digest are
/// exercised too.
fn write_with_digest(meta: &Path, json: &mut serde_json::Value) {
    let d = store::attributes_digest(json["attributes"].as_object().unwrap());
    json["attributes"]["attributes_digest"] = json!(d);
    std::fs::write(meta, serde_json::to_vec_pretty(json).unwrap()).unwrap();
}

#[test]
fn edited_attributes_and_old_formats_ask_for_rebake() {
    let dir = scratch("version");
    let path = dir.join("lf.zarr");
    bake(&path, &layout(SampleType::F16));
    let meta = path.join("zarr.json");
    let original: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&meta).unwrap()).unwrap();
    // Any attribute edited by hand is refused (here one the samples do not even depend on);
    // without the digest an edited plane or step that leaves the windows alone would open
    // silently.
    for (key, value) in [
        ("lfdrr_version", json!("0.0.0-old")),
        ("scale", json!(0.25)),
        ("planes", json!([1.0, -2.0])),
    ] {
        let mut json = original.clone();
        json["attributes"][key] = value.clone();
        std::fs::write(&meta, serde_json::to_vec_pretty(&json).unwrap()).unwrap();
        for e in [
            err_text(store::open(&path)),
            err_text(store::read_attributes(&path)),
        ] {
            assert!(
                e.contains("edited after the bake") && e.contains("re-bake"),
                "{key}: {e}"
            );
        }
    }
    // `error_estimate` may be added by hand.
    let mut json = original.clone();
    json["attributes"]["error_estimate"] = json!("measured: 0.3 mm");
    std::fs::write(&meta, serde_json::to_vec_pretty(&json).unwrap()).unwrap();
    assert!(store::open(&path).is_ok());
    // Another crate version is a record, not a gate (the format and digests decide).
    let mut json = original.clone();
    json["attributes"]["lfdrr_version"] = json!("0.0.9");
    write_with_digest(&meta, &mut json);
    assert!(store::open(&path).is_ok());
    // The retired format without digests is refused by name.
    let mut json = original.clone();
    json["attributes"]["format"] = json!("lfdrr-lightfield-1");
    write_with_digest(&meta, &mut json);
    let e = err_text(store::open(&path));
    assert!(e.contains("lfdrr-lightfield-1") && e.contains("digest") && e.contains("re-bake"));
    let mut json = original.clone();
    json["attributes"]["format"] = json!("something-else");
    write_with_digest(&meta, &mut json);
    let e = err_text(store::open(&path));
    assert!(e.contains("something-else"), "{e}");
    let mut json = original.clone();
    json["attributes"]
        .as_object_mut()
        .unwrap()
        .remove("attributes_digest");
    std::fs::write(&meta, serde_json::to_vec_pretty(&json).unwrap()).unwrap();
    assert!(err_text(store::open(&path)).contains("attributes_digest"));
}

/// A valid chunk copied over another block's passes its own crc32c; the per-block digest binds
/// it to its place (without it the copy would open, with block 2's samples served as block
/// 1's).
#[test]
fn a_chunk_copied_over_another_block_is_refused() {
    let dir = scratch("swap");
    let path = dir.join("lf.zarr");
    let l = StoreLayout {
        blocks: vec![(0, 4), (4, 8), (8, 12)],
        windows: vec![[0, 0, 0, 3, 4]],
        ..layout(SampleType::F32)
    };
    bake(&path, &l);
    assert_eq!(
        store::open(&path).unwrap().samples,
        all_bytes(SampleType::F32, &l)
    );
    std::fs::copy(chunk(&path, 2), chunk(&path, 1)).unwrap();
    let e = err_text(store::open(&path));
    assert!(
        e.contains(&chunk(&path, 1).display().to_string())
            && e.contains("block 1")
            && e.contains("digest"),
        "{e}"
    );
    // A damaged digests table is refused naming it.
    bake(&dir.join("d.zarr"), &l);
    let c = dir.join("d.zarr/digests/c/0/0");
    flip_byte(&c, 5);
    let e = err_text(store::open(&dir.join("d.zarr")));
    assert!(e.contains("digests"), "{e}");
}

#[test]
fn truncated_or_missing_metadata_is_refused() {
    let dir = scratch("meta");
    let l = layout(SampleType::U16);

    let path = dir.join("a.zarr");
    bake(&path, &l);
    let meta = path.join("zarr.json");
    let text = std::fs::read(&meta).unwrap();
    std::fs::write(&meta, &text[..text.len() / 2]).unwrap();
    for e in [
        err_text(store::open(&path)),
        err_text(store::read_attributes(&path)),
    ] {
        assert!(e.contains(&meta.display().to_string()), "{e}");
    }
    std::fs::remove_file(&meta).unwrap();
    let e = err_text(store::open(&path));
    assert!(e.contains(&meta.display().to_string()), "{e}");

    // An array's metadata.
    let path = dir.join("b.zarr");
    bake(&path, &l);
    let meta = path.join("samples/zarr.json");
    let text = std::fs::read(&meta).unwrap();
    std::fs::write(&meta, &text[..text.len() - 7]).unwrap();
    let e = err_text(store::open(&path));
    assert!(e.contains(&meta.display().to_string()), "{e}");

    let e = err_text(store::open(&dir.join("nowhere.zarr")));
    assert!(e.contains("nowhere.zarr"), "{e}");
}

/// 48 blocks of 64 Ki f32 samples: long enough a bake for a kill to land mid-write.
fn big_layout() -> StoreLayout {
    let n = 48u64;
    let len = 65536u64;
    StoreLayout {
        sample_type: SampleType::F32,
        windows: (0..n as i64)
            .map(|b| [b * len as i64, 0, 0, 256, 256])
            .collect(),
        blocks: (0..n).map(|b| (b * len, (b + 1) * len)).collect(),
        attributes: json!({"scale": 1.0}),
    }
}

fn big_block(l: &StoreLayout, b: usize) -> Vec<u8> {
    let (s, e) = l.blocks[b];
    (s..e)
        .flat_map(|i| ((i.wrapping_mul(2654435761) % 1000) as f32 * 1e-3).to_le_bytes())
        .collect()
}

/// The child half of `kill_9_mid_bake_resumes`: bakes, rewriting every block in a loop, until
/// killed. Does nothing in a normal test run.
#[test]
fn kill_9_child() {
    let Ok(path) = std::env::var("LFDRR_STORE_KILL_CHILD") else {
        return;
    };
    let l = big_layout();
    let (w, _) = StoreWriter::create_or_resume(Path::new(&path), &l, StoreMode::Create).unwrap();
    loop {
        for b in 0..l.blocks.len() {
            w.write_block(b, &big_block(&l, b)).unwrap();
        }
    }
}

/// A real kill -9 (SIGKILL) of a baking process, then a resume: the result is exact.
#[test]
fn kill_9_mid_bake_resumes() {
    use std::time::{Duration, Instant};
    let dir = scratch("kill9");
    let path = dir.join("lf.zarr");
    let l = big_layout();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "kill_9_child",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("LFDRR_STORE_KILL_CHILD", &path)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let chunks = partial(&path).join("samples/c");
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let written = std::fs::read_dir(&chunks).map_or(0, |d| d.count());
        if written >= 5 {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the baking child exited by itself: {status}");
        }
        if Instant::now() > deadline {
            child.kill().unwrap();
            panic!("the baking child wrote nothing in 120 s");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    std::thread::sleep(Duration::from_millis(7));
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(!path.exists());

    let (w, todo) = StoreWriter::create_or_resume(&path, &l, StoreMode::Create).unwrap();
    let torn = std::fs::read_dir(&chunks)
        .unwrap()
        .flatten()
        .flat_map(|d| std::fs::read_dir(d.path()).unwrap().flatten())
        .filter(|f| f.file_name().to_string_lossy().ends_with(".lfdrr-tmp"))
        .count();
    eprintln!(
        "killed: {} of {} blocks to redo, {torn} temp file(s) left by the kill",
        todo.len(),
        l.blocks.len()
    );
    assert!(todo.len() < l.blocks.len(), "some blocks survived the kill");
    for &b in &todo {
        w.write_block(b, &big_block(&l, b)).unwrap();
    }
    w.finish().unwrap();
    let f = store::open(&path).unwrap();
    let expect: Vec<u8> = (0..l.blocks.len()).flat_map(|b| big_block(&l, b)).collect();
    assert!(f.samples == expect, "resumed samples differ");
}

/// A blocks table (and samples shape) crafted to claim 2^33 samples is refused before anything
/// is allocated for them; without the bound, `open` would reserve and zero-fill the claimed
/// bytes (16 GiB as f16 here) before reading a chunk. The table is rewritten with zarr-python,
/// so that its chunk is a valid one.
#[test]
fn a_crafted_blocks_table_is_refused_before_allocating() {
    let have_zarr = Command::new("python3")
        .args(["-c", "import zarr"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        have_zarr || std::env::var("LFDRR_SKIP_PYTHON").is_ok_and(|v| v == "1"),
        "python3 cannot `import zarr`: run `pip install zarr` (or set LFDRR_SKIP_PYTHON=1)"
    );
    if !have_zarr {
        return;
    }
    let dir = scratch("crafted");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::F16);
    bake(&path, &l);
    let script = r#"
import json, sys
import zarr
path = sys.argv[1]
g = zarr.open_group(path, mode="r+")
b = g["blocks"][:]
b[-1, 1] = 2**33
g["blocks"][:] = b
meta = json.load(open(path + "/samples/zarr.json"))
meta["shape"][1] = int(2**33 - b[-1, 0])
meta["chunk_grid"]["configuration"]["chunk_shape"][1] = meta["shape"][1]
json.dump(meta, open(path + "/samples/zarr.json", "w"))
print("crafted")
"#;
    let out = Command::new("python3")
        .args(["-c", script, &path.display().to_string()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let t = std::time::Instant::now();
    let e = err_text(store::open(&path));
    assert!(
        e.contains("blocks") && e.contains("8589934592") && e.contains("at most"),
        "{e}"
    );
    assert!(t.elapsed().as_secs_f64() < 5.0, "refused at once");
    // A writer refuses such a layout too.
    let huge = StoreLayout {
        blocks: vec![(0, store::MAX_SAMPLES + 1)],
        ..layout(SampleType::F16)
    };
    let e = err_text(StoreWriter::create_or_resume(
        &dir.join("h.zarr"),
        &huge,
        StoreMode::Create,
    ));
    assert!(e.contains("at most"), "{e}");
    assert!(!dir.join("h.zarr.partial").exists());
}

#[test]
fn zarr_python_reads_store() {
    let skip = std::env::var("LFDRR_SKIP_PYTHON").is_ok_and(|v| v == "1");
    let have_zarr = Command::new("python3")
        .args(["-c", "import zarr"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_zarr {
        if skip {
            eprintln!(
                "\n*** SKIPPED zarr_python_reads_store: python3 cannot import zarr \
                 (LFDRR_SKIP_PYTHON=1) ***\n"
            );
            return;
        }
        panic!("python3 cannot `import zarr`: run `pip install zarr` (or set LFDRR_SKIP_PYTHON=1)");
    }

    let dir = scratch("python");
    let script = r#"
import json, sys
import numpy as np
import zarr
path, t, exp = sys.argv[1], sys.argv[2], json.load(open(sys.argv[3]))
g = zarr.open_group(path, mode="r")
s = g["samples"]
assert s.shape == (5, 12), s.shape
assert str(s.dtype) == {"f32": "float32", "f16": "float16", "u16": "uint16"}[t], s.dtype
a = s[:]
blocks = g["blocks"][:]
assert blocks.tolist() == exp["blocks"], blocks
flat = np.concatenate([a[b, : e - s0] for b, (s0, e) in enumerate(blocks)])
assert flat.astype(np.float64).tolist() == exp["flat"], (flat, exp["flat"])
for b, (s0, e) in enumerate(blocks):
    assert not a[b, e - s0 :].any(), "padding is zero"
assert g["windows"][:].tolist() == exp["windows"]
assert g["windows"].dtype == np.int64
assert g.attrs["scale"] == 0.5 and g.attrs["ct_hash"] == "abc123"
assert g.attrs["sample_type"] == t and g.attrs["format"] == "lfdrr-lightfield-2"
assert g["digests"].shape == (5, 1) and g["digests"].dtype == np.int64
print("ok", t)
"#;
    for t in [SampleType::F32, SampleType::F16, SampleType::U16] {
        let l = layout(t);
        let path = dir.join(format!("{}.zarr", t.name()));
        bake(&path, &l);
        let bytes = all_bytes(t, &l);
        let flat: Vec<f64> = bytes
            .chunks_exact(t.bytes())
            .map(|c| match t {
                SampleType::F32 => f32::from_le_bytes(c.try_into().unwrap()) as f64,
                SampleType::F16 => half::f16::from_le_bytes(c.try_into().unwrap()).to_f64(),
                SampleType::U16 => u16::from_le_bytes(c.try_into().unwrap()) as f64,
            })
            .collect();
        let exp = dir.join(format!("{}.json", t.name()));
        let blocks: Vec<[u64; 2]> = l.blocks.iter().map(|&(s, e)| [s, e]).collect();
        std::fs::write(
            &exp,
            serde_json::to_vec(&json!({"flat": flat, "blocks": blocks, "windows": l.windows}))
                .unwrap(),
        )
        .unwrap();
        let out = Command::new("python3")
            .arg("-c")
            .arg(script)
            .arg(&path)
            .arg(t.name())
            .arg(&exp)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "zarr-python could not read {}:\n{}{}",
            path.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// The process's peak virtual memory (VmPeak), bytes; None where /proc is absent.
fn vm_peak_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmPeak:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// A table whose `zarr.json` claims more rows than its chunks hold (the blocks table's shape
/// edited from 5 rows to 2^28) is refused at its first missing chunk without reserving the
/// claimed rows (reserving them first would take 4 GiB for 2^28 rows of two int64), visible
/// here as VmPeak.
#[test]
fn a_table_shape_claiming_more_rows_than_its_chunks_is_refused_before_allocating() {
    let dir = scratch("tallshape");
    let path = dir.join("lf.zarr");
    let l = layout(SampleType::F32);
    bake(&path, &l);
    let meta = path.join("blocks/zarr.json");
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&meta).unwrap()).unwrap();
    json["shape"][0] = json!(store::MAX_SAMPLES);
    std::fs::write(&meta, json.to_string()).unwrap();
    let before = vm_peak_bytes();
    let e = err_text(store::open(&path));
    assert!(e.contains("blocks/c/1/0") && e.contains("missing"), "{e}");
    if let (Some(a), Some(b)) = (before, vm_peak_bytes()) {
        assert!(
            b.saturating_sub(a) < 1 << 30,
            "VmPeak grew by {} MiB opening a 5-row table that claims 2^28 rows",
            (b - a) >> 20
        );
    }
}

/// A windows table (valid checksum) whose `nu * nv` overflows i64, or whose `nu` does not fit
/// u32 beside `nv = 0`, is "malformed", not a panic (`attempt to multiply with overflow` in
/// `decode_windows`, debug builds) or a truncated window.
#[test]
fn windows_whose_size_overflows_are_malformed() {
    use lfdrr::lightfield::field::decode_windows;
    let stored = |windows: Vec<[i64; 5]>| store::StoredField {
        attributes: json!({}),
        sample_type: SampleType::F32,
        windows,
        blocks: vec![(0, 8)],
        samples: vec![0; 32],
        bytes_on_disk: 0,
    };
    let p = Path::new("crafted.zarr");
    for w in [
        [0, 0, 0, i64::MAX, 2],
        [0, 0, 0, 1 << 40, 0],
        [i64::MAX, 0, 0, 1, 1],
    ] {
        let e = err_text(decode_windows(p, &stored(vec![[0, 0, 0, 2, 2], w]), 8));
        assert!(e.contains("window 1 is malformed"), "{e}");
    }
    assert_eq!(
        decode_windows(p, &stored(vec![[0, 1, 2, 2, 4]]), 8)
            .unwrap()
            .len(),
        1
    );
}
