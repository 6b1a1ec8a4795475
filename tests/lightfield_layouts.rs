//! What every parameterization must do, written once over [`Layout`] and run for each (2PP,
//! DPP, DPP equal-area) on a small phantom: the GPU bake against its CPU twin, the store round
//! trip, the GPU render against its CPU twin and against the ray-march that baked it, an
//! interrupted bake resuming to an identical field, and the refusal of a field of another CT
//! or of a bake onto a finished field. Each layout's own math is tested in its own file
//! (`lightfield_2pp.rs`, `lightfield_dpp.rs`).

mod common;

use common::gpu;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::Frame;
use lfdrr::geometry::Pose;
use lfdrr::gpu::shaders::Sampling;
use lfdrr::gpu::GpuContext;
use lfdrr::lightfield::bake::{
    bake, plan_blocks, voxel_from_beam_f32, BakeCt, BakeOptions, BakeReport, GpuBaker,
};
use lfdrr::lightfield::field::{read_common_meta, Field};
use lfdrr::lightfield::layout::{
    bake_sample_cpu, render_cpu, CpuBakeCt, DirGrid, DppConfig, DppLayout, FanBeam, Layout,
    Slab2ppConfig, Slab2ppLayout, WindowGpu,
};
use lfdrr::lightfield::render::{FieldRenderer, GpuField};
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::compare;
use lfdrr::render::density_of;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};

use common::{scene, Scene};

fn two_plane(space: &ProjectionSpace, step_mm: f64) -> Slab2ppLayout {
    let config = Slab2ppConfig {
        z_st_mm: 0.0,
        z_uv_mm: 150.0,
        st_step_mm: step_mm,
        uv_step_mm: step_mm,
    };
    Slab2ppLayout::new(space, config).unwrap()
}

fn dpp(space: &ProjectionSpace, grid: DirGrid, dir_step_deg: f64, pos_step_mm: f64) -> DppLayout {
    let config = DppConfig {
        grid,
        dir_step_deg,
        pos_step_mm,
    };
    DppLayout::new(space, config).unwrap()
}

/// A scene's CT on the device and the bake of any layout from it.
struct Bakes<'a> {
    ctx: &'a GpuContext,
    s: &'a Scene,
    frame: Frame,
    gv: GpuVolume,
}

impl<'a> Bakes<'a> {
    fn new(ctx: &'a GpuContext, s: &'a Scene) -> Self {
        let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &s.vol, TexelFormat::R32Float).unwrap();
        Bakes {
            ctx,
            s,
            frame: Frame::of(&s.geo),
            gv,
        }
    }

    fn bake<L: Layout>(
        &self,
        layout: &L,
        path: &std::path::Path,
        opts: &BakeOptions,
    ) -> lfdrr::Result<BakeReport> {
        let baker = GpuBaker::<L>::new(&self.ctx.device, Sampling::Manual).unwrap();
        let ct = BakeCt::new(&self.s.vol, &self.gv, &self.frame);
        bake(
            &self.ctx.device,
            &self.ctx.queue,
            &baker,
            &ct,
            layout,
            path,
            opts,
        )
    }
}

/// The bake of `layout` against its CPU twin on 2000 samples, the store round trip, and its
/// renders on the GPU against its CPU twin and the ray-march.
fn round_trip<L: Layout>(b: &Bakes, layout: &L, name: &str) {
    let s = b.s;
    let dir = common::scratch("test-layouts", &format!("roundtrip-{name}"));
    let path = dir.join("field.zarr");
    let opts = BakeOptions {
        block_samples: 40_000,
        ..Default::default()
    };
    let rep = b.bake(layout, &path, &opts).unwrap();
    assert!(rep.finished && rep.blocks_total > 2, "{name}: {rep:?}");
    let field = Field::<L>::open(&path, Some(&s.vol)).unwrap();
    assert_eq!(field.layout.windows(), layout.windows(), "{name}");
    assert_eq!(read_common_meta(&path).unwrap().parameterization, name);

    // Baked samples vs the CPU twin, on a spread of samples.
    let density = density_of(&s.vol);
    let cpu_ct = CpuBakeCt {
        density: &density,
        dims: s.vol.dims,
        voxel_from_beam: voxel_from_beam_f32(&s.vol, &b.frame.ct_from_beam()),
        step_vox: opts.step_vox,
    };
    let params = layout.params();
    let windows = layout.windows();
    let mut rng = SplitMix(9);
    let mut checked = 0;
    while checked < 2000 {
        let n = (rng.next_f64() * windows.len() as f64) as usize;
        let w = windows[n];
        if w.is_empty() {
            continue;
        }
        let local = (rng.next_f64() * w.len() as f64) as u32;
        let cpu = bake_sample_cpu::<L>(&cpu_ct, &params, &WindowGpu::from(&w), n as u32, local);
        let gpu_v = field.samples.fetch((w.offset + local as u64) as usize);
        assert!(
            (cpu - gpu_v).abs() <= 1e-3 * cpu.abs().max(1.0),
            "{name} window {n} local {local}: {cpu} vs {gpu_v}"
        );
        checked += 1;
    }
    renders_agree(b, &field, name);
}

/// The field's GPU render against its CPU twin and against the ray-march, at three poses.
fn renders_agree<L: Layout>(b: &Bakes, field: &Field<L>, name: &str) {
    let (ctx, s) = (b.ctx, b.s);
    let (dev, q) = (&ctx.device, &ctx.queue);
    let gfield = GpuField::upload(dev, q, &field.layout, &field.samples).unwrap();
    let renderer = FieldRenderer::new::<L>(dev).unwrap();
    let rm = GpuRaymarcher::new(dev, Sampling::Manual).unwrap();
    for pose in [
        Pose::IDENTITY,
        Pose::new([3.0, -2.0, 2.5], [8.0, -6.0, 9.0]),
        Pose::new([0.0, 0.0, 5.0], [-10.0, 10.0, -10.0]),
    ] {
        assert!(s.space.check_pose(&pose).is_ok());
        let fan = FanBeam::from(&s.geo.ray_fan_beam(&pose));
        let lf = renderer
            .render::<Vec<f32>>(dev, q, &gfield, &[fan], 48, 48)
            .unwrap();
        assert!(
            lf.iter().all(|v| v.is_finite()),
            "{name}: coverage failure at pose {pose}"
        );
        let cpu = render_cpu(&field.layout, &field.samples, &fan, 48, 48);
        let ag = compare(&lf, &cpu);
        assert!(
            ag.max_abs < 1e-3 * cpu.iter().cloned().fold(1.0, f32::max) as f64,
            "{name} {pose}: {ag:?}"
        );
        let p = FanParams::new(&s.vol.voxel_from_world(), &s.geo.ray_fan(&pose));
        let truth = rm
            .render::<Vec<f32>>(dev, q, &b.gv, &[p], [48, 48], 0.5)
            .unwrap();
        let ag = compare(&lf, &truth);
        eprintln!("{name} pose {pose}: vs ray-march {ag:?}");
        let sum = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>();
        let sum_error = (sum(&lf) / sum(&truth) - 1.0).abs();
        // Bars near what it measures on lavapipe (CC 0.99973, rel L2 0.0087, sums within 0.1 %).
        assert!(
            ag.cc > 0.9995 && ag.rel_l2 < 0.012 && sum_error < 0.003,
            "{name} {pose}: {ag:?}, sum error {sum_error:.2e}"
        );
    }
}

/// A bake stopped after two blocks is not a field; resumed, it is the uninterrupted bake's
/// field byte for byte.
fn resumes<L: Layout>(b: &Bakes, layout: &L, name: &str) {
    let dir = common::scratch("test-layouts", &format!("resume-{name}"));
    let opts = BakeOptions {
        block_samples: 40_000,
        sample_type: SampleType::U16,
        ..Default::default()
    };
    assert!(plan_blocks(layout, 40_000).len() > 3, "{name}");
    let whole = dir.join("whole.zarr");
    b.bake(layout, &whole, &opts).unwrap();
    let part = dir.join("part.zarr");
    let stop = BakeOptions {
        stop_after_blocks: Some(2),
        ..opts.clone()
    };
    let r = b.bake(layout, &part, &stop).unwrap();
    assert!(!r.finished && r.blocks_baked == 2, "{name}: {r:?}");
    assert!(
        !part.exists(),
        "{name}: an unfinished bake must not look finished"
    );
    assert!(Field::<L>::open(&part, None).is_err());
    let r = b.bake(layout, &part, &opts).unwrap();
    assert!(
        r.finished && r.blocks_baked == r.blocks_total - 2,
        "{name}: {r:?}"
    );
    let a = Field::<L>::open(&whole, None).unwrap();
    let c = Field::<L>::open(&part, None).unwrap();
    assert_eq!(a.samples.to_le_bytes(), c.samples.to_le_bytes(), "{name}");
    assert_eq!(plan_blocks(layout, 40_000).len(), r.blocks_total);
}

/// A field opened with another CT asks for a re-bake; a bake onto a finished field without
/// overwrite is refused.
fn refuses<L: Layout>(b: &Bakes, layout: &L, name: &str) {
    let dir = common::scratch("test-layouts", &format!("refuse-{name}"));
    let path = dir.join("f.zarr");
    b.bake(layout, &path, &BakeOptions::default()).unwrap();
    let mut other = b.s.vol.clone();
    other.hu[100] += 1.0;
    let e = Field::<L>::open(&path, Some(&other)).expect_err("another CT");
    assert!(e.to_string().contains("re-bake"), "{name}: {e}");
    let e = b.bake(layout, &path, &BakeOptions::default()).unwrap_err();
    assert!(e.to_string().contains("exists"), "{name}: {e}");
    assert!(Field::<L>::open(&path, Some(&b.s.vol)).is_ok());
}

#[test]
fn every_layout_bakes_renders_and_round_trips() {
    let ctx = gpu();
    let s = scene();
    let b = Bakes::new(&ctx, &s);
    round_trip(&b, &two_plane(&s.space, 4.0), "2pp");
    round_trip(&b, &dpp(&s.space, DirGrid::Spherical, 2.0, 4.0), "dpp");
    round_trip(
        &b,
        &dpp(&s.space, DirGrid::EqualArea, 2.0, 4.0),
        "dpp-equal-area",
    );
}

#[test]
fn every_layout_resumes_to_an_identical_field() {
    let ctx = gpu();
    let s = scene();
    let b = Bakes::new(&ctx, &s);
    resumes(&b, &two_plane(&s.space, 4.0), "2pp");
    resumes(&b, &dpp(&s.space, DirGrid::Spherical, 2.0, 5.0), "dpp");
    resumes(
        &b,
        &dpp(&s.space, DirGrid::EqualArea, 2.0, 5.0),
        "dpp-equal-area",
    );
}

#[test]
fn every_layout_refuses_another_ct_and_a_second_bake() {
    let ctx = gpu();
    let s = scene();
    let b = Bakes::new(&ctx, &s);
    refuses(&b, &two_plane(&s.space, 12.0), "2pp");
    refuses(&b, &dpp(&s.space, DirGrid::Spherical, 4.0, 12.0), "dpp");
    refuses(
        &b,
        &dpp(&s.space, DirGrid::EqualArea, 4.0, 12.0),
        "dpp-equal-area",
    );
}
