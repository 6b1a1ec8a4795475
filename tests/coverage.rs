//! The coverage contract through the f32 renderers: 2000 random valid poses, each with a small
//! detector whose outer pixel centres lie exactly on the field's edges, rendered by the GPU and
//! by the CPU twin for every parameterization; no pixel may read outside the stored windows
//! (NaN). The f64 layout model's coverage is tested beside each layout; this is the same
//! contract where the renders are.

mod common;

use common::gpu;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::lightfield::field::check_request_in;
use lfdrr::lightfield::layout::{
    render_cpu, DirGrid, DppConfig, DppLayout, FanBeam, Layout, Slab2ppConfig, Slab2ppLayout,
};
use lfdrr::lightfield::render::{FieldRenderer, GpuField};
use lfdrr::lightfield::samples::SampleData;

const POSES: usize = 2000;
const PX: u32 = 8;

fn check<L: Layout>(ctx: &lfdrr::gpu::GpuContext, layout: &L, geo: &BeamGeometry, poses: &[Pose]) {
    let samples = SampleData::F32(vec![1.0; layout.total_samples() as usize]);
    let gfield = GpuField::upload(&ctx.device, &ctx.queue, layout, &samples).unwrap();
    let renderer = FieldRenderer::new::<L>(&ctx.device).unwrap();
    let fans: Vec<FanBeam> = poses
        .iter()
        .map(|p| FanBeam::from(&geo.ray_fan_beam(p)))
        .collect();
    let g = renderer
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gfield, &fans, PX, PX)
        .unwrap();
    let n_px = (PX * PX) as usize;
    let mut cpu_bad = 0;
    let mut gpu_bad = 0;
    for (i, fan) in fans.iter().enumerate() {
        let c = render_cpu(layout, &samples, fan, PX, PX);
        let bad_c = c.iter().filter(|v| !v.is_finite()).count();
        let bad_g = g[i * n_px..(i + 1) * n_px]
            .iter()
            .filter(|v| !v.is_finite())
            .count();
        if bad_c + bad_g > 0 && cpu_bad + gpu_bad == 0 {
            eprintln!(
                "{}: pose {}: {bad_c} CPU / {bad_g} GPU pixels outside the windows",
                L::KIND,
                poses[i]
            );
        }
        cpu_bad += bad_c;
        gpu_bad += bad_g;
    }
    eprintln!(
        "{} {:?}: {} poses x {} pixels, {cpu_bad} CPU and {gpu_bad} GPU pixels uncovered",
        L::KIND,
        layout.config(),
        poses.len(),
        n_px
    );
    assert_eq!((cpu_bad, gpu_bad), (0, 0), "{}: coverage failures", L::KIND);
}

#[test]
fn random_valid_poses_are_covered_by_the_f32_renderers() {
    let ctx = gpu();
    let space = ProjectionSpace {
        field_mm: [160.0, 120.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 15.0, 10.0],
        tau_deg: 6.0,
    };
    let mut geo = BeamGeometry::reference(glam::DVec3::ZERO);
    // Outer pixel centres exactly on the field's edges at the isocenter plane.
    let stretch = PX as f64 / (PX - 1) as f64;
    let field = [space.field_mm[0] * stretch, space.field_mm[1] * stretch];
    geo.detector = Detector::from_field(PX, PX, field, space.d_si_mm, 1600.0).unwrap();
    let mut rng = SplitMix(0xc0fe_2000);
    let poses: Vec<Pose> = (0..POSES).map(|_| space.sample_pose(&mut rng)).collect();
    for p in &poses {
        check_request_in(&space, &lfdrr::geometry::Frame::of(&geo), &geo, p)
            .unwrap_or_else(|e| panic!("the test's own pose {p} is not valid: {e}"));
    }
    let two_plane = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: -60.0,
            z_uv_mm: 120.0,
            st_step_mm: 9.0,
            uv_step_mm: 7.0,
        },
    )
    .unwrap();
    check(&ctx, &two_plane, &geo, &poses);
    for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
        let dpp = DppLayout::new(
            &space,
            DppConfig {
                grid,
                dir_step_deg: 2.5,
                pos_step_mm: 7.0,
            },
        )
        .unwrap();
        check(&ctx, &dpp, &geo, &poses);
    }
}
