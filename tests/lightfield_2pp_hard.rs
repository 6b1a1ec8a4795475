//! 2PP hard cases: the coverage contract over 10^6 random valid rays and at the exact bounds of
//! the space (poses at pd_max and tau, rays at sigma), out-of-space rays reported and never read
//! out of bounds, a CT much smaller than the field, planes inside vs outside the CT, u16
//! saturation and f16 at the largest water-equivalent path lengths.

mod common;

use common::gpu;
use glam::DVec3;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::Frame;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, wepl_upper_bound, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::field::{check_request, Field2pp};
use lfdrr::lightfield::layout::{render_cpu, FanBeam};
use lfdrr::lightfield::layout::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::render::{FieldRenderer, GpuField};
use lfdrr::lightfield::samples::SampleData;
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::compare;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::volume::phantom::Phantom;

fn reference_layout(step: f64) -> Slab2ppLayout {
    Slab2ppLayout::new(
        &ProjectionSpace::REFERENCE,
        Slab2ppConfig {
            z_st_mm: -90.0,
            z_uv_mm: 110.0,
            st_step_mm: step,
            uv_step_mm: step,
        },
    )
    .unwrap()
}

#[test]
fn million_random_valid_rays_are_covered() {
    let l = reference_layout(2.0);
    let mut rng = SplitMix(2024);
    let n = 1_000_000;
    let covered = (0..n)
        .filter(|_| l.covers(&l.coords(&l.space.sample_ray(&mut rng).2)))
        .count();
    assert_eq!(covered, n, "{} of {n} rays not covered", n - covered);
}

#[test]
fn rays_at_the_bounds_and_at_sigma_are_covered() {
    for step in [1.5, 4.0] {
        let l = reference_layout(step);
        let sp = l.space;
        let [px, py, pz] = sp.pd_max_mm;
        let mut n = 0;
        // Rotations of exactly tau about axes spread over the sphere, translations at the box
        // corners, rays through the field's corners and edge midpoints.
        for k in 0..60 {
            let y = 1.0 - 2.0 * (k as f64 + 0.5) / 60.0;
            let r = (1.0 - y * y).sqrt();
            let axis = DVec3::new(r * (2.4 * k as f64).cos(), y, r * (2.4 * k as f64).sin());
            let q = glam::DQuat::from_axis_angle(axis, sp.tau_deg.to_radians());
            let (z, yy, x) = q.to_euler(glam::EulerRot::ZYX);
            for c in 0..8 {
                let t = [
                    if c & 1 == 0 { -px } else { px },
                    if c & 2 == 0 { -py } else { py },
                    if c & 4 == 0 { -pz } else { pz },
                ];
                let pose = Pose::new([x.to_degrees(), yy.to_degrees(), z.to_degrees()], t);
                assert!(sp.check_pose(&pose).is_ok(), "{pose}");
                for f in [
                    [-1.0, -1.0],
                    [1.0, -1.0],
                    [-1.0, 1.0],
                    [1.0, 1.0],
                    [0.0, 1.0],
                    [1.0, 0.0],
                    [0.0, 0.0],
                ] {
                    let fp = [f[0] * sp.field_mm[0] * 0.5, f[1] * sp.field_mm[1] * 0.5];
                    let line = sp.ray(&pose, fp);
                    let d = line.dir;
                    assert!(
                        d.x.abs().atan2(-d.z) <= l.sigma[0] && d.y.abs().atan2(-d.z) <= l.sigma[1]
                    );
                    assert!(
                        l.covers(&l.coords(&line)),
                        "step {step}: pose {pose}, field point {fp:?}"
                    );
                    n += 1;
                }
            }
        }
        assert_eq!(n, 60 * 8 * 7);
    }
}

#[test]
fn out_of_space_rays_are_reported_and_never_read() {
    let ctx = gpu();
    let vol = Phantom::thorax()
        .voxelize([40, 30, 40], [8.0; 3], 1)
        .unwrap();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(32, 32, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let space = ProjectionSpace {
        pd_max_mm: [5.0; 3],
        tau_deg: 3.0,
        ..ProjectionSpace::REFERENCE
    };
    let layout = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: -50.0,
            z_uv_mm: 100.0,
            st_step_mm: 8.0,
            uv_step_mm: 8.0,
        },
    )
    .unwrap();
    let samples = SampleData::F32(vec![1.0; layout.total_samples as usize]);
    let gf = GpuField::upload(&ctx.device, &ctx.queue, &layout, &samples).unwrap();
    let r = FieldRenderer::new::<Slab2ppLayout>(&ctx.device).unwrap();
    // Far outside: 25 deg and 60 mm. The request check names the bound...
    let pose = Pose::new([25.0, 0.0, 0.0], [60.0, 0.0, 0.0]);
    let meta_err = space.check_pose(&pose).unwrap_err();
    assert!(
        meta_err.0.contains("tx") || meta_err.0.contains("tau"),
        "{meta_err}"
    );
    // ...and rendering it anyway reads nothing out of bounds: uncovered pixels come back NaN.
    let fan = FanBeam::from(&geo.ray_fan_beam(&pose));
    let img = r
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gf, &[fan], 32, 32)
        .unwrap();
    let nan = img.iter().filter(|v| v.is_nan()).count();
    assert!(nan > 0, "an out-of-space fan must hit uncovered taps");
    assert!(img.iter().all(|v| v.is_nan() || (*v - 1.0).abs() < 1e-5));
    let cpu = render_cpu(&layout, &samples, &fan, 32, 32);
    assert_eq!(
        cpu.iter().filter(|v| v.is_nan()).count(),
        nan,
        "CPU twin flags the same pixels"
    );
    // A valid pose is fully covered.
    let ok = FanBeam::from(&geo.ray_fan_beam(&Pose::new([3.0, 0.0, 0.0], [5.0, -5.0, 5.0])));
    let img = r
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gf, &[ok], 32, 32)
        .unwrap();
    assert!(img.iter().all(|v| (*v - 1.0).abs() < 1e-5));
}

/// The worst agreement of a field's renders with the ray-march over a few poses.
#[derive(Debug)]
struct Worst {
    cc: f64,
    rel_l2: f64,
    /// Largest `|sum(light field) / sum(ray-march) - 1|`.
    sum_error: f64,
}

/// Bakes `vol` with `config` and compares renders against the baking ray-march at a few poses.
fn bake_and_compare(
    vol: &lfdrr::volume::Volume,
    space: &ProjectionSpace,
    config: Slab2ppConfig,
    name: &str,
) -> Worst {
    let ctx = gpu();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(40, 40, space.field_mm, 1000.0, 1600.0).unwrap();
    let layout = Slab2ppLayout::new(space, config).unwrap();
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let dir = common::scratch("hard", name);
    let path = dir.join("f.zarr");
    bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(vol, &gv, &Frame::of(&geo)),
        &layout,
        &path,
        &BakeOptions::default(),
    )
    .unwrap();
    let field = Field2pp::open(&path, Some(vol)).unwrap();
    let gf = GpuField::upload(&ctx.device, &ctx.queue, &field.layout, &field.samples).unwrap();
    let r = FieldRenderer::new::<Slab2ppLayout>(&ctx.device).unwrap();
    let rm = GpuRaymarcher::new(&ctx.device, Sampling::Manual).unwrap();
    let mut worst = Worst {
        cc: 1.0,
        rel_l2: 0.0,
        sum_error: 0.0,
    };
    for pose in [
        Pose::IDENTITY,
        Pose::new([1.5, -2.0, 1.0], [5.0, 5.0, -5.0]),
    ] {
        check_request(&field.meta.common, &geo, &pose).unwrap();
        let lf = r
            .render::<Vec<f32>>(
                &ctx.device,
                &ctx.queue,
                &gf,
                &[FanBeam::from(&geo.ray_fan_beam(&pose))],
                40,
                40,
            )
            .unwrap();
        assert!(lf.iter().all(|v| v.is_finite()), "{name}: coverage");
        let truth = rm
            .render::<Vec<f32>>(
                &ctx.device,
                &ctx.queue,
                &gv,
                &[FanParams::new(&gv.voxel_from_world, &geo.ray_fan(&pose))],
                [40, 40],
                0.5,
            )
            .unwrap();
        // Pixels whose rays miss the CT stay near 0 (interpolation blends in at most a fraction of
        // a neighbouring stored ray that grazes the silhouette).
        let peak = truth.iter().cloned().fold(0.0f32, f32::max);
        for (a, b) in lf.iter().zip(&truth) {
            if *b == 0.0 {
                assert!(
                    a.abs() < 0.02 * peak,
                    "{name}: a ray missing the CT rendered {a} (peak {peak})"
                );
            }
        }
        let a = compare(&lf, &truth);
        let sum = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>();
        worst.cc = worst.cc.min(a.cc);
        worst.rel_l2 = worst.rel_l2.max(a.rel_l2);
        worst.sum_error = worst.sum_error.max((sum(&lf) / sum(&truth) - 1.0).abs());
    }
    eprintln!("{name}: worst vs ray-march {worst:?}");
    worst
}

#[test]
fn ct_much_smaller_than_the_field() {
    // A 40 mm phantom-like blob in a 200 mm field: most rays miss it.
    let vol = Phantom::thorax()
        .voxelize([20, 20, 20], [2.0; 3], 1)
        .unwrap();
    let space = ProjectionSpace {
        pd_max_mm: [5.0; 3],
        tau_deg: 3.0,
        ..ProjectionSpace::REFERENCE
    };
    let w = bake_and_compare(
        &vol,
        &space,
        Slab2ppConfig {
            z_st_mm: -20.0,
            z_uv_mm: 60.0,
            st_step_mm: 2.0,
            uv_step_mm: 2.0,
        },
        "small-ct",
    );
    // Bars near what it measures on lavapipe (CC 0.99993, rel L2 0.0119, sum 0.61 %).
    assert!(
        w.cc > 0.9995 && w.rel_l2 < 0.016 && w.sum_error < 0.008,
        "{w:?}"
    );
}

#[test]
fn planes_inside_and_outside_the_ct() {
    let vol = Phantom::thorax()
        .voxelize([40, 30, 40], [8.0, 8.0, 7.0], 1)
        .unwrap();
    let space = ProjectionSpace {
        pd_max_mm: [5.0; 3],
        tau_deg: 3.0,
        ..ProjectionSpace::REFERENCE
    };
    // The CT spans z_b in [-120, 120] mm.
    let inside = bake_and_compare(
        &vol,
        &space,
        Slab2ppConfig {
            z_st_mm: -60.0,
            z_uv_mm: 60.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        },
        "inside",
    );
    let outside = bake_and_compare(
        &vol,
        &space,
        Slab2ppConfig {
            z_st_mm: 200.0,
            z_uv_mm: 400.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        },
        "outside",
    );
    // Bars near what they measure on lavapipe (inside: CC 0.99989, rel L2 0.0055, sum 0.07 %;
    // outside: CC 0.99723, rel L2 0.0275, sum 0.14 %).
    assert!(
        inside.cc > 0.9995 && inside.rel_l2 < 0.0075 && inside.sum_error < 0.002,
        "inside {inside:?}"
    );
    assert!(
        outside.cc > 0.996 && outside.rel_l2 < 0.035 && outside.sum_error < 0.003,
        "outside {outside:?}"
    );
    // Straddling the CT approximates rays better than planes far in front of it (the planner's
    // eps1 says the same).
    assert!(
        inside.rel_l2 < outside.rel_l2,
        "inside {inside:?}, outside {outside:?}"
    );
}

#[test]
fn u16_saturates_and_the_bake_scale_never_does() {
    let (data, sat) = SampleData::quantize(&[0.0, 10.0, 70_000.0, -5.0], SampleType::U16, 1.0);
    assert_eq!(sat, 1);
    assert_eq!(data.fetch(2), 65535.0);
    assert_eq!(data.fetch(3), 0.0, "negative values clamp to 0");
    // The bake's scale comes from a conservative bound: metal along the box diagonal.
    let vol = Phantom::thorax()
        .with_metal(DVec3::ZERO, 30.0)
        .voxelize([24, 24, 24], [10.0; 3], 1)
        .unwrap();
    let bound = wepl_upper_bound(&vol);
    let exact = lfdrr::render::exact::ExactRenderer::new(&vol);
    let geo = BeamGeometry::reference(vol.center_mm());
    let mut g = geo;
    g.detector = Detector::from_field(16, 16, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let max = exact
        .render(&g.ray_fan(&Pose::IDENTITY))
        .into_iter()
        .fold(0.0f32, f32::max);
    assert!((max as f64) < bound, "{max} >= {bound}");
}

#[test]
fn f16_at_the_largest_path_lengths() {
    // Water-equivalent paths up to ~2 m of bone-like material stay within f16's relative precision.
    let values: Vec<f32> = (0..2000).map(|i| i as f32 * 1.1 + 0.37).collect();
    let (data, sat) = SampleData::quantize(&values, SampleType::F16, 1.0);
    assert_eq!(sat, 0);
    for (i, v) in values.iter().enumerate() {
        let e = (data.fetch(i) - v).abs();
        assert!(e <= v.abs() * 2f32.powi(-11) + 1e-6, "{v}: error {e}");
    }
}
