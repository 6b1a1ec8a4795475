//! The 2PP light field on a small phantom: a field whose attributes were edited after the bake
//! is refused (the bake, render, round trip, resume and refusals every layout shares:
//! `lightfield_layouts.rs`).

mod common;

use common::gpu;
use lfdrr::geometry::Frame;
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::field::Field2pp;
use lfdrr::lightfield::layout::Layout;
use lfdrr::lightfield::layout::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::render::raymarch::{GpuVolume, TexelFormat};

fn tmp(name: &str) -> common::Scratch {
    common::scratch("test-2pp", name)
}

use common::scene;

#[test]
fn a_field_with_edited_attributes_is_refused() {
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
