//! Every WGSL file is composed and validated by naga (no GPU needed), and every host struct's
//! size matches naga's layout of its WGSL twin.

use lfdrr::gpu::shaders::{compose_with, validate, Sampling, SOURCES, VARIANTS};

/// Top-level entry files (the ones with a `@compute` entry point).
fn entries() -> Vec<&'static str> {
    SOURCES
        .iter()
        .filter(|(n, _)| !n.starts_with("shared/"))
        .map(|(n, _)| *n)
        .collect()
}

#[test]
fn every_shader_validates_in_every_variant() {
    assert!(!entries().is_empty());
    let (samplers, samples) = (VARIANTS[0].1, VARIANTS[1].1);
    for entry in entries() {
        for sampler in samplers {
            for sample in samples {
                let subs = [("SAMPLER", *sampler), ("SAMPLES", *sample)];
                let wgsl = compose_with(entry, &subs).unwrap();
                validate(entry, &wgsl).unwrap_or_else(|e| panic!("{entry} {subs:?}: {e}"));
            }
        }
    }
}

#[test]
fn every_wgsl_file_on_disk_is_embedded() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut on_disk = Vec::new();
    for sub in ["", "shared"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "wgsl") {
                let rel = p
                    .strip_prefix(&dir)
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/");
                on_disk.push(rel);
            }
        }
    }
    for f in &on_disk {
        assert!(
            SOURCES.iter().any(|(n, _)| n == f),
            "shaders/{f} is not listed in lfdrr::gpu::shaders::SOURCES"
        );
    }
}

/// Size of the WGSL struct `name` in `entry` according to naga's layouter.
fn wgsl_size(entry: &str, name: &str) -> u32 {
    let wgsl = compose_with(
        entry,
        &[
            ("SAMPLER", Sampling::Hardware.include()),
            ("SAMPLES", "shared/samples_f32.wgsl"),
        ],
    )
    .unwrap();
    let module = validate(entry, &wgsl).unwrap();
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    let (handle, _) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{name} not in {entry}"));
    layouter[handle].size
}

#[test]
fn host_structs_match_naga_layout() {
    use lfdrr::render::raymarch::{FanParams, MarchParams};
    let pairs: &[(&str, &str, usize)] = &[
        (
            "raymarch.wgsl",
            "MarchParams",
            std::mem::size_of::<MarchParams>(),
        ),
        (
            "raymarch.wgsl",
            "FanParams",
            std::mem::size_of::<FanParams>(),
        ),
        (
            "bake_dpp.wgsl",
            "DppParams",
            std::mem::size_of::<lfdrr::lightfield::gpu_types::DppParams>(),
        ),
        (
            "bake_dpp.wgsl",
            "WindowGpu",
            std::mem::size_of::<lfdrr::lightfield::gpu_types::WindowGpu>(),
        ),
        (
            "bake_dpp.wgsl",
            "BakeParamsDpp",
            std::mem::size_of::<lfdrr::lightfield::gpu_types::BakeParamsDpp>(),
        ),
        (
            "render_dpp.wgsl",
            "RenderParamsDpp",
            std::mem::size_of::<lfdrr::lightfield::gpu_types::RenderParamsDpp>(),
        ),
        (
            "render_dpp.wgsl",
            "FanBeam",
            std::mem::size_of::<lfdrr::lightfield::gpu_types::FanBeam>(),
        ),
    ];
    for (entry, name, host) in pairs {
        assert_eq!(wgsl_size(entry, name) as usize, *host, "{name} in {entry}");
    }
}
