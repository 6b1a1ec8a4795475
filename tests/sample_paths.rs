//! The GPU's sample fetch for every sample type (f32, f16, u16 with a scale) against the CPU
//! twin, on fields whose samples encode their own index: even and odd samples (the low and high
//! halves of a 16-bit word) hold values far apart, so swapped halves, a wrong page or word index,
//! or a dropped u16 scale would change the image by far more than the tolerance. Both
//! parameterizations, several poses; absolute errors and sums, not correlation. The one-page
//! fetch (the render pipelines' variant for a field of one page) and the 8-page one give the
//! same images bit for bit.

mod common;

use common::gpu;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::lightfield::layout::{
    render_cpu, DirGrid, DppConfig, DppLayout, FanBeam, Layout, Slab2ppConfig, Slab2ppLayout,
};
use lfdrr::lightfield::render::{FieldRenderer, GpuField};
use lfdrr::lightfield::samples::SampleData;

/// The value a sample of index `i` holds: a ramp of the word index, 2000 apart between the two
/// halves of a word.
fn indexed(i: usize) -> f32 {
    let word = ((i / 2) % 1000) as f32;
    if i % 2 == 0 {
        word
    } else {
        2000.0 + word
    }
}

fn samples_of(n: usize) -> [SampleData; 3] {
    [
        SampleData::F32((0..n).map(indexed).collect()),
        SampleData::F16((0..n).map(|i| half::f16::from_f32(indexed(i))).collect()),
        // u16 steps of 0.25 mm: the shader must apply the scale.
        SampleData::U16((0..n).map(|i| (indexed(i) * 4.0) as u16).collect(), 0.25),
    ]
}

/// `tol`: the largest |GPU - CPU| allowed, mm. The 2PP's plane crossings round alike on both
/// sides; the DPP's direction (normalize, atan2) does not to the last bit, and a fraction off by
/// 1e-4 between samples 2000 apart moves a pixel by 0.2.
fn check<L: Layout>(ctx: &lfdrr::gpu::GpuContext, layout: &L, geo: &BeamGeometry, tol: f32) {
    let renderer = FieldRenderer::new::<L>(&ctx.device).unwrap();
    // The 8-page fetch (a field of several pages) on the same one-page fields.
    let paged = FieldRenderer::new::<L>(&ctx.device).unwrap().always_paged();
    let poses = [
        Pose::IDENTITY,
        Pose::new([3.0, -2.0, 2.5], [8.0, -6.0, 9.0]),
        Pose::new([-4.0, 1.0, -3.0], [-9.0, 7.0, -5.0]),
    ];
    for data in samples_of(layout.total_samples() as usize) {
        let gfield = GpuField::upload(&ctx.device, &ctx.queue, layout, &data).unwrap();
        for pose in poses {
            let fan = FanBeam::from(&geo.ray_fan_beam(&pose));
            let g = renderer
                .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gfield, &[fan], 40, 40)
                .unwrap();
            let c = render_cpu(layout, &data, &fan, 40, 40);
            let what = format!("{} {:?} at {pose}", L::KIND, data.sample_type());
            let g8 = paged
                .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gfield, &[fan], 40, 40)
                .unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&g),
                bits(&g8),
                "{what}: one-page and 8-page fetches differ"
            );
            assert!(g.iter().all(|v| v.is_finite()), "{what}: NaN on the GPU");
            assert!(c.iter().all(|v| v.is_finite()), "{what}: NaN on the CPU");
            let max_abs = g
                .iter()
                .zip(&c)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            let (sg, sc): (f64, f64) = (
                g.iter().map(|v| *v as f64).sum(),
                c.iter().map(|v| *v as f64).sum(),
            );
            // Values up to 3000, neighbours 2000 apart: a swap of word halves moves a pixel by
            // up to 2000, a dropped scale by a factor of 4.
            assert!(max_abs < tol, "{what}: max |gpu - cpu| = {max_abs}");
            assert!((sg / sc - 1.0).abs() < 1e-5, "{what}: sums {sg} vs {sc}");
            eprintln!("{what}: max |d| {max_abs:.2e}, sum {sc:.6e}");
        }
    }
}

#[test]
fn every_sample_type_matches_the_cpu_twin_on_indexed_samples() {
    let ctx = gpu();
    let space = ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    };
    let mut geo = BeamGeometry::reference(glam::DVec3::ZERO);
    geo.detector = Detector::from_field(40, 40, [160.0, 160.0], 1000.0, 1600.0).unwrap();
    let two_plane = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 8.0,
            uv_step_mm: 6.0,
        },
    )
    .unwrap();
    check(&ctx, &two_plane, &geo, 0.05);
    for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
        let dpp = DppLayout::new(
            &space,
            DppConfig {
                grid,
                dir_step_deg: 2.0,
                pos_step_mm: 6.0,
            },
        )
        .unwrap();
        check(&ctx, &dpp, &geo, 1.0);
    }
}

/// The bake with the sampling the CLI uses (`preferred_sampling`: the texture unit's trilinear
/// filtering where the adapter can) against the CPU twin, which interpolates in full f32. Many
/// GPUs interpolate with 8 fractional bits of weight (a weight error up to 1/512 per axis), so
/// a sample may differ by up to ~3/512 of the largest density step it crosses, per step, and the
/// errors of a line partly cancel: the tolerance is 1% of the line integral plus 0.1 mm (lavapipe
/// filters in full precision and meets it with room; the figures are printed).
#[test]
fn the_cli_sampling_bakes_what_the_cpu_twin_computes() {
    use lfdrr::lightfield::bake::plan_blocks;

    fn check<L: Layout>(ctx: &lfdrr::gpu::GpuContext, layout: &L, vol: &lfdrr::volume::Volume) {
        let blocks: Vec<_> = plan_blocks(layout, 1 << 16).into_iter().take(3).collect();
        let c = common::bake_against_twin(ctx, layout, vol, &blocks, 5);
        assert!(
            c.samples > 500,
            "{}: only {} samples compared",
            L::KIND,
            c.samples
        );
        eprintln!(
            "{} bake with {:?} sampling vs CPU twin: {} samples, worst |d| / (|v| + 1 mm) {:.2e}",
            L::KIND,
            c.sampling,
            c.samples,
            c.worst
        );
    }

    let ctx = gpu();
    let (vol, space) = (common::small_thorax(), common::small_space());
    let two_plane = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 6.0,
            uv_step_mm: 6.0,
        },
    )
    .unwrap();
    check(&ctx, &two_plane, &vol);
    let dpp = DppLayout::new(
        &space,
        DppConfig {
            grid: DirGrid::EqualArea,
            dir_step_deg: 2.0,
            pos_step_mm: 6.0,
        },
    )
    .unwrap();
    check(&ctx, &dpp, &vol);
}
