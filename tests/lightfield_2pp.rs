//! The 2PP light field end to end on a small phantom: bake on the GPU vs its CPU twin, render on
//! the GPU vs its CPU twin, agreement with the ray-march that baked it, the store round trip,
//! an interrupted bake resuming to an identical field, and refused fields.

mod common;

use common::gpu;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::Frame;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{
    bake, plan_blocks, voxel_from_beam_f32, BakeCt, BakeOptions, GpuBaker,
};
use lfdrr::lightfield::field::Field2pp;
use lfdrr::lightfield::layout::{
    bake_sample_cpu, render_cpu, CpuBakeCt, FanBeam, Layout, WindowGpu,
};
use lfdrr::lightfield::layout::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::render::{FieldRenderer, GpuField};
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::compare;
use lfdrr::render::density_of;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::volume::phantom::Phantom;
use lfdrr::volume::Volume;

fn tmp(name: &str) -> common::Scratch {
    common::scratch("test-2pp", name)
}

struct Scene {
    vol: Volume,
    geo: BeamGeometry,
    space: ProjectionSpace,
    layout: Slab2ppLayout,
}

fn scene() -> Scene {
    let vol = Phantom::thorax()
        .voxelize([48, 40, 48], [6.0, 5.0, 5.0], 1)
        .unwrap();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(48, 48, [160.0, 160.0], 1000.0, 1600.0).unwrap();
    let space = ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    };
    let layout = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        },
    )
    .unwrap();
    Scene {
        vol,
        geo,
        space,
        layout,
    }
}

#[test]
fn bake_render_and_store_round_trip() {
    let ctx = gpu();
    let s = scene();
    eprintln!(
        "layout: st {:?}, {} samples",
        s.layout.st_count, s.layout.total_samples
    );
    let frame = Frame::of(&s.geo);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &s.vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let dir = tmp("roundtrip");
    let path = dir.join("field.zarr");
    let opts = BakeOptions {
        block_samples: 50_000,
        ..Default::default()
    };
    let rep = bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(&s.vol, &gv, &frame),
        &s.layout,
        &path,
        &opts,
    )
    .unwrap();
    assert!(rep.finished && rep.blocks_total > 2, "{rep:?}");
    let field = Field2pp::open(&path, Some(&s.vol)).unwrap();
    assert_eq!(field.layout.windows, s.layout.windows);

    // Baked samples vs the CPU twin, on a spread of samples.
    let density = density_of(&s.vol);
    let slab = s.layout.params();
    let vfb = voxel_from_beam_f32(&s.vol, &frame.ct_from_beam());
    let mut rng = SplitMix(9);
    let mut checked = 0;
    while checked < 2000 {
        let st = (rng.next_f64() * s.layout.windows.len() as f64) as usize;
        let w = s.layout.windows[st];
        if w.is_empty() {
            continue;
        }
        let local = (rng.next_f64() * w.len() as f64) as u32;
        let cpu = bake_sample_cpu::<Slab2ppLayout>(
            &CpuBakeCt {
                density: &density,
                dims: s.vol.dims,
                voxel_from_beam: vfb,
                step_vox: opts.step_vox,
            },
            &slab,
            &WindowGpu::from(&w),
            st as u32,
            local,
        );
        let gpu_v = field.samples.fetch((w.offset + local as u64) as usize);
        assert!(
            (cpu - gpu_v).abs() <= 1e-3 * cpu.abs().max(1.0),
            "st {st} local {local}: {cpu} vs {gpu_v}"
        );
        checked += 1;
    }

    // Render: GPU vs CPU twin vs the ray-march that baked it.
    let gfield = GpuField::upload(&ctx.device, &ctx.queue, &field.layout, &field.samples).unwrap();
    let renderer = FieldRenderer::new::<Slab2ppLayout>(&ctx.device).unwrap();
    let rm = GpuRaymarcher::new(&ctx.device, Sampling::Manual).unwrap();
    let poses = [
        Pose::IDENTITY,
        Pose::new([3.0, -2.0, 2.5], [8.0, -6.0, 9.0]),
        Pose::new([0.0, 0.0, 5.0], [-10.0, 10.0, -10.0]),
    ];
    for pose in poses {
        assert!(s.space.check_pose(&pose).is_ok());
        let fan = FanBeam::from(&s.geo.ray_fan_beam(&pose));
        let lf = renderer
            .render(&ctx.device, &ctx.queue, &gfield, &[fan], 48, 48)
            .unwrap();
        assert!(
            lf.iter().all(|v| v.is_finite()),
            "coverage failure at pose {pose}"
        );
        let cpu = render_cpu(&field.layout, &field.samples, &fan, 48, 48);
        let ag = compare(&lf, &cpu);
        assert!(
            ag.max_abs < 1e-3 * cpu.iter().cloned().fold(1.0, f32::max) as f64,
            "{pose}: {ag:?}"
        );
        let p = FanParams::new(&s.vol.voxel_from_world(), &s.geo.ray_fan(&pose));
        let truth = rm
            .render(&ctx.device, &ctx.queue, &gv, &[p], [48, 48], 0.5)
            .unwrap();
        let ag = compare(&lf, &truth);
        eprintln!("pose {pose}: 2PP vs ray-march {ag:?}");
        let sum = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>();
        let sum_error = (sum(&lf) / sum(&truth) - 1.0).abs();
        // Bars near what it measures on lavapipe (CC 0.99973, rel L2 0.0087, sums within 0.1 %).
        assert!(
            ag.cc > 0.9995 && ag.rel_l2 < 0.012 && sum_error < 0.003,
            "{pose}: {ag:?}, sum error {sum_error:.2e}"
        );
    }
}

#[test]
fn interrupted_bake_resumes_to_identical_field() {
    let ctx = gpu();
    let s = scene();
    let frame = Frame::of(&s.geo);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &s.vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let dir = tmp("resume");
    let opts = BakeOptions {
        block_samples: 50_000,
        sample_type: SampleType::U16,
        ..Default::default()
    };
    let whole = dir.join("whole.zarr");
    bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(&s.vol, &gv, &frame),
        &s.layout,
        &whole,
        &opts,
    )
    .unwrap();
    let part = dir.join("part.zarr");
    let stop = BakeOptions {
        stop_after_blocks: Some(2),
        ..opts.clone()
    };
    let r = bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(&s.vol, &gv, &frame),
        &s.layout,
        &part,
        &stop,
    )
    .unwrap();
    assert!(!r.finished && r.blocks_baked == 2);
    assert!(!part.exists(), "an unfinished bake must not look finished");
    assert!(Field2pp::open(&part, None).is_err());
    let r = bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(&s.vol, &gv, &frame),
        &s.layout,
        &part,
        &opts,
    )
    .unwrap();
    assert!(r.finished && r.blocks_baked == r.blocks_total - 2, "{r:?}");
    let a = Field2pp::open(&whole, None).unwrap();
    let b = Field2pp::open(&part, None).unwrap();
    assert_eq!(a.samples.to_le_bytes(), b.samples.to_le_bytes());
    assert_eq!(plan_blocks(&s.layout, 50_000).len(), r.blocks_total);
}

#[test]
fn field_of_another_ct_or_with_edited_attributes_is_refused() {
    let ctx = gpu();
    let s = scene();
    let frame = Frame::of(&s.geo);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &s.vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let dir = tmp("refuse");
    let path = dir.join("f.zarr");
    let small = Slab2ppLayout::new(
        &s.space,
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 12.0,
            uv_step_mm: 12.0,
        },
    )
    .unwrap();
    bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(&s.vol, &gv, &frame),
        &small,
        &path,
        &BakeOptions::default(),
    )
    .unwrap();
    let mut other = s.vol.clone();
    other.hu[100] += 1.0;
    let e = Field2pp::open(&path, Some(&other)).expect_err("refused");
    assert!(e.to_string().contains("re-bake"), "{e}");
    // Baking again onto a finished field without overwrite is refused.
    let e = bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(&s.vol, &gv, &frame),
        &small,
        &path,
        &BakeOptions::default(),
    )
    .unwrap_err();
    assert!(e.to_string().contains("exists"), "{e}");
    // Attributes edited after the bake (a step, the space, a plane) are refused when the field
    // is opened: by the attributes' digest first (an edit that leaves the windows as they are,
    // e.g. the uv-plane moved by 1 mm, would otherwise open and render wrong), and, were the
    // digest forged too, by the windows recomputed from them (without that check such a field
    // would open and render the wrong samples).
    let attrs = path.join("zarr.json");
    let original = std::fs::read_to_string(&attrs).unwrap();
    assert!(Field2pp::open(&path, Some(&s.vol)).is_ok());
    let edits: [(&str, &str, f64, bool); 4] = [
        ("config", "uv_step_mm", 12.05, true),
        ("config", "st_step_mm", 12.02, true),
        ("space", "tau_deg", 7.0, true),
        ("config", "z_uv_mm", small.config().z_uv_mm + 1.0, false),
    ];
    for (group, key, value, changes_windows) in edits {
        let mut json: serde_json::Value = serde_json::from_str(&original).unwrap();
        json["attributes"][group][key] = serde_json::json!(value);
        std::fs::write(&attrs, json.to_string()).unwrap();
        let Err(e) = Field2pp::open(&path, None) else {
            panic!("{group}.{key} = {value}: the edited layout was accepted");
        };
        let msg = e.to_string();
        eprintln!("{group}.{key} = {value}: {msg}");
        assert!(
            msg.contains("edited after the bake") && msg.contains("re-bake"),
            "{group}.{key}: {msg}"
        );
        if changes_windows {
            common::write_attributes_with_digest(&attrs, &mut json);
            let msg = Field2pp::open(&path, None).expect_err("forged").to_string();
            eprintln!("{group}.{key} = {value}, digest forged: {msg}");
            assert!(
                msg.contains("lattice") || msg.contains("windows"),
                "{group}.{key}: {msg}"
            );
        }
    }
    std::fs::write(&attrs, &original).unwrap();
    assert!(Field2pp::open(&path, Some(&s.vol)).is_ok());
}
