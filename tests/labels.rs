//! Label-map DRRs (`--labels LABELS --label IDS`, `--quantity path-length`, `bake --labels`):
//! through the CLI, against the same CT masked by hand here (every voxel outside the labels set
//! to -1000 HU, rendered by the exact renderer), against a voxel count (the path lengths summed
//! over the detector are the structure's volume), and on the shared chest CT's own label map
//! with its light-field twin. The ray-march and the bake need the GPU (lavapipe).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use glam::DVec3;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::volume::{metaimage, Volume};

use common::lfdrr;

fn scratch(name: &str) -> common::Scratch {
    common::scratch("labels", name)
}

/// Runs; panics with its stderr when it fails.
fn run(cmd: &mut Command) {
    let (ok, err) = common::run_status(cmd);
    assert!(ok, "{err}");
}

fn npy(path: &Path) -> Vec<f32> {
    lfdrr::register::xray::read_image(path).unwrap().pixels
}

/// The label map of the synthetic case: 2 inside a sphere of 30 mm about (10, 0, -5) mm, 1 in
/// the voxels denser than 100 HU outside it, 0 elsewhere.
fn synthetic(dir: &Path) -> (PathBuf, PathBuf, Volume, Volume) {
    let ct = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([48, 40, 40], [5.0; 3], 1)
        .unwrap();
    let mut labels = ct.clone();
    for (n, v) in labels.hu.iter_mut().enumerate() {
        let (i, j, k) = ct.unravel(n);
        let p = ct
            .world_from_voxel
            .transform_point3(DVec3::new(i as f64, j as f64, k as f64));
        *v = if (p - DVec3::new(10.0, 0.0, -5.0)).length() <= 30.0 {
            2.0
        } else if ct.hu[n] > 100.0 {
            1.0
        } else {
            0.0
        };
    }
    let (ct_path, labels_path) = (dir.join("ct.mha"), dir.join("labels.mha"));
    metaimage::write_mha(&ct_path, &ct).unwrap();
    metaimage::write_mha(&labels_path, &labels).unwrap();
    (ct_path, labels_path, ct, labels)
}

/// The CT with everything outside `keep` set to air, by hand.
fn masked(ct: &Volume, labels: &Volume, keep: &[f32]) -> Volume {
    let mut out = ct.clone();
    for (v, l) in out.hu.iter_mut().zip(&labels.hu) {
        if !keep.contains(l) {
            *v = -1000.0;
        }
    }
    out
}

/// The geometry `lfdrr render --pixels N --field F` builds about the volume's centre.
fn geometry(vol: &Volume, n: u32, field_mm: f64) -> BeamGeometry {
    let mut g = BeamGeometry::reference(vol.center_mm());
    g.detector = Detector::from_field(n, n, [field_mm; 2], 1000.0, 1600.0).unwrap();
    g
}

fn rel_max(a: &[f32], b: &[f32]) -> f64 {
    let peak = b.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() as f64)
        .fold(0.0, f64::max)
        / peak.max(1e-30)
}

fn rel_l2(a: &[f32], b: &[f32]) -> f64 {
    let d: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
    let n: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (d / n).sqrt()
}

#[test]
fn a_label_drr_is_the_drr_of_the_ct_with_the_rest_set_to_air() {
    let dir = scratch("synthetic");
    let (ct_path, labels_path, ct, labels) = synthetic(&dir);
    let out = dir.join("lab.npy");
    run(lfdrr()
        .args(["render", "--method", "exact", "--quantity", "wepl"])
        .args(["--pixels", "48", "--field", "240", "--label", "1,2"])
        .arg("--ct")
        .arg(&ct_path)
        .arg("--labels")
        .arg(&labels_path)
        .arg("--out")
        .arg(&out));
    let got = npy(&out);
    let vol = masked(&ct, &labels, &[1.0, 2.0]);
    let want = ExactRenderer::new(&vol).render(&geometry(&vol, 48, 240.0).ray_fan(&Pose::IDENTITY));
    let whole = ExactRenderer::new(&ct).render(&geometry(&ct, 48, 240.0).ray_fan(&Pose::IDENTITY));
    assert!(
        rel_max(&got, &want) <= 1e-6,
        "rel max {}",
        rel_max(&got, &want)
    );
    // It is not the whole CT's DRR.
    assert!(rel_max(&whole, &want) > 0.05);
    // The ray-march of --labels is the ray-march of the CT masked by hand (written to a file).
    let masked_path = dir.join("masked.mha");
    metaimage::write_mha(&masked_path, &vol).unwrap();
    let ray_march = |ct: &Path, labels: bool, out: &Path| {
        let mut c = lfdrr();
        c.args([
            "render",
            "--quantity",
            "wepl",
            "--pixels",
            "48",
            "--field",
            "240",
        ])
        .arg("--ct")
        .arg(ct)
        .arg("--out")
        .arg(out);
        if labels {
            c.args(["--label", "1-2"]).arg("--labels").arg(&labels_path);
        }
        run(&mut c);
        npy(out)
    };
    let rm = ray_march(&ct_path, true, &dir.join("rm.npy"));
    let rm_masked = ray_march(&masked_path, false, &dir.join("rm_masked.npy"));
    assert!(
        rel_max(&rm, &rm_masked) <= 1e-6,
        "ray-march rel max {}",
        rel_max(&rm, &rm_masked)
    );
    // (Trilinear ray-march against piecewise-constant Siddon at 5 mm voxels and sharp mask
    // edges: a model difference, not a label one.)
    assert!(
        rel_l2(&rm, &want) < 0.1,
        "ray-march vs exact rel L2 {}",
        rel_l2(&rm, &want)
    );
}

#[test]
fn path_length_drrs_sum_to_the_structure_volume() {
    let dir = scratch("path");
    let (ct_path, labels_path, _ct, labels) = synthetic(&dir);
    let (n, field) = (96u32, 120.0);
    let out = dir.join("len.npy");
    run(lfdrr()
        .args(["render", "--method", "exact", "--quantity", "path-length"])
        .args(["--pixels", &n.to_string(), "--field", &field.to_string()])
        .args(["--label", "2"])
        .arg("--ct")
        .arg(&ct_path)
        .arg("--labels")
        .arg(&labels_path)
        .arg("--out")
        .arg(&out));
    let len = npy(&out);
    // Sum of path lengths x pixel area at the isocenter plane = the labelled volume (the fan's
    // magnification over the sphere's depth changes it by ~(30/1000)^2).
    let pixel_area = (field / n as f64).powi(2);
    let volume: f64 = len.iter().map(|v| *v as f64).sum::<f64>() * pixel_area;
    let voxels = labels.hu.iter().filter(|v| **v == 2.0).count() as f64 * 125.0;
    assert!(
        (volume / voxels - 1.0).abs() < 0.01,
        "path-length volume {volume:.0} mm3 vs {voxels:.0} mm3 of voxels"
    );
    // No ray crosses more than the sphere's diameter (plus a voxel's diagonal).
    let max = len.iter().fold(0.0f32, |m, v| m.max(*v));
    assert!(max > 50.0 && max < 60.0 + 8.7, "max path length {max} mm");
}

#[test]
fn bad_label_requests_are_refused_by_name() {
    let dir = scratch("bad");
    let (ct_path, labels_path, ct, _) = synthetic(&dir);
    let fails = |args: &[&str], labels: &Path, what: &str| {
        let out = lfdrr()
            .args(["render", "--pixels", "8", "--method", "exact"])
            .arg("--ct")
            .arg(&ct_path)
            .arg("--labels")
            .arg(labels)
            .args(args)
            .arg("--out")
            .arg(dir.join("x.npy"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(what),
            "{args:?}: {err}"
        );
        assert!(!dir.join("x.npy").exists());
    };
    fails(&["--label", "7"], &labels_path, "none of the labels [7]");
    fails(&["--label", "x"], &labels_path, "is not an integer");
    // A label map on another grid.
    let small = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([24, 20, 20], [10.0; 3], 1)
        .unwrap();
    let other = dir.join("other.mha");
    metaimage::write_mha(&other, &small).unwrap();
    fails(&["--label", "1"], &other, "must be on the CT's grid");
    // A CT given as a label map: its values are not whole numbers everywhere.
    let mut frac = ct.clone();
    frac.hu[0] = 0.5;
    let fp = dir.join("frac.mha");
    metaimage::write_mha(&fp, &frac).unwrap();
    fails(&["--label", "1"], &fp, "whole numbers");
}

#[test]
fn the_chest_ct_label_drr_and_its_light_field_twin() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    let (ct_path, labels_path) = (
        data.join("chest_ct.nii.gz"),
        data.join("chest_ct_labels.nii.gz"),
    );
    if !ct_path.exists() || !labels_path.exists() {
        assert!(
            std::env::var("LFDRR_REQUIRE_SHARED_DATA").as_deref() != Ok("1"),
            "{} is required here (LFDRR_REQUIRE_SHARED_DATA=1)",
            ct_path.display()
        );
        eprintln!("SKIPPED: {} not found", ct_path.display());
        return;
    }
    let dir = scratch("chest");
    // The vertebrae (ids 25-50 in chest_ct_labels.csv).
    let ids = "25-50";
    let out = dir.join("exact.npy");
    run(lfdrr()
        .args([
            "render",
            "--method",
            "exact",
            "--quantity",
            "wepl",
            "--pixels",
            "64",
        ])
        .args(["--label", ids])
        .arg("--ct")
        .arg(&ct_path)
        .arg("--labels")
        .arg(&labels_path)
        .arg("--out")
        .arg(&out));
    let got = npy(&out);
    let ct = lfdrr::volume::load(&ct_path).unwrap();
    let labels = lfdrr::volume::load(&labels_path).unwrap();
    let keep: Vec<f32> = (25..=50).map(|v| v as f32).collect();
    let vol = masked(&ct, &labels, &keep);
    let want = ExactRenderer::new(&vol).render(&geometry(&vol, 64, 200.0).ray_fan(&Pose::IDENTITY));
    let r = rel_max(&got, &want);
    eprintln!("chest CT vertebrae: exact via --labels vs masked by hand: rel max {r:.3e}");
    assert!(r <= 1e-6, "rel max {r}");

    // Its light field against the ray-march it approximates, and the whole CT's light field of
    // the same budget against its own: the label field's error, in mm of WEPL, is the usual one.
    // (Bakes on a loaded 2-core lavapipe can take minutes per block: a generous GPU timeout.)
    let twin = |labels: bool, name: &str| -> (Vec<f32>, Vec<f32>) {
        let field = dir.join(format!("{name}.zarr"));
        let mut bake = lfdrr();
        bake.args(["bake", "--budget", "4MiB"])
            .env("LFDRR_GPU_TIMEOUT_S", "1200")
            .arg("--ct")
            .arg(&ct_path)
            .arg("--out")
            .arg(&field);
        let mut rm = lfdrr();
        rm.args(["render", "--quantity", "wepl", "--pixels", "64"])
            .arg("--ct")
            .arg(&ct_path)
            .arg("--out")
            .arg(dir.join(format!("{name}_rm.npy")));
        if labels {
            for c in [&mut bake, &mut rm] {
                c.args(["--label", ids]).arg("--labels").arg(&labels_path);
            }
        }
        run(&mut bake);
        run(&mut rm);
        let lf = dir.join(format!("{name}_lf.npy"));
        run(lfdrr()
            .args(["render", "--quantity", "wepl", "--pixels", "64", "--lf"])
            .arg(&field)
            .arg("--out")
            .arg(&lf));
        (npy(&lf), npy(&dir.join(format!("{name}_rm.npy"))))
    };
    let rms = |a: &[f32], b: &[f32]| {
        (a.iter()
            .zip(b)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum::<f64>()
            / a.len() as f64)
            .sqrt()
    };
    let sum_ratio = |a: &[f32], b: &[f32]| {
        a.iter().map(|v| *v as f64).sum::<f64>() / b.iter().map(|v| *v as f64).sum::<f64>()
    };
    let (lf, rm) = twin(true, "vertebrae");
    let (lf_all, rm_all) = twin(false, "whole");
    let (e, e_all) = (rms(&lf, &rm), rms(&lf_all, &rm_all));
    let (s, s_all) = (sum_ratio(&lf, &rm), sum_ratio(&lf_all, &rm_all));
    eprintln!(
        "chest CT, 4 MiB 2PP fields vs their ray-march, 64x64: vertebrae rms {e:.3} mm (rel L2 \
         {:.3e}, sum ratio {s:.5}); whole CT rms {e_all:.3} mm (rel L2 {:.3e}, sum ratio \
         {s_all:.5}); vertebrae ray-march vs exact rel L2 {:.3e}",
        rel_l2(&lf, &rm),
        rel_l2(&lf_all, &rm_all),
        rel_l2(&rm, &want)
    );
    assert!(
        e <= 1.5 * e_all,
        "label field rms {e} mm vs whole-CT field {e_all} mm"
    );
    assert!((s - 1.0).abs() < 0.01, "label field sum ratio {s}");
}
