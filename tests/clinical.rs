//! Radiotherapy DICOM through the CLI: a CT series and an RT Plan written here (with
//! dicom-object, not lfdrr's plan code), `lfdrr render --plan --beam --out drr.dcm` and
//! `lfdrr bake --plan`, the RT Image read back (lfdrr's X-ray reader and the raw attributes) and
//! checked by dicom3tools' `dciodvfy` when it is installed (`.ci/run` installs it and sets
//! `LFDRR_REQUIRE_DCIODVFY=1`, so there it must run), and every plan lfdrr cannot model refused
//! by name. The ray-march needs the GPU (lavapipe).

mod common;
#[path = "common/plan.rs"]
mod plan;

use std::path::{Path, PathBuf};
use std::process::Command;

use dicom_core::Tag;
use dicom_dictionary_std::{tags, uids};
use dicom_object::InMemDicomObject;
use lfdrr::register::xray::read_xray;

use common::{lfdrr, run_status as run};
use plan::{write_plan, Beam, PLAN_UID};

fn scratch(name: &str) -> common::Scratch {
    common::scratch("clinical", name)
}

/// A small thorax phantom as a DICOM CT series in `dir/ct`; its FrameOfReferenceUID.
fn ct_series(dir: &Path) -> (PathBuf, String) {
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 1)
        .unwrap();
    let ct = dir.join("ct");
    lfdrr::volume::dicom::write_series(&ct, &vol).unwrap();
    let refs = lfdrr::clinical::ct_refs(&ct)
        .unwrap()
        .expect("a DICOM series");
    (ct, refs.frame_of_reference_uid.expect("the writer sets it"))
}

fn beams() -> Vec<Beam> {
    vec![
        Beam {
            number: 1,
            name: "AP",
            gantry: 0.0,
            couch: 0.0,
            iso: [8.0, -4.0, 12.0],
        },
        Beam {
            number: 2,
            name: "LAT",
            gantry: 90.0,
            couch: 0.0,
            iso: [8.0, -4.0, 12.0],
        },
        Beam {
            number: 3,
            name: "COUCH",
            gantry: 0.0,
            couch: 90.0,
            iso: [0.0, 0.0, 0.0],
        },
    ]
}

fn text(obj: &InMemDicomObject, tag: Tag) -> String {
    obj.get(tag)
        .unwrap_or_else(|| panic!("no {tag}"))
        .to_str()
        .unwrap()
        .trim_end_matches(['\0', ' '])
        .to_string()
}

fn npy_f32(path: &Path) -> Vec<f32> {
    lfdrr::register::xray::read_image(path).unwrap().pixels
}

/// Runs dicom3tools' validator on `path` when installed (required under
/// LFDRR_REQUIRE_DCIODVFY=1): no line of its report may be an error.
fn dciodvfy(path: &Path) {
    match Command::new("dciodvfy").arg(path).output() {
        Ok(out) => {
            let report = format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
            eprintln!("dciodvfy {}:\n{report}", path.display());
            let errors: Vec<&str> = report.lines().filter(|l| l.starts_with("Error")).collect();
            assert!(errors.is_empty(), "dciodvfy found errors:\n{report}");
        }
        Err(e) => {
            assert!(
                std::env::var("LFDRR_REQUIRE_DCIODVFY").as_deref() != Ok("1"),
                "dciodvfy is required here (LFDRR_REQUIRE_DCIODVFY=1) but cannot run: {e}"
            );
            eprintln!("SKIPPED dciodvfy (not installed: apt-get install dicom3tools): {e}");
        }
    }
}

#[test]
fn render_from_a_plan_beam_writes_an_rt_image_of_that_beam() {
    let dir = scratch("render");
    let (ct, frame) = ct_series(&dir);
    let plan = dir.join("plan.dcm");
    write_plan(&plan, &frame, "HFS", &beams());
    let det = ["--pixels", "64,48", "--field", "200,150"];
    let dcm = dir.join("drr.dcm");
    let (ok, err) = run(lfdrr()
        .arg("render")
        .arg("--ct")
        .arg(&ct)
        .args(["--plan"])
        .arg(&plan)
        .args(["--beam", "LAT"])
        .args(det)
        .arg("--out")
        .arg(&dcm));
    assert!(ok, "{err}");
    // The same beam given by hand, as float32.
    let npy = dir.join("drr.npy");
    let (ok, err) = run(lfdrr()
        .arg("render")
        .arg("--ct")
        .arg(&ct)
        .args(["--gantry", "90", "--isocenter", "8,-4,12", "--sad", "1000"])
        .args(det)
        .arg("--out")
        .arg(&npy));
    assert!(ok, "{err}");
    let want = npy_f32(&npy);

    // lfdrr's own X-ray reader: pixels and geometry.
    let x = read_xray(&dcm).unwrap();
    assert_eq!((x.image.cols, x.image.rows), (64, 48));
    assert_eq!(x.tags.modality.as_deref(), Some("RTIMAGE"));
    assert_eq!(x.tags.gantry_deg, Some(90.0));
    assert_eq!(x.tags.sad_mm, Some(1000.0));
    assert_eq!(x.tags.sid_mm, Some(1600.0));
    let pitch = 200.0 / 64.0 * 1.6;
    let p = x.tags.pitch_mm.unwrap();
    assert!(
        (p[0] - pitch).abs() < 1e-9 && (p[1] - 150.0 / 48.0 * 1.6).abs() < 1e-9,
        "{p:?}"
    );
    assert_eq!(x.tags.receptor_offset_mm, Some([0.0, 0.0]));
    let (slope, intercept) = lfdrr::clinical::rtimage::rescale_of(&want).unwrap();
    let max_d = x
        .image
        .pixels
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        (max_d as f64) <= slope / 2.0 + 1e-4 * slope.max(1.0),
        "max |d| {max_d} > slope/2 = {} (intercept {intercept})",
        slope / 2.0
    );
    let sum = |v: &[f32]| v.iter().map(|x| *x as f64).sum::<f64>();
    assert!((sum(&x.image.pixels) / sum(&want) - 1.0).abs() < 1e-4);

    // The attributes a viewer and a registration system read.
    let obj = dicom_object::open_file(&dcm).unwrap();
    let refs = lfdrr::clinical::ct_refs(&ct).unwrap().unwrap();
    assert_eq!(text(&obj, tags::SOP_CLASS_UID), uids::RT_IMAGE_STORAGE);
    assert_eq!(text(&obj, tags::RT_IMAGE_PLANE), "NORMAL");
    assert_eq!(text(&obj, tags::FRAME_OF_REFERENCE_UID), frame);
    assert_eq!(
        text(&obj, tags::STUDY_INSTANCE_UID),
        refs.study_instance_uid.unwrap()
    );
    assert_eq!(text(&obj, tags::REFERENCED_BEAM_NUMBER), "2");
    assert_eq!(text(&obj, tags::BEAM_LIMITING_DEVICE_ANGLE), "10");
    assert_eq!(
        text(&obj, tags::X_RAY_IMAGE_RECEPTOR_TRANSLATION),
        "0\\0\\-600"
    );
    let rt_pos = obj
        .get(tags::RT_IMAGE_POSITION)
        .unwrap()
        .to_multi_float64()
        .unwrap();
    assert!((rt_pos[0] + 31.5 * pitch).abs() < 1e-6, "{rt_pos:?}");
    let plan_ref = &obj
        .get(tags::REFERENCED_RT_PLAN_SEQUENCE)
        .unwrap()
        .items()
        .unwrap()[0];
    assert_eq!(text(plan_ref, tags::REFERENCED_SOP_INSTANCE_UID), PLAN_UID);
    dciodvfy(&dcm);

    // Several poses: one RT Image per pose.
    let poses = dir.join("poses.txt");
    std::fs::write(&poses, "0,0,0,0,0,0\n1,0,0,0,2,0\n").unwrap();
    let (ok, err) = run(lfdrr()
        .arg("render")
        .arg("--ct")
        .arg(&ct)
        .arg("--plan")
        .arg(&plan)
        .args(["--beam", "1", "--poses"])
        .arg(&poses)
        .args(det)
        .arg("--out")
        .arg(dir.join("stack.dcm")));
    assert!(ok, "{err}");
    for i in 0..2 {
        let x = read_xray(&dir.join(format!("stack_{i:04}.dcm"))).unwrap();
        assert_eq!(x.tags.gantry_deg, Some(0.0));
    }
}

#[test]
fn a_field_baked_for_a_beam_renders_that_beam_and_refuses_another() {
    let dir = scratch("bake");
    let (ct, frame) = ct_series(&dir);
    let plan = dir.join("plan.dcm");
    write_plan(&plan, &frame, "HFS", &beams());
    let field = dir.join("lat.zarr");
    let (ok, err) = run(lfdrr()
        .arg("bake")
        .arg("--ct")
        .arg(&ct)
        .arg("--plan")
        .arg(&plan)
        .args(["--beam", "2", "--budget", "2MiB", "--out"])
        .arg(&field));
    assert!(ok, "{err}");
    let meta = lfdrr::lightfield::field::read_common_meta(&field).unwrap();
    assert_eq!(meta.frame.gantry_deg, 90.0);
    assert_eq!(meta.frame.isocenter_mm, [8.0, -4.0, 12.0]);
    let dcm = dir.join("lf.dcm");
    let (ok, err) = run(lfdrr()
        .arg("render")
        .arg("--lf")
        .arg(&field)
        .arg("--plan")
        .arg(&plan)
        .args(["--beam", "LAT", "--pixels", "32", "--out"])
        .arg(&dcm));
    assert!(ok, "{err}");
    assert_eq!(read_xray(&dcm).unwrap().tags.gantry_deg, Some(90.0));
    let (ok, err) = run(lfdrr()
        .arg("render")
        .arg("--lf")
        .arg(&field)
        .arg("--plan")
        .arg(&plan)
        .args(["--beam", "AP", "--pixels", "32", "--out"])
        .arg(dir.join("ap.dcm")));
    assert!(!ok);
    assert!(err.contains("baked at gantry 90 deg"), "{err}");
    assert!(!dir.join("ap.dcm").exists());
}

#[test]
fn plans_lfdrr_cannot_model_are_refused_by_name() {
    let dir = scratch("refuse");
    let (ct, frame) = ct_series(&dir);
    let plan = dir.join("plan.dcm");
    write_plan(&plan, &frame, "HFS", &beams());
    let render = |plan: &Path, beam: &str, extra: &[&str]| {
        let out = dir.join("x.dcm");
        let r = run(lfdrr()
            .arg("render")
            .arg("--ct")
            .arg(&ct)
            .arg("--plan")
            .arg(plan)
            .args(["--beam", beam, "--pixels", "16"])
            .args(extra)
            .arg("--out")
            .arg(&out));
        assert!(!out.exists(), "nothing is written on a refusal");
        r
    };
    let (ok, err) = render(&plan, "COUCH", &[]);
    assert!(!ok && err.contains("PatientSupportAngle 90 deg"), "{err}");
    let (ok, err) = render(&plan, "9", &[]);
    assert!(!ok && err.contains("1 (AP), 2 (LAT), 3 (COUCH)"), "{err}");
    let (ok, err) = render(&plan, "1", &["--gantry", "30"]);
    assert!(
        !ok && err.contains("--gantry conflicts with --plan"),
        "{err}"
    );
    // A plan of another CT.
    let other = dir.join("other.dcm");
    write_plan(&other, "2.25.999", "HFS", &beams());
    let (ok, err) = render(&other, "1", &[]);
    assert!(
        !ok && err.contains("FrameOfReferenceUID 2.25.999") && err.contains(&frame),
        "{err}"
    );
    // A head-first prone setup.
    let prone = dir.join("prone.dcm");
    write_plan(&prone, &frame, "HFP", &beams());
    let (ok, err) = render(&prone, "1", &[]);
    assert!(!ok && err.contains("PatientPosition HFP"), "{err}");
    // A CT slice is not a plan.
    let slice = std::fs::read_dir(&ct)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let (ok, err) = render(&slice, "1", &[]);
    assert!(!ok && err.contains("not an RT Plan"), "{err}");
    // --plan needs --beam.
    let (ok, err) = run(lfdrr()
        .arg("render")
        .arg("--ct")
        .arg(&ct)
        .arg("--plan")
        .arg(&plan)
        .arg("--out")
        .arg(dir.join("y.npy")));
    assert!(!ok && err.contains("--beam"), "{err}");
}
