//! Repeated renders must not grow the process: every projector renders the same DRR 150 times
//! and the process's executable mappings (a driver that JIT-compiles a shader per dispatch maps
//! new code each time) and resident memory must stay flat.
//!
//! The failure it guards against, on lavapipe (Mesa 22.3): a shader that branches with `if` on
//! a uniform alone (the DPP's `equal_area`) lets the driver inline the uniform and compile a new
//! variant at every dispatch, never freed: an executable mapping and some memory more per DRR
//! (a registration's many DRRs grow the process by gigabytes), and slower renders; so the DPP
//! shaders choose with `select` (shaders/shared/dpp.wgsl). One test in its own binary: nothing
//! else runs in the process.

mod common;

use common::gpu;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::lightfield::layout::{
    DirGrid, DppConfig, DppLayout, FanBeam, Layout, Slab2ppConfig, Slab2ppLayout,
};
use lfdrr::lightfield::render::{FieldRenderer, GpuField};
use lfdrr::lightfield::samples::SampleData;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};

const RENDERS: usize = 150;

/// (mappings with execute permission, resident KiB) of this process.
#[cfg(target_os = "linux")]
fn footprint() -> (usize, u64) {
    let maps = std::fs::read_to_string("/proc/self/maps").expect("/proc/self/maps");
    let exec = maps
        .lines()
        .filter(|l| l.split_whitespace().nth(1).is_some_and(|p| p.contains('x')))
        .count();
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS");
    (exec, rss)
}

#[cfg(not(target_os = "linux"))]
fn footprint() -> (usize, u64) {
    panic!("this test reads /proc (Linux only)");
}

/// Renders `render` once (warm: pipelines, pooled buffers), then `RENDERS` times, and checks the
/// growth.
fn flat(what: &str, mut render: impl FnMut()) {
    render();
    render();
    let (exec0, rss0) = footprint();
    for _ in 0..RENDERS {
        render();
    }
    let (exec1, rss1) = footprint();
    let grown_mib = (rss1 as f64 - rss0 as f64) / 1024.0;
    eprintln!(
        "{what}: {RENDERS} renders: executable mappings {exec0} -> {exec1}, resident {:.0} -> {:.0} MiB",
        rss0 as f64 / 1024.0,
        rss1 as f64 / 1024.0
    );
    assert!(
        exec1 <= exec0 + 5,
        "{what}: {} new executable mappings after {RENDERS} renders (a shader compiled per dispatch?)",
        exec1 - exec0
    );
    assert!(
        grown_mib < 40.0,
        "{what}: the process grew by {grown_mib:.0} MiB in {RENDERS} renders"
    );
}

#[test]
fn repeated_renders_do_not_grow_the_process() {
    let ctx = gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let space = ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    };
    let mut geo = BeamGeometry::reference(glam::DVec3::ZERO);
    geo.detector = Detector::from_field(32, 32, [160.0, 160.0], 1000.0, 1600.0).unwrap();
    let fan = FanBeam::from(&geo.ray_fan_beam(&Pose::new([1.0, -1.0, 0.5], [2.0, 1.0, -3.0])));

    fn field_case<L: Layout>(ctx: &lfdrr::gpu::GpuContext, layout: &L, fan: &FanBeam, what: &str) {
        let (dev, q) = (&ctx.device, &ctx.queue);
        let renderer = FieldRenderer::new::<L>(dev).unwrap();
        let n = layout.total_samples() as usize;
        let data = SampleData::F32((0..n).map(|i| (i % 97) as f32).collect());
        let gfield = GpuField::upload(dev, q, layout, &data).unwrap();
        flat(what, || {
            let img = renderer
                .render::<Vec<f32>>(dev, q, &gfield, &[*fan], 32, 32)
                .unwrap();
            assert!(img.iter().all(|v| v.is_finite()));
        });
    }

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
    field_case(&ctx, &two_plane, &fan, "2pp");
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
        field_case(&ctx, &dpp, &fan, grid.parameterization());
    }

    let vol = common::random_volume(
        [24, 20, 16],
        [8.0, 8.0, 10.0],
        glam::DVec3::ZERO,
        glam::DMat3::IDENTITY,
        7,
    );
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float).unwrap();
    let march = GpuRaymarcher::new(
        dev,
        GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float),
    )
    .unwrap();
    let geo_ct = BeamGeometry {
        isocenter_mm: vol.center_mm(),
        ..geo
    };
    let params = [FanParams::new(
        &gv.voxel_from_world,
        &geo_ct.ray_fan(&Pose::IDENTITY),
    )];
    flat("ray-march", || {
        march
            .render::<Vec<f32>>(dev, q, &gv, &params, [32, 32], 0.5)
            .unwrap();
    });
}
