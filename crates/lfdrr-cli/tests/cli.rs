//! The `lfdrr` binary end to end: bad input gets a clear error naming the problem and leaves
//! nothing half-written; good input writes the files it says.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::path::PathBuf;

use common::{lfdrr, run_status as run};

fn tmp(name: &str) -> common::Scratch {
    common::scratch("cli", name)
}

/// A small phantom CT written as MetaImage by the library.
fn small_ct(dir: &std::path::Path) -> PathBuf {
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 1)
        .unwrap();
    let p = dir.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&p, &vol).unwrap();
    p
}

#[test]
fn bad_inputs_are_named() {
    let d = tmp("bad");
    let ct = small_ct(&d);
    let out = d.join("x.exr");
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec![
                "render".into(),
                "--ct".into(),
                d.join("missing.nii").display().to_string(),
                "--out".into(),
                out.display().to_string(),
            ],
            "missing.nii",
        ),
        (
            vec![
                "render".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--out".into(),
                d.join("x.jpg").display().to_string(),
            ],
            "unknown image format",
        ),
        (
            vec![
                "render".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--pose".into(),
                "1,2,3".into(),
                "--out".into(),
                out.display().to_string(),
            ],
            "6 numbers",
        ),
        (
            vec![
                "render".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--pose".into(),
                "0,0,0,0,0,nan".into(),
                "--out".into(),
                out.display().to_string(),
            ],
            "not finite",
        ),
        (
            vec![
                "render".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--sid".into(),
                "500".into(),
                "--out".into(),
                out.display().to_string(),
            ],
            "sid",
        ),
        (
            vec![
                "render".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--pixels".into(),
                "0".into(),
                "--out".into(),
                out.display().to_string(),
            ],
            "invalid parameter `pixels`: [0, 0]",
        ),
        (
            vec![
                "render".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--step".into(),
                "0".into(),
                "--out".into(),
                out.display().to_string(),
            ],
            "step",
        ),
        (
            vec![
                "space".into(),
                "--space".into(),
                d.join("nope.toml").display().to_string(),
            ],
            "nope.toml",
        ),
        (
            vec![
                "bake".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--budget".into(),
                "12 parsecs".into(),
                "--out".into(),
                d.join("f.zarr").display().to_string(),
            ],
            "budget",
        ),
        (
            vec![
                "bake".into(),
                "--ct".into(),
                ct.display().to_string(),
                "--step".into(),
                "fine".into(),
                "--out".into(),
                d.join("f.zarr").display().to_string(),
            ],
            "--step",
        ),
    ];
    for (args, want) in cases {
        let (ok, err) = run(lfdrr().args(&args));
        assert!(!ok, "{args:?} should fail");
        assert!(
            err.contains(want),
            "{args:?}: stderr lacks `{want}`:\n{err}"
        );
        assert!(!out.exists(), "{args:?} left an output behind");
    }
    // A malformed CT file.
    let bad = d.join("bad.nii");
    std::fs::write(&bad, b"not a nifti file at all").unwrap();
    let (ok, err) = run(lfdrr()
        .args(["render", "--ct"])
        .arg(&bad)
        .arg("--out")
        .arg(&out));
    assert!(!ok && err.contains("bad.nii"), "{err}");
    // A poses file with a bad line names the line.
    let poses = d.join("poses.txt");
    std::fs::write(&poses, "0,0,0,0,0,0\n1,2,x,0,0,0\n").unwrap();
    let (ok, err) = run(lfdrr()
        .args(["render", "--ct"])
        .arg(&ct)
        .arg("--poses")
        .arg(&poses)
        .arg("--out")
        .arg(&out));
    assert!(!ok && err.contains("line 2"), "{err}");
}

#[test]
fn no_matching_adapter_is_a_clear_error() {
    let (ok, err) = run(lfdrr()
        .arg("info")
        .env("WGPU_ADAPTER_NAME", "no-such-gpu-anywhere"));
    assert!(!ok);
    assert!(
        err.contains("WGPU_ADAPTER_NAME=no-such-gpu-anywhere matches none"),
        "{err}"
    );
}

#[test]
fn render_bake_and_render_from_the_field() {
    let d = tmp("flow");
    let ct = small_ct(&d);
    let drr = d.join("drr.npy");
    let (ok, err) = run(lfdrr()
        .args(["render", "--ct"])
        .arg(&ct)
        .args(["--pixels", "32", "--out"])
        .arg(&drr));
    assert!(ok, "{err}");
    assert!(
        err.contains("llvmpipe") || err.contains("adapter"),
        "the adapter is logged: {err}"
    );
    let bytes = std::fs::read(&drr).unwrap();
    assert!(bytes.starts_with(b"\x93NUMPY") && bytes.len() > 32 * 32 * 4);
    let field = d.join("f.zarr");
    let (ok, err) = run(lfdrr()
        .args(["bake", "--ct"])
        .arg(&ct)
        .args([
            "--z-st",
            "-60",
            "--z-uv",
            "60",
            "--st-step",
            "12",
            "--uv-step",
            "12",
            "--sample",
            "u16",
            "--out",
        ])
        .arg(&field));
    assert!(ok, "{err}");
    // The step it chose, and why.
    assert!(
        err.contains("bake step") && err.contains("auto:") && err.contains("lattice step 12"),
        "{err}"
    );
    let poses = d.join("poses.txt");
    std::fs::write(
        &poses,
        "# rx ry rz tx ty tz\n0 0 0 0 0 0\n5,-5,2,10,-10,20\n",
    )
    .unwrap();
    let stack = d.join("lf.npy");
    let (ok, err) = run(lfdrr()
        .args(["render", "--lf"])
        .arg(&field)
        .arg("--poses")
        .arg(&poses)
        .args(["--pixels", "32", "--out"])
        .arg(&stack));
    assert!(ok, "{err}");
    assert!(std::fs::read(&stack).unwrap().len() > 2 * 32 * 32 * 4);
    // Outside the space: named, and no output.
    let outside = d.join("outside.exr");
    let (ok, err) = run(lfdrr()
        .args(["render", "--lf"])
        .arg(&field)
        .args(["--pose", "0,0,0,25,0,0", "--out"])
        .arg(&outside));
    assert!(!ok && err.contains("tx") && err.contains("pd_max"), "{err}");
    assert!(!outside.exists());
    // ...unless the fallback is asked, with the CT.
    let (ok, err) = run(lfdrr()
        .args(["render", "--lf"])
        .arg(&field)
        .arg("--ct")
        .arg(&ct)
        .args([
            "--fallback",
            "raymarch",
            "--pixels",
            "32",
            "--pose",
            "0,0,0,25,0,0",
            "--out",
        ])
        .arg(&outside));
    assert!(ok && err.contains("ray-march"), "{err}");
    // Baking onto an existing field is refused without --overwrite.
    let (ok, err) = run(lfdrr()
        .args(["bake", "--ct"])
        .arg(&ct)
        .args([
            "--z-st",
            "-60",
            "--z-uv",
            "60",
            "--st-step",
            "12",
            "--uv-step",
            "12",
            "--out",
        ])
        .arg(&field));
    assert!(
        !ok && err.contains("exists") && err.contains("mode resume"),
        "{err}"
    );
    // --mode resume keeps a finished field of the same settings and refuses one of others.
    let bake_again = |extra: &[&str]| {
        let out = lfdrr()
            .args(["bake", "--ct"])
            .arg(&ct)
            .args(["--z-st", "-60", "--z-uv", "60", "--st-step", "12"])
            .args(["--uv-step", "12", "--sample", "u16", "--mode", "resume"])
            .args(extra)
            .arg("--out")
            .arg(&field)
            .output()
            .expect("lfdrr runs");
        let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
        (out.status.success(), text(&out.stdout), text(&out.stderr))
    };
    let stamp = std::fs::metadata(field.join("zarr.json"))
        .unwrap()
        .modified()
        .unwrap();
    let (ok, out, err) = bake_again(&[]);
    assert!(
        ok && out.lines().any(|l| l.starts_with("kept ")),
        "{out}{err}"
    );
    let (ok, _, err) = bake_again(&["--step", "0.25"]);
    assert!(
        !ok && err.contains("different settings") && err.contains("mode overwrite"),
        "{err}"
    );
    let now = std::fs::metadata(field.join("zarr.json"))
        .unwrap()
        .modified()
        .unwrap();
    assert_eq!(now, stamp, "the field is as it was");
}

#[test]
fn mesa_runtime_dir_noise_stays_out_of_the_output() {
    // Mesa prints `error: XDG_RUNTIME_DIR is invalid or not set` when the variable is unset;
    // lfdrr points it at a private directory first, so a new user sees no false error.
    let out = lfdrr()
        .arg("info")
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .expect("lfdrr runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("XDG_RUNTIME_DIR"), "Mesa noise in: {err}");
    // A value the user set is left alone (and a valid one is quiet too).
    let d = tmp("xdg");
    let out = lfdrr()
        .arg("info")
        .env("XDG_RUNTIME_DIR", &d)
        .output()
        .expect("lfdrr runs");
    assert!(out.status.success());
}

/// A list of poses is rendered in batches, each written while the next renders: the files are
/// those of one batch, byte for byte (NPY stack and one PNG per pose); a pose that cannot be
/// rendered is refused before any work, with no file and no temporary file left.
#[test]
fn batched_renders_write_the_files_of_one_batch() {
    let d = tmp("batch");
    let ct = small_ct(&d);
    let poses = d.join("poses.txt");
    std::fs::write(
        &poses,
        "0 0 0 0 0 0\n1,-2,3,4,-5,6\n-3,2,1,0,8,-4\n2,2,-2,-6,0,3\n0,-1,4,5,5,-5\n",
    )
    .unwrap();
    for ext in ["npy", "png"] {
        let mut outputs = Vec::new();
        for batch in ["2", "5"] {
            let dir = d.join(format!("{ext}-{batch}"));
            std::fs::create_dir_all(&dir).unwrap();
            let out = dir.join(format!("s.{ext}"));
            let (ok, err) = run(lfdrr()
                .args(["render", "--method", "exact", "--ct"])
                .arg(&ct)
                .arg("--poses")
                .arg(&poses)
                .args(["--pixels", "24", "--batch", batch, "--out"])
                .arg(&out));
            assert!(ok, "{err}");
            let mut files: Vec<_> = std::fs::read_dir(&dir)
                .unwrap()
                .map(|e| e.unwrap().path())
                .collect();
            files.sort();
            let bytes: Vec<(String, Vec<u8>)> = files
                .iter()
                .map(|f| {
                    let name = f.file_name().unwrap().to_string_lossy().into_owned();
                    (name, std::fs::read(f).unwrap())
                })
                .collect();
            assert_eq!(
                bytes.len(),
                if ext == "npy" { 1 } else { 5 },
                "{ext}: {files:?}"
            );
            outputs.push(bytes);
        }
        assert!(
            outputs[0] == outputs[1],
            "{ext}: batches of 2 and of 5 differ"
        );
    }
    let npy = std::fs::read(d.join("npy-5").join("s.npy")).unwrap();
    assert_eq!(npy.len(), 128 + 5 * 24 * 24 * 4);
    // Unreadable poses and --batch 0: refused, nothing written.
    let bad = d.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    let bad_poses = bad.join("p.txt");
    std::fs::write(&bad_poses, "0 0 0 0 0 0\n1 2 3\n").unwrap();
    for (poses, batch, want) in [
        (&bad_poses, "1", "6 numbers"),
        (&poses, "0", "--batch must be at least 1"),
    ] {
        let (ok, err) = run(lfdrr()
            .args(["render", "--method", "exact", "--ct"])
            .arg(&ct)
            .arg("--poses")
            .arg(poses)
            .args(["--pixels", "24", "--batch", batch, "--out"])
            .arg(bad.join("s.npy")));
        assert!(!ok && err.contains(want), "{want}: {err}");
        let left: Vec<_> = std::fs::read_dir(&bad)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(left, vec![std::ffi::OsString::from("p.txt")], "{want}");
    }
    // --batch 0 is refused before the CT is read (here one that does not exist).
    let (ok, err) = run(lfdrr()
        .args(["render", "--method", "exact", "--ct"])
        .arg(bad.join("no-such-ct.nii"))
        .arg("--poses")
        .arg(&poses)
        .args(["--pixels", "24", "--batch", "0", "--out"])
        .arg(bad.join("s.npy")));
    assert!(
        !ok && err.contains("--batch must be at least 1") && !err.contains("no-such-ct"),
        "{err}"
    );
}

#[test]
fn hu_tables_change_the_drr_and_a_field_refuses_a_ct_under_another() {
    let d = tmp("hutable");
    let ct = small_ct(&d);
    let render = |table: &str, out: &str| {
        run(lfdrr()
            .args(["render", "--ct"])
            .arg(&ct)
            .args(["--method", "exact", "--pixels", "24", "--hu-table", table])
            .args(["--quantity", "wepl", "--out"])
            .arg(d.join(out)))
    };
    let (ok, err) = render("water", "water.npy");
    assert!(ok, "{err}");
    let (ok, err) = render("bilinear", "bilinear.npy");
    assert!(ok, "{err}");
    let (w, b) = (
        std::fs::read(d.join("water.npy")).unwrap(),
        std::fs::read(d.join("bilinear.npy")).unwrap(),
    );
    assert_eq!(w.len(), b.len());
    assert_ne!(w, b, "the calibration changes the DRR");
    let (ok, err) = render("no-such-table", "x.npy");
    assert!(
        !ok && err.contains("hu-table") && err.contains("water, bilinear"),
        "{err}"
    );
    assert!(!d.join("x.npy").exists());

    let field = d.join("bilinear.zarr");
    let (ok, err) = run(lfdrr()
        .args(["bake", "--ct"])
        .arg(&ct)
        .args([
            "--z-st",
            "-60",
            "--z-uv",
            "60",
            "--st-step",
            "12",
            "--uv-step",
            "12",
        ])
        .args(["--hu-table", "bilinear", "--out"])
        .arg(&field));
    assert!(ok, "{err}");
    let fallback = |table: &str| {
        run(lfdrr()
            .args(["render", "--lf"])
            .arg(&field)
            .arg("--ct")
            .arg(&ct)
            .args([
                "--hu-table",
                table,
                "--fallback",
                "raymarch",
                "--pixels",
                "24",
            ])
            .args(["--pose", "0,0,0,25,0,0", "--out"])
            .arg(d.join("fb.npy")))
    };
    let (ok, err) = fallback("water");
    assert!(
        !ok && err.contains("HU calibration") && err.contains("--hu-table"),
        "{err}"
    );
    let (ok, err) = fallback("bilinear");
    assert!(ok, "{err}");
}

#[test]
fn a_two_material_field_renders_beams_and_says_what_it_holds() {
    let d = tmp("materials");
    let ct = small_ct(&d);
    let s = |p: &std::path::Path| p.display().to_string();
    let (two, one) = (d.join("two.zarr"), d.join("one.zarr"));
    let bake = |out: &std::path::Path, materials: &str| {
        let (ok, err) = run(lfdrr()
            .args([
                "bake",
                "--ct",
                &s(&ct),
                "--budget",
                "1MiB",
                "--materials",
                materials,
            ])
            .args(["--out", &s(out)]));
        assert!(ok, "{err}");
    };
    bake(&two, "water,bone");
    bake(&one, "water");
    let info = |field: &std::path::Path| {
        let out = lfdrr().args(["info", "--lf", &s(field)]).output().unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stdout).to_string()
    };
    let (i2, i1) = (info(&two), info(&one));
    assert!(i2.contains("channels: total, bone (two materials"), "{i2}");
    assert!(
        i1.contains("channels: water-equivalent path length (one material"),
        "{i1}"
    );
    assert!(
        i2.contains("parameterization: 2pp") && i2.contains("HU calibration water"),
        "{i2}"
    );
    // The first channel is the one-material field: the water model renders the same image.
    let render = |field: &std::path::Path, extra: &[&str], name: &str| {
        let out = d.join(name);
        let (ok, err) = run(lfdrr()
            .args([
                "render",
                "--lf",
                &s(field),
                "--pixels",
                "24",
                "--pose",
                "1,0,-1,2,0,1",
            ])
            .args(extra)
            .args(["--out", &s(&out)]));
        (ok, err, std::fs::read(&out).ok())
    };
    let (ok, err, a) = render(&two, &[], "two.npy");
    assert!(ok, "{err}");
    let (ok, err, b) = render(&one, &[], "one.npy");
    assert!(ok, "{err}");
    assert_eq!(
        a, b,
        "the total channel renders the one-material field's image"
    );
    let (ok, err, c) = render(&two, &["--spectrum", "70kvp"], "poly.npy");
    assert!(ok && c.is_some(), "{err}");
    let (ok, err, none) = render(&one, &["--energy", "60"], "refused.npy");
    assert!(!ok && none.is_none(), "refused, nothing written");
    assert!(err.contains("water-equivalent path lengths only"), "{err}");
    // The polychromatic X-ray registers with its beam; the field of one material refuses it.
    let register = |field: &std::path::Path, beam: &[&str], name: &str| {
        let out = d.join(name);
        let (ok, err) = run(lfdrr()
            .args([
                "register",
                "--lf",
                &s(field),
                "--xray",
                &s(&d.join("poly.npy")),
            ])
            .args(["--init", "0,0,0,1,0,0", "--pixels", "24"])
            .args(beam)
            .args(["--out", &s(&out)]));
        let json = std::fs::read(&out)
            .ok()
            .map(|b| serde_json::from_slice::<serde_json::Value>(&b).unwrap());
        (ok, err, json)
    };
    let (ok, err, json) = register(&two, &["--spectrum", "70kvp"], "result.json");
    assert!(ok, "{err}");
    let json = json.unwrap();
    assert!(json["beam"].as_str().unwrap().contains("70kvp"), "{json}");
    let pose: Vec<f64> = (0..6).map(|i| json["pose"][i].as_f64().unwrap()).collect();
    let truth = [1.0, 0.0, -1.0, 2.0, 0.0];
    let off = (0..5)
        .map(|i| (pose[i] - truth[i]).abs())
        .fold(0.0, f64::max);
    assert!(off < 0.25, "pose {pose:?} (in-plane worst {off})");
    let (ok, err, none) = register(&one, &["--energy", "60"], "refused.json");
    assert!(!ok && none.is_none(), "refused, nothing written");
    assert!(err.contains("water-equivalent path lengths only"), "{err}");
}
