//! The shared refusal table (`tests/refusals.json` at the repository root) through the library and the `lfdrr` binary:
//! every case is refused with the library's words, and the CLI writes nothing for it. The
//! service and the Python package run the same table (crates/lfdrr-service/tests/service.rs,
//! python/tests/test_refusals.py).

#[path = "../../../tests/common/mod.rs"]
mod common;
#[path = "../../../tests/common/plan.rs"]
mod plan;

use std::path::{Path, PathBuf};

use common::{lfdrr, run_status as run};
use lfdrr::request::{check_view_count, GeometrySpec, Limits, RenderRequest};

/// The cases the library refuses before any CT or field is read, as the library's own calls.
#[test]
fn the_library_refuses_with_the_table_words() {
    let render = |mu_water: f64, pixels: f64| RenderRequest {
        mu_water,
        geometry: GeometrySpec {
            pixels: Some([pixels; 2]),
            ..GeometrySpec::default()
        },
        ..RenderRequest::default()
    };
    let limits = Limits::default();
    for case in common::refusals() {
        let error = match case.id.as_str() {
            "mu_water-negative" => render(-1.0, 64.0).validate(&limits),
            "mu_water-nan" => render(f64::NAN, 64.0).validate(&limits),
            "pixels-over-limit" => render(0.02, 20000.0).validate(&limits),
            "three-views" => check_view_count(3).map(|()| Vec::new()),
            "energy-out-of-range" => RenderRequest {
                energy_kev: Some(200.0),
                ..RenderRequest::default()
            }
            .validate(&limits),
            "wepl-of-a-spectrum" => RenderRequest {
                spectrum: Some(lfdrr::physics::Spectrum::parse("70kvp").unwrap()),
                quantity: lfdrr::physics::Quantity::Wepl,
                ..RenderRequest::default()
            }
            .validate(&limits),
            "experiment-method" => {
                lfdrr::experiment::registration::Method::parse("2pp").map(|_| Vec::new())
            }
            // These need a light field: the front-end tests make one.
            "plan-of-another-frame"
            | "pose-outside-refuse"
            | "detector-inside-ct"
            | "energy-from-a-one-material-field" => continue,
            id => panic!("refusals.json case `{id}` has no library request: add one"),
        };
        case.assert_refused("library", &error.unwrap_err().to_string());
    }
}

/// A small phantom CT (MetaImage), a 2PP field of it baked at gantry 0 about its centre, and an
/// RT Plan whose beam 2 (LAT) is at gantry 90 about the same isocenter.
fn fixture(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 1)
        .unwrap();
    let ct = dir.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
    let field = dir.join("f.zarr");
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
        .arg("--out")
        .arg(&field));
    assert!(ok, "{err}");
    let plan = dir.join("plan.dcm");
    let iso = vol.center_mm().to_array();
    plan::write_ap_lat_plan(&plan, "2.25.7", iso);
    (ct, field, plan)
}

#[test]
fn the_cli_refuses_with_the_table_words_and_writes_nothing() {
    let d = common::scratch("refusals", "cli");
    let (ct, field, plan) = fixture(&d);
    let out = d.join("out.npy");
    let xray = d.join("xray.npy");
    std::fs::write(&xray, lfdrr::output::npy_bytes(&[0.0; 64 * 64], &[64, 64])).unwrap();
    let (ct, field, plan, xray) = (
        ct.display().to_string(),
        field.display().to_string(),
        plan.display().to_string(),
        xray.display().to_string(),
    );
    for case in common::refusals() {
        let args: Vec<String> = match case.id.as_str() {
            "mu_water-negative" => vec!["render", "--ct", &ct, "--mu-water=-1"],
            "mu_water-nan" => vec!["render", "--ct", &ct, "--mu-water", "NaN"],
            "three-views" => vec![
                "register", "--ct", &ct, "--xray", &xray, "--xray", &xray, "--xray", &xray,
            ],
            "pixels-over-limit" => vec!["render", "--ct", &ct, "--pixels", "20000"],
            "energy-out-of-range" => vec!["render", "--ct", &ct, "--energy", "200"],
            "wepl-of-a-spectrum" => vec![
                "render",
                "--ct",
                &ct,
                "--spectrum",
                "70kvp",
                "--quantity",
                "wepl",
            ],
            "plan-of-another-frame" => vec![
                "render", "--lf", &field, "--plan", &plan, "--beam", "LAT", "--pixels", "32",
            ],
            "pose-outside-refuse" => vec![
                "render",
                "--lf",
                &field,
                "--pose",
                "0,0,0,0,0,60",
                "--pixels",
                "32",
                "--fallback",
                "refuse",
            ],
            "detector-inside-ct" => {
                vec!["render", "--lf", &field, "--sid", "1050", "--pixels", "32"]
            }
            "energy-from-a-one-material-field" => {
                vec!["render", "--lf", &field, "--energy", "60", "--pixels", "32"]
            }
            "experiment-method" => vec![
                "experiment",
                "registration",
                "--ct",
                &ct,
                "--methods",
                "2pp",
            ],
            id => panic!("refusals.json case `{id}` has no CLI request: add one"),
        }
        .into_iter()
        .map(String::from)
        .collect();
        // A registration writes its result as JSON, a render an image.
        let out = out.with_extension(if args[0] == "register" { "json" } else { "npy" });
        let args = [args, vec!["--out".into(), out.display().to_string()]].concat();
        let (ok, err) = run(lfdrr().args(&args));
        assert!(!ok, "{}: {args:?} was not refused", case.id);
        case.assert_refused("CLI", &err);
        assert!(
            !out.exists(),
            "{}: {args:?} left {}",
            case.id,
            out.display()
        );
    }
}
