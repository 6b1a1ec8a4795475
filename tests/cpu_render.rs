//! The native CPU light-field renderer (`lightfield::cpu_render`) against the WGSL renderer's CPU
//! twin (`layout::render_cpu`): bit for bit, NaN exactly where the twin's is, for 2PP, DPP and
//! DPP equal-area fields with f32, f16 and u16 samples, at the centre, at random valid poses, at
//! the bounds of the projection space and beyond them (where taps fall outside the windows), on
//! a detector wider than the field too. Then the CLI: `render --lf --device cpu` writes the
//! library's CPU image, `--device gpu` the GPU renderer's, and `auto` picks the CPU renderer on
//! a CPU adapter.

mod common;

use std::path::Path;
use std::process::Command;

use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::lightfield::cpu_render::{f16_to_f32, CpuField, CpuLayout};
use lfdrr::lightfield::layout::{
    render_cpu, DirGrid, DppConfig, DppLayout, FanBeam, Layout, Slab2ppConfig, Slab2ppLayout,
};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::samples::SampleData;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderDevice};
use lfdrr::physics::Quantity;

#[test]
fn f16_widening_is_halfs_for_every_pattern() {
    for bits in 0..=u16::MAX {
        let h = half::f16::from_bits(bits);
        assert_eq!(
            f16_to_f32(h).to_bits(),
            h.to_f32().to_bits(),
            "f16 bits {bits:#06x}"
        );
    }
}

#[test]
fn the_inline_floor_is_floor_for_every_f32() {
    use lfdrr::lightfield::cpu_render::floor_f32;
    use rayon::prelude::*;
    let bad = (0..=u16::MAX as u32)
        .into_par_iter()
        .map(|hi| {
            (0..=u16::MAX as u32)
                .filter(|lo| {
                    let x = f32::from_bits(hi << 16 | lo);
                    let (a, b) = (floor_f32(x), x.floor());
                    !(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()))
                })
                .count()
        })
        .sum::<usize>();
    assert_eq!(bad, 0, "patterns where floor_f32 differs from f32::floor");
}

/// Samples of every type: pseudo-random WEPL-like values (0..600 mm) with zeros, so that every
/// tap and weight shows; the f16 ones include subnormals.
fn samples_of(n: usize, seed: u64) -> [SampleData; 3] {
    let mut rng = SplitMix(seed);
    let v: Vec<f32> = (0..n)
        .map(|i| match i % 17 {
            0 => 0.0,
            1 => 3.0e-6, // an f16 subnormal
            _ => (rng.next_f64() * 600.0) as f32,
        })
        .collect();
    let scale = 600.0 / 65535.0;
    [
        SampleData::quantize(&v, lfdrr::lightfield::store::SampleType::F32, scale).0,
        SampleData::quantize(&v, lfdrr::lightfield::store::SampleType::F16, scale).0,
        SampleData::quantize(&v, lfdrr::lightfield::store::SampleType::U16, scale).0,
    ]
}

/// The poses: centre, random valid ones, every bound of the space (each translation at
/// +-pd, each rotation at +-tau, corners of both), and poses beyond them.
fn poses(space: &ProjectionSpace) -> Vec<Pose> {
    let (pd, tau) = (space.pd_max_mm, space.tau_deg);
    let mut out = vec![Pose::IDENTITY];
    let mut rng = SplitMix(7);
    out.extend((0..4).map(|_| space.sample_pose(&mut rng)));
    for a in 0..3 {
        for sign in [-1.0, 1.0] {
            let mut t = [0.0; 3];
            t[a] = sign * pd[a];
            out.push(Pose::new([0.0; 3], t));
            let mut r = [0.0; 3];
            r[a] = sign * tau;
            out.push(Pose::new(r, [0.0; 3]));
            out.push(Pose::new(r, [sign * pd[0], -sign * pd[1], sign * pd[2]]));
        }
    }
    // Beyond the space: taps outside the windows, NaN.
    out.push(Pose::new([1.8 * tau, 0.0, 0.0], [2.0 * pd[0], 0.0, 0.0]));
    out.push(Pose::new(
        [0.0, -2.0 * tau, 0.0],
        [0.0, 3.0 * pd[1], -2.0 * pd[2]],
    ));
    out
}

fn geometry(cols: u32, rows: u32, field_mm: f64) -> BeamGeometry {
    let mut geo = BeamGeometry::reference(glam::DVec3::ZERO);
    geo.detector = Detector::from_field(cols, rows, [field_mm, field_mm], 1000.0, 1600.0).unwrap();
    geo
}

/// Renders every pose of `space` with the CPU renderer (all fans in one call) and with the twin
/// (fan by fan), requiring equal bits; returns (pixels compared, NaN pixels).
fn check<L: CpuLayout>(layout: &L, space: &ProjectionSpace, geo: &BeamGeometry) -> (usize, usize) {
    let (cols, rows) = (geo.detector.cols, geo.detector.rows);
    let n_px = (cols * rows) as usize;
    let fans: Vec<FanBeam> = poses(space)
        .iter()
        .map(|p| FanBeam::from(&geo.ray_fan_beam(p)))
        .collect();
    let (mut total, mut nan) = (0, 0);
    for samples in samples_of(layout.total_samples() as usize, 11) {
        let t = samples.sample_type();
        let twins: Vec<Vec<f32>> = fans
            .iter()
            .map(|fan| render_cpu(layout, &samples, fan, cols, rows))
            .collect();
        // Widened to f32 at load (the default) and converted per tap: the same bits.
        for widen in [true, false] {
            let cpu = CpuField::new_with(layout, samples.clone(), widen).unwrap();
            let all = cpu.render(&fans, cols, rows);
            assert_eq!(all.len(), fans.len() * n_px);
            for (f, twin) in twins.iter().enumerate() {
                let mine = &all[f * n_px..(f + 1) * n_px];
                for (i, (a, b)) in mine.iter().zip(twin).enumerate() {
                    let same = a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
                    assert!(
                        same,
                        "{} {t:?} widen {widen} fan {f} pixel ({}, {}): CPU renderer {a:e} ({:#010x}), twin {b:e} ({:#010x})",
                        L::KIND,
                        i / cols as usize,
                        i % cols as usize,
                        a.to_bits(),
                        b.to_bits()
                    );
                }
                total += n_px;
                nan += twin.iter().filter(|v| v.is_nan()).count();
            }
            // One fan alone renders the same as within a batch.
            let one = cpu.render(&fans[3..4], cols, rows);
            assert_eq!(
                one.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                all[3 * n_px..4 * n_px]
                    .iter()
                    .map(|v| v.to_bits())
                    .collect::<Vec<_>>()
            );
        }
    }
    eprintln!(
        "{} {:?}: {total} pixels bitwise equal to the twin, {nan} of them NaN in both",
        L::KIND,
        layout.config()
    );
    (total, nan)
}

fn two_plane(space: &ProjectionSpace) -> Slab2ppLayout {
    Slab2ppLayout::new(
        space,
        Slab2ppConfig {
            z_st_mm: -40.0,
            z_uv_mm: 200.0,
            st_step_mm: 7.0,
            uv_step_mm: 5.0,
        },
    )
    .unwrap()
}

fn dpp(space: &ProjectionSpace, grid: DirGrid) -> DppLayout {
    DppLayout::new(
        space,
        DppConfig {
            grid,
            dir_step_deg: 1.5,
            pos_step_mm: 5.0,
        },
    )
    .unwrap()
}

#[test]
fn the_cpu_renderer_is_the_twin_bit_for_bit() {
    let space = ProjectionSpace::REFERENCE;
    // The reference detector's rays (61 x 47 pixels, not square: rows and columns are not
    // swapped), a wider one whose outer pixels look beyond the field (NaN there), and rows
    // longer than the 2PP renderer's segment of 128 pixels (two whole segments and a part:
    // its cells are found anew in every segment), finer than the lattice so that runs of
    // pixels share a cell across a segment's edge.
    for geo in [
        geometry(61, 47, 200.0),
        geometry(40, 36, 320.0),
        geometry(300, 7, 240.0),
    ] {
        let (n, nan) = check(&two_plane(&space), &space, &geo);
        assert!(n > 0 && nan > 0 && nan < n, "2PP: {nan} NaN of {n}");
        for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
            let (n, nan) = check(&dpp(&space, grid), &space, &geo);
            assert!(n > 0 && nan > 0 && nan < n, "{grid:?}: {nan} NaN of {n}");
        }
    }
}

#[test]
fn a_field_of_the_wrong_length_is_refused() {
    let space = ProjectionSpace::REFERENCE;
    let layout = two_plane(&space);
    let short = SampleData::F32(vec![1.0; layout.total_samples() as usize - 1]);
    let err = CpuField::new(&layout, short).err().expect("refused");
    assert!(err.to_string().contains("samples"), "{err}");
}

/// In-library speed, release builds only: `cargo test --release --test cpu_render -- --ignored
/// --nocapture`. A 512² DRR of a 2PP field like a 32 MiB planned one (st 2 mm, uv 2 mm), every
/// sample type, against the twin.
#[test]
#[ignore]
fn timing_512() {
    let space = ProjectionSpace::REFERENCE;
    let geo = geometry(512, 512, 200.0);
    let fans: Vec<FanBeam> = poses(&space)[..5]
        .iter()
        .map(|p| FanBeam::from(&geo.ray_fan_beam(p)))
        .collect();
    fn time<L: CpuLayout>(layout: &L, fans: &[FanBeam]) {
        // Smooth WEPL-like values with runs of zeros (air), no subnormals: what a bake holds.
        let v: Vec<f32> = (0..layout.total_samples() as usize)
            .map(|i| ((i % 1000) as f32 - 100.0).max(0.0) * 0.5)
            .collect();
        let scale = 600.0 / 65535.0;
        use lfdrr::lightfield::store::SampleType as T;
        for t in [T::F32, T::F16, T::U16] {
            let samples = SampleData::quantize(&v, t, scale).0;
            let cpu = CpuField::new(layout, samples.clone()).unwrap();
            let best = |f: &dyn Fn()| {
                f();
                (0..5)
                    .map(|_| {
                        let t = std::time::Instant::now();
                        f();
                        t.elapsed().as_secs_f64() * 1e3 / fans.len() as f64
                    })
                    .fold(f64::INFINITY, f64::min)
            };
            let ms_cpu = best(&|| {
                std::hint::black_box(cpu.render(fans, 512, 512));
            });
            let ms_twin = best(&|| {
                for f in fans {
                    std::hint::black_box(render_cpu(layout, &samples, f, 512, 512));
                }
            });
            eprintln!(
                "{} {:?} ({} samples): CPU renderer {ms_cpu:.2} ms / 512² DRR, twin {ms_twin:.2} ms ({:.1}x)",
                L::KIND,
                samples.sample_type(),
                layout.total_samples(),
                ms_twin / ms_cpu
            );
        }
    }
    let slab = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: -80.0,
            z_uv_mm: 170.0,
            st_step_mm: 2.5,
            uv_step_mm: 2.0,
        },
    )
    .unwrap();
    time(&slab, &fans);
    for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
        let d = DppLayout::new(
            &space,
            DppConfig {
                grid,
                dir_step_deg: 0.5,
                pos_step_mm: 2.0,
            },
        )
        .unwrap();
        time(&d, &fans);
    }
}

// ---- the CLI ----

use common::lfdrr;

fn tmp(name: &str) -> common::Scratch {
    common::scratch("cpu", name)
}

/// Runs; panics with stderr on failure; returns stderr.
fn run(cmd: &mut Command) -> String {
    let out = cmd.output().expect("lfdrr runs");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    err
}

/// The float32 data of a `.npy` file (little-endian, C order).
fn npy_f32(path: &Path) -> Vec<f32> {
    let b = std::fs::read(path).unwrap();
    assert!(b.starts_with(b"\x93NUMPY"));
    let (start, header) = match b[6] {
        1 => (10 + u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        _ => (
            12 + u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize,
            12,
        ),
    };
    let h = String::from_utf8_lossy(&b[header..start]);
    assert!(h.contains("<f4") && h.contains("False"), "{h}");
    b[start..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn cli_device_cpu_writes_the_librarys_image_and_gpu_stays_on_the_gpu() {
    let ctx = common::gpu();
    let d = tmp("cli");
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 1)
        .unwrap();
    let ct = d.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
    let poses_txt = d.join("poses.txt");
    std::fs::write(
        &poses_txt,
        "0 0 0 0 0 0\n5,-5,2,10,-10,20\n-3,2,-1,-7,4,-12\n",
    )
    .unwrap();
    let poses: Vec<Pose> = [
        Pose::IDENTITY,
        Pose::new([5.0, -5.0, 2.0], [10.0, -10.0, 20.0]),
        Pose::new([-3.0, 2.0, -1.0], [-7.0, 4.0, -12.0]),
    ]
    .to_vec();
    for (param, sample) in [("2pp", "f16"), ("dpp", "u16"), ("dpp-equal-area", "f32")] {
        let field = d.join(format!("{param}.zarr"));
        let mut bake = lfdrr();
        bake.args(["bake", "--ct"])
            .arg(&ct)
            .args(["--param", param, "--sample", sample]);
        if param == "2pp" {
            bake.args([
                "--z-st",
                "-60",
                "--z-uv",
                "60",
                "--st-step",
                "12",
                "--uv-step",
                "12",
            ]);
        } else {
            bake.args(["--dir-step", "3", "--pos-step", "12"]);
        }
        run(bake.arg("--out").arg(&field));
        let out = |dev: &str| d.join(format!("{param}-{dev}.npy"));
        let render = |dev: &str| {
            run(lfdrr()
                .args(["render", "--lf"])
                .arg(&field)
                .arg("--poses")
                .arg(&poses_txt)
                .args(["--pixels", "48,40", "--device", dev, "--out"])
                .arg(out(dev)))
        };
        let err_cpu = render("cpu");
        assert!(err_cpu.contains("CPU renderer"), "{err_cpu}");
        let err_gpu = render("gpu");
        assert!(err_gpu.contains("GPU renderer"), "{err_gpu}");
        let err_auto = render("auto");
        let auto = DeviceChoice::Auto.resolve(ctx.info.device_type);
        let want = match auto {
            RenderDevice::Cpu => "CPU renderer",
            RenderDevice::Gpu => "GPU renderer",
        };
        assert!(
            err_auto.contains(want),
            "auto on {:?}: {err_auto}",
            ctx.info.device_type
        );

        // The library's images, as the CLI renders them (line integrals, mu 0.02 /mm).
        let library = |choice: DeviceChoice| {
            let s = FieldSession::open(
                &ctx.device,
                &ctx.queue,
                &field,
                None,
                &Renderers::default(),
                choice,
            )
            .unwrap();
            let geo = s
                .meta
                .render_geometry(
                    Detector::from_field(48, 40, [200.0, 200.0], 1000.0, 1600.0).unwrap(),
                    1600.0,
                )
                .unwrap();
            let (mut img, _) = s
                .render(
                    &ctx.device,
                    &ctx.queue,
                    &geo,
                    &poses,
                    lfdrr::request::Fallback::Refuse,
                )
                .unwrap();
            Quantity::LineIntegral.apply(&mut img, lfdrr::physics::MU_WATER_DEFAULT as f32);
            (s.render_device(), img)
        };
        let (on_cpu, lib_cpu) = library(DeviceChoice::Cpu);
        let (on_gpu, lib_gpu) = library(DeviceChoice::Gpu);
        assert_eq!((on_cpu, on_gpu), (RenderDevice::Cpu, RenderDevice::Gpu));
        assert_eq!(lib_cpu.len(), 3 * 48 * 40);
        assert!(lib_cpu.iter().all(|v| v.is_finite()));
        assert_eq!(
            bits(&npy_f32(&out("cpu"))),
            bits(&lib_cpu),
            "{param}: --device cpu"
        );
        assert_eq!(
            bits(&npy_f32(&out("gpu"))),
            bits(&lib_gpu),
            "{param}: --device gpu"
        );
        let lib_auto = if auto == RenderDevice::Cpu {
            &lib_cpu
        } else {
            &lib_gpu
        };
        assert_eq!(
            bits(&npy_f32(&out("auto"))),
            bits(lib_auto),
            "{param}: --device auto"
        );
        // The two renderers agree to f32 rounding (the GPU's transcendentals differ in the
        // last bits for the DPP).
        let max_rel = lib_cpu
            .iter()
            .zip(&lib_gpu)
            .map(|(a, b)| ((a - b).abs() / a.abs().max(1e-3)) as f64)
            .fold(0.0, f64::max);
        eprintln!("{param} {sample}: CLI == library bitwise on both devices; |gpu - cpu| / cpu <= {max_rel:.2e}");
        assert!(
            max_rel < 1e-3,
            "{param}: GPU and CPU renderers differ by {max_rel}"
        );
    }
    // `--device` without a light field is refused; a bad value names the choices.
    let out = lfdrr()
        .args(["render", "--ct"])
        .arg(&ct)
        .args(["--device", "cpu", "--out"])
        .arg(d.join("x.npy"))
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("--lf"));
    let out = lfdrr()
        .args(["render", "--lf"])
        .arg(d.join("2pp.zarr"))
        .args(["--device", "tpu", "--out"])
        .arg(d.join("x.npy"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("auto, gpu, cpu"),
        "{err}"
    );
    // `lfdrr info` says what auto picks here.
    let info = common::lfdrr().arg("info").output().unwrap();
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(
        text.contains(&format!("--device auto picks: {}", auto_name(&ctx))),
        "{text}"
    );
}

fn auto_name(ctx: &lfdrr::gpu::GpuContext) -> &'static str {
    DeviceChoice::Auto.resolve(ctx.info.device_type).name()
}

/// Distance in units in the last place between two finite f32 of the same sign (or zeros).
fn ulps(a: f32, b: f32) -> u32 {
    let key = |v: f32| {
        let b = v.to_bits() as i64;
        if b < 0x8000_0000 {
            b
        } else {
            0x8000_0000 - b
        }
    };
    (key(a) - key(b)).unsigned_abs() as u32
}

/// The DPP twin's `atan2_f32` (f32 operations, no libm) against f64 `atan2` rounded to f32:
/// within 3 ulp over all quadrants and magnitudes, and the special values of `atan2`.
#[test]
fn atan2_f32_is_atan2_within_3_ulp() {
    use lfdrr::lightfield::layout::dpp::atan2_f32;
    let mut worst = (0u32, 0.0f32, 0.0f32);
    let mut check = |y: f32, x: f32| {
        let want = (y as f64).atan2(x as f64) as f32;
        let got = atan2_f32(y, x);
        let d = ulps(got, want);
        if d > worst.0 {
            worst = (d, y, x);
        }
    };
    // A deterministic sweep: angles all around the circle at many radii, and ratios of
    // magnitudes from 1e-30 to 1e30 (xorshift, fixed seed).
    let mut s = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    for _ in 0..2_000_000 {
        let a = (next() * 2.0 - 1.0) * std::f32::consts::PI;
        let r = 10f32.powf(next() * 8.0 - 4.0);
        check(r * a.sin(), r * a.cos());
        let (e1, e2) = (next() * 60.0 - 30.0, next() * 60.0 - 30.0);
        let sy = if next() < 0.5 { -1.0 } else { 1.0 };
        let sx = if next() < 0.5 { -1.0 } else { 1.0 };
        check(sy * 10f32.powf(e1), sx * 10f32.powf(e2));
    }
    // The unit directions the DPP renders: d.z > 0 near the beam axis.
    for i in -1000..=1000 {
        for j in -20..=20 {
            let (x, z) = ((i as f32 * 1e-3).sin(), (i as f32 * 1e-3).cos());
            check(x, z);
            check(j as f32 * 0.01, (x * x + z * z).sqrt());
        }
    }
    assert!(
        worst.0 <= 3,
        "atan2_f32({}, {}): {} ulp",
        worst.1,
        worst.2,
        worst.0
    );
    // Signs, quadrants and zeros as `atan2`'s.
    for (y, x) in [
        (0.0f32, 1.0f32),
        (-0.0, 1.0),
        (0.0, -1.0),
        (-0.0, -1.0),
        (0.0, 0.0),
        (-0.0, 0.0),
        (0.0, -0.0),
        (-0.0, -0.0),
        (1.0, 0.0),
        (-1.0, 0.0),
        (1.0, -0.0),
        (5.0, f32::INFINITY),
        (-5.0, f32::INFINITY),
        (5.0, f32::NEG_INFINITY),
        (f32::INFINITY, 3.0),
        (f32::NEG_INFINITY, -3.0),
        (1.0, 1.0),
        (-1.0, -1.0),
        (f32::MIN_POSITIVE, 1.0),
        (1e-45, 1.0),
    ] {
        let (got, want) = (atan2_f32(y, x), y.atan2(x));
        assert!(
            got.is_sign_negative() == want.is_sign_negative() && ulps(got, want) <= 3,
            "atan2_f32({y}, {x}) = {got}, atan2 = {want}"
        );
    }
    for (y, x) in [(f32::NAN, 1.0), (1.0, f32::NAN), (f32::NAN, f32::NAN)] {
        assert!(atan2_f32(y, x).is_nan(), "atan2_f32({y}, {x}) is not NaN");
    }
    eprintln!(
        "atan2_f32: worst {} ulp at ({}, {})",
        worst.0, worst.1, worst.2
    );
}
