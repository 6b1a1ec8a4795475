//! Registration on lavapipe with tiny fields: the GPU similarity equals its CPU twin, a known
//! pose of the phantom is recovered from a 3 mm / 3 deg start (one view and two), and the CLI
//! answers the same pose and refuses bad X-rays by name.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::gpu;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::{BeamGeometry, Detector, Frame, Pose};
use lfdrr::gpu::kernel::storage_init;
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::layout::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::register::similarity::{moments_cpu, GpuSimilarity, GpuTarget, Measure, Target};
use lfdrr::register::xray::Image;
use lfdrr::register::{mtre_points, pose_in_view, register, Gpu, Options, View};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::projector::{Projector, Raymarch};
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::volume::phantom::Phantom;
use lfdrr::volume::Volume;

fn tmp(name: &str) -> common::Scratch {
    common::scratch("register", name)
}

fn phantom() -> Volume {
    Phantom::thorax()
        .voxelize([48, 40, 48], [6.0, 5.0, 5.0], 1)
        .unwrap()
}

fn space() -> ProjectionSpace {
    ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 6.0,
    }
}

fn geometry(vol: &Volume, gantry_deg: f64, px: u32) -> BeamGeometry {
    let sp = space();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.gantry_deg = gantry_deg;
    geo.detector = Detector::from_field(px, px, sp.field_mm, sp.d_si_mm, 1600.0).unwrap();
    geo
}

/// A tiny 2PP field of the phantom in the frame of `geo`.
fn bake_field(dev: &wgpu::Device, q: &wgpu::Queue, vol: &Volume, geo: &BeamGeometry, path: &Path) {
    let gv = GpuVolume::upload(dev, q, vol, TexelFormat::R32Float).unwrap();
    let frame = Frame::of(geo);
    let ct = BakeCt::new(vol, &gv, &frame);
    let layout = Slab2ppLayout::new(
        &space(),
        Slab2ppConfig {
            z_st_mm: -40.0,
            z_uv_mm: 110.0,
            st_step_mm: 2.5,
            uv_step_mm: 2.5,
        },
    )
    .unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(dev, Sampling::Manual).unwrap();
    bake(dev, q, &baker, &ct, &layout, path, &BakeOptions::default()).unwrap();
}

fn image(px: Vec<f32>, geo: &BeamGeometry) -> Image {
    Image {
        cols: geo.detector.cols,
        rows: geo.detector.rows,
        pixels: px,
    }
}

#[test]
fn gpu_similarity_equals_its_cpu_twin() {
    let ctx = gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let vol = phantom();
    let geo = geometry(&vol, 0.0, 40);
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float).unwrap();
    let march = GpuRaymarcher::new(dev, Sampling::Manual).unwrap();
    let rm = Raymarch::new(dev, q, &march, &gv, 0.5);
    let xray = ExactRenderer::new(&vol).render(&geo.ray_fan(&Pose::IDENTITY));
    let poses = [
        Pose::IDENTITY,
        Pose::new([2.0, -1.0, 3.0], [4.0, -2.0, 1.0]),
        Pose::new([0.0, 0.0, 0.0], [-6.0, 0.0, 0.0]),
    ];
    let host = rm.project(&geo, &poses).unwrap();
    let n_px = geo.detector.len();
    let sim = GpuSimilarity::new(dev).unwrap();
    // A mask leaving out the left quarter.
    let mask: Vec<bool> = (0..n_px).map(|i| i % 40 >= 10).collect();
    for measure in [Measure::Ncc, Measure::Gc] {
        for mask in [None, Some(&mask[..])] {
            let target = Target::new(&xray, mask, 40, 40, measure).unwrap();
            let gt = GpuTarget::upload(dev, target.clone());
            let buf = rm.project_on_device(&geo, &poses).unwrap().unwrap();
            let on_gpu = sim.moments(dev, q, &gt, &buf, poses.len()).unwrap();
            for (i, m) in on_gpu.iter().enumerate() {
                let cpu = moments_cpu(&target, &host[i * n_px..(i + 1) * n_px]);
                let (sg, sc) = (target.score(m).unwrap(), target.score(&cpu).unwrap());
                println!(
                    "{measure:?} mask {} pose {i}: gpu {sg:.9} cpu {sc:.9}",
                    mask.is_some()
                );
                assert!((sg - sc).abs() < 2e-6, "{measure:?} pose {i}: {sg} vs {sc}");
                // Sums of values near zero (gradients) compared at the scale of their squares.
                for c in 0..2 {
                    let scale = (cpu.sums[c][1] * n_px as f64).sqrt();
                    for k in 0..3 {
                        let (a, b) = (m.sums[c][k], cpu.sums[c][k]);
                        let tol = if k == 0 { 1e-5 * scale } else { 1e-5 * b.abs() };
                        assert!(
                            (a - b).abs() <= tol.max(1e-9),
                            "{measure:?} pose {i} sum {c},{k}: {a} vs {b}"
                        );
                    }
                }
                assert_eq!(m.non_finite, 0);
            }
            // The truth scores 1 against itself only up to the ray-march's difference from the
            // exact renderer, and a shifted pose scores less.
            let s: Vec<f64> = on_gpu.iter().map(|m| target.score(m).unwrap()).collect();
            let floor = if measure == Measure::Ncc { 0.99 } else { 0.9 };
            assert!(s[0] > floor && s[0] > s[1] && s[0] > s[2], "{s:?}");
        }
    }
    // Non-finite pixels are counted and refused, not scored.
    let mut bad = host[..n_px].to_vec();
    bad[5] = f32::NAN;
    bad[700] = f32::INFINITY;
    let buf = storage_init(dev, "test drrs", bytemuck::cast_slice(&bad));
    let target = Target::new(&xray, None, 40, 40, Measure::Ncc).unwrap();
    let gt = GpuTarget::upload(dev, target.clone());
    let m = sim.moments(dev, q, &gt, &buf, 1).unwrap();
    assert_eq!(m[0].non_finite, 2);
    assert_eq!(moments_cpu(&target, &bad).non_finite, 2);
    let e = target.score(&m[0]).unwrap_err().to_string();
    assert!(e.contains("2 DRR pixels are not finite"), "{e}");
    // An X-ray without contrast is refused by name.
    let e = Target::new(&vec![1.0; n_px], None, 40, 40, Measure::Ncc)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no contrast"), "{e}");
}

/// A start `deg` degrees and `mm` mm away from `truth`, in a random direction.
fn start_near(truth: &Pose, deg: f64, mm: f64, rng: &mut SplitMix) -> Pose {
    let mut unit = |len: f64| {
        let v: [f64; 3] = std::array::from_fn(|_| rng.range(-1.0, 1.0));
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|c| c / n * len)
    };
    let (r, t) = (unit(deg), unit(mm));
    Pose::new(
        std::array::from_fn(|i| truth.rotation_deg[i] + r[i]),
        std::array::from_fn(|i| truth.translation_mm[i] + t[i]),
    )
}

#[test]
fn a_known_pose_is_recovered_from_a_3mm_3deg_start_one_view_and_two() {
    let ctx = gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let vol = phantom();
    let dir = tmp("known");
    let geos = [geometry(&vol, 0.0, 64), geometry(&vol, 90.0, 64)];
    let paths = [dir.join("g0.zarr"), dir.join("g90.zarr")];
    let t_bake = std::time::Instant::now();
    for (g, p) in geos.iter().zip(&paths) {
        bake_field(dev, q, &vol, g, p);
    }
    let sessions: Vec<FieldSession> = paths
        .iter()
        .map(|p| {
            FieldSession::open(
                dev,
                q,
                p,
                Some(&vol),
                &Renderers::default(),
                DeviceChoice::Gpu,
            )
            .unwrap()
        })
        .collect();
    let projectors: Vec<_> = sessions.iter().map(|s| s.projector(dev, q)).collect();
    println!(
        "2 fields of {} samples baked and opened in {:.1} s",
        sessions[0].total_samples,
        t_bake.elapsed().as_secs_f64()
    );
    let truth = Pose::new([1.5, -1.0, 0.5], [3.0, -2.0, 2.5]);
    // X-rays from the ray-march (h = 0.5 voxel), not from the field: the light field's 4-D
    // interpolation is what the registration must see through. (X-rays from the exact renderer
    // carry, on this 5-6 mm phantom, a model bias of piecewise-constant against trilinear
    // voxels that moves the one-view optimum ~0.9 mm in depth: measured, and left to the
    // registration experiment on a real CT.)
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float).unwrap();
    let march = GpuRaymarcher::new(dev, Sampling::Manual).unwrap();
    let rm = Raymarch::new(dev, q, &march, &gv, 0.5);
    let xrays: Vec<Image> = geos
        .iter()
        .map(|g| {
            let t = pose_in_view(
                &truth,
                &(g.ct_from_beam().inverse() * geos[0].ct_from_beam()),
            );
            image(rm.project(g, &[t]).unwrap(), g)
        })
        .collect();
    let sim = GpuSimilarity::new(dev).unwrap();
    let gpu = Gpu {
        device: dev,
        queue: q,
        similarity: &sim,
        between: None,
    };
    let points = mtre_points(100.0);
    let mut rng = SplitMix(7);
    for n_views in [1, 2] {
        for measure in [Measure::Ncc, Measure::Gc] {
            let views: Vec<View> = (0..n_views)
                .map(|i| {
                    View::new(
                        format!("view {i}"),
                        &projectors[i],
                        geos[i],
                        xrays[i].clone(),
                        None,
                        &geos[0],
                    )
                    .unwrap()
                })
                .collect();
            let init = start_near(&truth, 3.0, 3.0, &mut rng);
            let opts = Options::for_detector(measure, 64, 64);
            let out = register(Some(gpu), &views, init, &opts, &mut |l| {
                println!("  level {}: {l:?}", l.factor)
            })
            .unwrap();
            let got = Pose::new(
                [out.pose[0], out.pose[1], out.pose[2]],
                [out.pose[3], out.pose[4], out.pose[5]],
            );
            let before = init.mtre_mm(&truth, &points);
            let after = got.mtre_mm(&truth, &points);
            println!(
                "{n_views} view(s), {measure:?}: start {init} (mTRE {before:.2} mm) -> {got} \
                 (mTRE {after:.3} mm), {:.6}, {} iterations, {} DRRs, {:.2} s, converged {}",
                out.similarity, out.iterations, out.drrs, out.seconds, out.converged
            );
            assert!(
                out.converged,
                "{n_views} views {measure:?} did not converge"
            );
            // Bars near what it measures: one view leaves depth loose (0.22 and 0.29 mm), two
            // orthogonal views pin it (0.014 and 0.022 mm).
            let bar = if n_views == 1 { 0.35 } else { 0.05 };
            assert!(
                after < bar,
                "{n_views} views {measure:?}: mTRE {after:.3} mm from {before:.2} mm (bar {bar})"
            );
            assert_eq!(out.views.len(), n_views);
        }
    }
}

fn lfdrr() -> Command {
    common::lfdrr()
}

/// Runs and returns (success, stderr + stdout).
fn run(cmd: &mut Command) -> (bool, String) {
    let out = cmd.output().expect("lfdrr runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout),
    )
}

fn pose_of(json: &serde_json::Value) -> Pose {
    let p: Vec<f64> = json["pose"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    Pose::new([p[0], p[1], p[2]], [p[3], p[4], p[5]])
}

#[test]
fn the_cli_registers_a_rendered_xray_and_refuses_bad_ones_by_name() {
    let d = tmp("cli");
    let vol = phantom();
    let ct = d.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
    let space_toml = d.join("space.toml");
    std::fs::write(&space_toml, space().to_toml()).unwrap();
    let field = d.join("f.zarr");
    let (ok, err) = run(lfdrr()
        .args(["bake", "--ct"])
        .arg(&ct)
        .arg("--space")
        .arg(&space_toml)
        .args([
            "--z-st",
            "-40",
            "--z-uv",
            "110",
            "--st-step",
            "4",
            "--uv-step",
            "4",
            "--out",
        ])
        .arg(&field));
    assert!(ok, "{err}");
    // The X-ray: a ray-marched DRR at a known pose, as an intensity image with a gain.
    let truth = "1.5,-1,0.5,3,-2,2.5";
    let xray = d.join("xray.npy");
    let (ok, err) = run(lfdrr()
        .args(["render", "--ct"])
        .arg(&ct)
        .args([
            "--pose",
            truth,
            "--pixels",
            "64",
            "--field",
            "160",
            "--quantity",
        ])
        .args(["intensity", "--out"])
        .arg(&xray));
    assert!(ok, "{err}");
    let out = d.join("result.json");
    let overlay = d.join("overlay.png");
    let register = |xray: &Path, extra: &[&str], out: &Path| {
        run(lfdrr()
            .args(["register", "--lf"])
            .arg(&field)
            .arg("--xray")
            .arg(xray)
            .args(["--pixels", "64", "--field", "160"])
            .args(["--init", "0,0,0,0,0,0", "--out"])
            .arg(out)
            .args(extra))
    };
    let (ok, err) = register(
        &xray,
        &[
            "--xray-quantity",
            "intensity",
            "--overlay",
            overlay.to_str().unwrap(),
        ],
        &out,
    );
    assert!(ok, "{err}");
    assert!(err.contains("level 1/2 (32x32)"), "a line per level: {err}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    for key in [
        "pose",
        "similarity",
        "converged",
        "iterations",
        "drrs",
        "seconds",
        "views",
    ] {
        assert!(json.get(key).is_some(), "result.json lacks {key}: {json}");
    }
    assert_eq!(json["converged"], true);
    let got = pose_of(&json);
    let mtre = got.mtre_mm(&truth.parse().unwrap(), &mtre_points(100.0));
    println!("CLI: {got} (mTRE {mtre:.3} mm) in {} s", json["seconds"]);
    assert!(mtre < 1.0, "CLI registration: {got}, mTRE {mtre:.3} mm");
    assert!(std::fs::read(&overlay).unwrap().starts_with(b"\x89PNG"));

    // Not converged: the result is written with "converged": false and the exit is non-zero.
    let short = d.join("short.json");
    let (ok, err) = register(
        &xray,
        &["--xray-quantity", "intensity", "--max-iters", "2"],
        &short,
    );
    assert!(!ok && err.contains("did not converge"), "{err}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&short).unwrap()).unwrap();
    assert_eq!(json["converged"], false);
    assert!(json.get("budget_spent").is_none(), "no budget, none spent");

    // A DRR budget stops the solver with its best pose so far, and the result says so.
    let budget = d.join("budget.json");
    let (ok, err) = register(
        &xray,
        &["--xray-quantity", "intensity", "--max-drrs", "40"],
        &budget,
    );
    assert!(!ok && err.contains("stopped on its DRR budget"), "{err}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&budget).unwrap()).unwrap();
    assert_eq!(json["budget_spent"], true);
    assert_eq!(json["converged"], false);
    // The solver's 40 and one DRR to score the view at the result.
    assert!(json["drrs"].as_u64().unwrap() <= 41, "{}", json["drrs"]);

    // Bad X-rays are refused by name, and nothing is written.
    let write_npy = |name: &str, px: &[f32], shape: &[usize]| {
        let p = d.join(name);
        std::fs::write(&p, lfdrr::output::npy_bytes(px, shape)).unwrap();
        p
    };
    let mut nan = vec![1.0f32; 64 * 64];
    nan[64 * 3 + 5] = f32::NAN;
    let mut zero = vec![100.0f32; 64 * 64];
    zero[7] = 0.0;
    let cases: Vec<(PathBuf, Vec<&str>, &str)> = vec![
        (
            write_npy("nan.npy", &nan, &[64, 64]),
            vec![],
            "pixel (row 3, col 5) is NaN",
        ),
        (
            write_npy("small.npy", &vec![1.0; 32 * 32], &[32, 32]),
            vec![],
            "the image is 32x32 pixels, its detector 64x64",
        ),
        (
            write_npy("zero.npy", &zero, &[64, 64]),
            vec!["--xray-quantity", "intensity"],
            "an intensity image must be > 0",
        ),
        (
            write_npy("flat.npy", &vec![1.0; 64 * 64], &[64, 64]),
            vec![],
            "no contrast",
        ),
        (d.join("missing.npy"), vec![], "missing.npy"),
        (
            xray.clone(),
            vec!["--similarity", "mi"],
            "expected ncc or gc",
        ),
        (xray.clone(), vec!["--levels", "4,0"], "--levels"),
        (
            xray.clone(),
            vec![
                "--mask",
                xray.to_str().unwrap(),
                "--mask",
                xray.to_str().unwrap(),
            ],
            "`masks`: 2 for 1 X-rays: none, or one mask per X-ray",
        ),
        (
            xray.clone(),
            vec!["--levels", "1,2"],
            "at most 6 factors, strictly decreasing",
        ),
        (
            xray.clone(),
            vec!["--tolerance", "1e-300"],
            "`tolerance`: 1e-300: must lie between 1e-12 and 0.1",
        ),
    ];
    for (x, extra, needle) in cases {
        let bad_out = d.join("bad.json");
        let (ok, err) = register(&x, &extra, &bad_out);
        assert!(
            !ok && err.contains(needle),
            "{}: wanted `{needle}` in {err}",
            x.display()
        );
        assert!(!bad_out.exists(), "nothing written for {}", x.display());
    }
    let (ok, err) = register(&xray, &[], &d.join("r.txt"));
    assert!(!ok && err.contains("the result is JSON"), "{err}");
    let (ok, err) = register(
        &xray,
        &["--method", "raymarch", "--device", "cpu"],
        &d.join("dev.json"),
    );
    assert!(
        !ok && err.contains("--device chooses the light-field renderer"),
        "{err}"
    );

    // The same X-ray as a DICOM RT Image (16-bit with a rescale slope): its tags give the
    // detector (4 mm pitch at SID 1600 for 64 px over 160 mm at the isocenter), no flags.
    let intensity = lfdrr::register::xray::read_image(&xray).unwrap();
    let max = intensity.pixels.iter().cloned().fold(0.0f32, f32::max) as f64;
    let dcm = d.join("xray.dcm");
    write_rt_image(&dcm, &intensity, max / 60000.0, [4.0, 4.0], 0.0);
    let dcm_out = d.join("dcm.json");
    let (ok, err) = run(lfdrr()
        .args(["register", "--lf"])
        .arg(&field)
        .arg("--xray")
        .arg(&dcm)
        .args(["--xray-quantity", "intensity", "--out"])
        .arg(&dcm_out));
    assert!(ok, "{err}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&dcm_out).unwrap()).unwrap();
    let got_dcm = pose_of(&json);
    let mtre_dcm = got_dcm.mtre_mm(&truth.parse().unwrap(), &mtre_points(100.0));
    println!("CLI from DICOM: {got_dcm} (mTRE {mtre_dcm:.3} mm)");
    assert!(mtre_dcm < 1.0, "from DICOM: mTRE {mtre_dcm:.3} mm");
    // A GantryAngle the field was not baked at is refused by name.
    let g90 = d.join("g90.dcm");
    write_rt_image(&g90, &intensity, max / 60000.0, [4.0, 4.0], 90.0);
    let (ok, err) = run(lfdrr()
        .args(["register", "--lf"])
        .arg(&field)
        .arg("--xray")
        .arg(&g90)
        .args(["--xray-quantity", "intensity", "--out"])
        .arg(d.join("g90.json")));
    assert!(!ok && err.contains("GantryAngle 90"), "{err}");
}

/// A decimal string of at most 16 characters (DICOM DS).
fn ds16(v: f64) -> String {
    let t = format!("{v:.12}");
    t[..t.len().min(16)].to_string()
}

/// A DICOM RT Image of `img` (16-bit, value = pixel * `slope`), ImagePlanePixelSpacing
/// `[row spacing, column spacing]`, RTImageSID 1600, RadiationMachineSAD 1000.
fn write_rt_image(path: &Path, img: &Image, slope: f64, spacing: [f64; 2], gantry: f64) {
    use dicom_core::value::PrimitiveValue;
    use dicom_core::{DataElement, Tag, VR};
    use dicom_dictionary_std::{tags, uids};
    use dicom_object::{FileMetaTableBuilder, InMemDicomObject};
    let s = |tag: Tag, vr: VR, v: &str| DataElement::new(tag, vr, PrimitiveValue::from(v));
    let us = |tag: Tag, v: u16| DataElement::new(tag, VR::US, PrimitiveValue::from(v));
    let mut px = Vec::new();
    for v in &img.pixels {
        let q = (*v as f64 / slope).round().clamp(1.0, 65535.0) as u16;
        px.extend_from_slice(&q.to_le_bytes());
    }
    let obj = InMemDicomObject::from_element_iter([
        s(tags::SOP_CLASS_UID, VR::UI, uids::RT_IMAGE_STORAGE),
        s(tags::SOP_INSTANCE_UID, VR::UI, "2.25.1234567"),
        s(tags::MODALITY, VR::CS, "RTIMAGE"),
        s(tags::RT_IMAGE_PLANE, VR::CS, "NORMAL"),
        s(tags::RT_IMAGE_SID, VR::DS, "1600"),
        s(tags::RADIATION_MACHINE_SAD, VR::DS, "1000"),
        s(
            tags::IMAGE_PLANE_PIXEL_SPACING,
            VR::DS,
            &format!("{}\\{}", spacing[0], spacing[1]),
        ),
        s(tags::GANTRY_ANGLE, VR::DS, &format!("{gantry}")),
        s(tags::X_RAY_IMAGE_RECEPTOR_TRANSLATION, VR::DS, "0\\0\\-600"),
        us(tags::SAMPLES_PER_PIXEL, 1),
        s(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"),
        us(tags::ROWS, img.rows as u16),
        us(tags::COLUMNS, img.cols as u16),
        us(tags::BITS_ALLOCATED, 16),
        us(tags::BITS_STORED, 16),
        us(tags::HIGH_BIT, 15),
        us(tags::PIXEL_REPRESENTATION, 0),
        s(tags::RESCALE_SLOPE, VR::DS, &ds16(slope)),
        s(tags::RESCALE_INTERCEPT, VR::DS, "0"),
        DataElement::new(tags::PIXEL_DATA, VR::OW, PrimitiveValue::from(px)),
    ]);
    obj.with_meta(FileMetaTableBuilder::new().transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN))
        .unwrap()
        .write_to_file(path)
        .unwrap();
}

#[test]
fn a_hand_built_rt_image_gives_its_pitch_columns_first() {
    // 4 columns, 3 rows, ImagePlanePixelSpacing 0.5\2.0 = 0.5 mm between rows, 2.0 mm between
    // columns: the pitch along columns (x) is 2.0, along rows (y) 0.5.
    let d = tmp("hand");
    let img = Image {
        cols: 4,
        rows: 3,
        pixels: (1..=12).map(|v| v as f32 * 10.0).collect(),
    };
    let p = d.join("rt.dcm");
    write_rt_image(&p, &img, 0.5, [0.5, 2.0], 90.0);
    let x = lfdrr::register::xray::read_xray(&p).unwrap();
    assert_eq!((x.image.cols, x.image.rows), (4, 3));
    assert_eq!(x.tags.pitch_mm, Some([2.0, 0.5]));
    assert_eq!(x.tags.sid_mm, Some(1600.0));
    assert_eq!(x.tags.sad_mm, Some(1000.0));
    assert_eq!(x.tags.gantry_deg, Some(90.0));
    assert_eq!(x.tags.receptor_offset_mm, Some([0.0, 0.0]));
    // Row-major, row 0 first, rescaled: stored value v / 0.5, read back v.
    for (a, b) in x.image.pixels.iter().zip(&img.pixels) {
        assert!((a - b).abs() < 1e-3, "{a} vs {b}");
    }
}

/// A start outside the field's space (tz 14 mm, the space's bound 10 mm) is moved onto it
/// and said in the outcome, as every candidate pose is clamped; the registration goes on.
#[test]
fn a_start_outside_the_space_is_clamped_onto_it() {
    use lfdrr::register::request::{FieldRef, RegisterRequest, Resources, XrayInput};
    use lfdrr::request::{GeometrySpec, Limits};
    let ctx = gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let vol = phantom();
    let dir = tmp("clamped-start");
    let geo = geometry(&vol, 0.0, 32);
    let path = dir.join("g0.zarr");
    bake_field(dev, q, &vol, &geo, &path);
    let session = FieldSession::open(
        dev,
        q,
        &path,
        None,
        &Renderers::default(),
        DeviceChoice::Auto,
    )
    .unwrap();
    let truth = Pose::new([0.5, 0.0, 0.0], [1.0, -1.0, 6.0]);
    let xray = image(
        session.projector(dev, q).project(&geo, &[truth]).unwrap(),
        &geo,
    );
    let outside = Pose::new([0.0, 0.0, 0.0], [0.0, 0.0, 14.0]);
    let req = RegisterRequest {
        xrays: vec![XrayInput::of_image("xray", xray)],
        fields: vec![FieldRef {
            meta: &session.meta,
            has_ct: false,
        }],
        geometry: vec![GeometrySpec {
            field_mm: Some(space().field_mm),
            ..GeometrySpec::default()
        }],
        init: outside,
        ..RegisterRequest::default()
    };
    let checked = req.check(&Limits::default()).unwrap();
    let sessions = [&session];
    let on = Resources {
        gpu: Some((dev, q)),
        sessions: &sessions,
        ..Resources::default()
    };
    let r = checked.run(on, &mut |_| {}).unwrap();
    let start = r.outcome.start_clamped.expect("the start was clamped");
    println!(
        "start {outside} clamped to {start:?}; result {:?}; {:?}",
        r.outcome.pose, r.outcome.levels
    );
    // Moved in along the segment from the identity until its first simplex (2 mm) fits: tz
    // 8 mm.
    assert!((start[5] - 8.0).abs() < 1e-3 && start[..5].iter().all(|v| v.abs() < 1e-9));
    assert!(r.outcome.levels[0].clamped >= 1);
    let json = serde_json::to_value(&r).unwrap();
    assert!(json["start_clamped"].is_array(), "{json}");
    // In the plane the pose is found (one view leaves the depth loose).
    let off = (0..5)
        .map(|i| (r.outcome.pose[i] - truth.to_array()[i]).abs())
        .fold(0.0, f64::max);
    assert!(off < 0.2, "{:?}", r.outcome.pose);
}
