//! What a bake refuses, and when: a layout the renderers could not bind is refused before the
//! store is created (so no `PATH.partial` with its tables is left to fail at the first dispatch
//! with a storage-binding error), and line integrals beyond f16's range are refused by name at
//! bake time (rather than written as infinities, counted as "u16 samples saturated" and
//! reported at render time as a coverage failure).

mod common;

use common::{constant_volume, gpu};
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Frame};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::layout::{Layout, Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::store::SampleType;
use lfdrr::render::raymarch::{GpuVolume, TexelFormat};

fn tmp(name: &str) -> common::Scratch {
    common::scratch("bake-limits", name)
}

fn space() -> ProjectionSpace {
    ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    }
}

#[test]
fn a_field_too_big_to_render_is_refused_before_anything_is_written() {
    let ctx = gpu();
    let vol = constant_volume([8, 8, 8], [20.0, 20.0, 20.0], 0.0);
    let frame = Frame::of(&BeamGeometry::reference(vol.center_mm()));
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let huge = Slab2ppLayout::new(
        &space(),
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 0.3,
            uv_step_mm: 0.3,
        },
    )
    .unwrap();
    eprintln!("layout of {} samples", huge.total_samples());
    let dir = tmp("huge");
    let path = dir.join("f.zarr");
    let e = bake(
        &ctx.device,
        &ctx.queue,
        &baker,
        &BakeCt::new(&vol, &gv, &frame),
        &huge,
        &path,
        &BakeOptions {
            sample_type: SampleType::F16,
            ..BakeOptions::default()
        },
    )
    .expect_err("refused");
    let msg = e.to_string();
    eprintln!("{msg}");
    assert!(
        msg.contains("device limit") && msg.contains("pages") && msg.contains("GiB"),
        "{msg}"
    );
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn f16_overflow_is_refused_by_name_at_bake_time() {
    let ctx = gpu();
    // 200000 HU: density 201; chords through a 320 mm box reach ~64000 mm, beyond f16's 65504
    // somewhere on the longer diagonals.
    let vol = constant_volume([16, 16, 16], [25.0, 25.0, 25.0], 200_000.0);
    let frame = Frame::of(&BeamGeometry::reference(vol.center_mm()));
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let layout = Slab2ppLayout::new(
        &space(),
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 16.0,
            uv_step_mm: 16.0,
        },
    )
    .unwrap();
    let dir = tmp("f16");
    let run = |t: SampleType, name: &str| {
        bake(
            &ctx.device,
            &ctx.queue,
            &baker,
            &BakeCt::new(&vol, &gv, &frame),
            &layout,
            &dir.join(name),
            &BakeOptions {
                sample_type: t,
                ..BakeOptions::default()
            },
        )
    };
    let msg = run(SampleType::F16, "f16.zarr")
        .expect_err("refused")
        .to_string();
    eprintln!("{msg}");
    assert!(
        msg.contains("f16") && msg.contains("65504") && msg.contains("--sample f32 or u16"),
        "{msg}"
    );
    assert!(!dir.join("f16.zarr").exists(), "no finished store");
    // The same CT as f32 bakes (and u16 saturates nothing: its scale covers the largest line).
    let r = run(SampleType::F32, "f32.zarr").unwrap();
    assert!(r.finished);
    let r = run(SampleType::U16, "u16.zarr").unwrap();
    assert!(r.finished && r.saturated == 0, "{r:?}");
}
