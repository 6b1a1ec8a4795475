//! WGSL sources, embedded at build time, and their composition: WGSL has no includes, so a line
//! `#include "shared/NAME.wgsl"` is replaced by that file (once per module). Every composed
//! module is validated by naga in `tests/shaders.rs`, without a GPU.

use crate::error::{Error, Result};

/// `(path, text)` of each named WGSL file, embedded from `shaders/`.
macro_rules! sources {
    ($($name:literal),* $(,)?) => {
        &[$(($name, include_str!(concat!("../../shaders/", $name)))),*]
    };
}

/// Every WGSL file in `shaders/`, by path relative to it.
pub const SOURCES: &[(&str, &str)] = sources![
    "raymarch.wgsl",
    "floor.wgsl",
    "bake_2pp.wgsl",
    "render_2pp.wgsl",
    "similarity.wgsl",
    "beam_map.wgsl",
    "shared/params.wgsl",
    "shared/occupancy.wgsl",
    "shared/ray.wgsl",
    "shared/sample_hw.wgsl",
    "shared/sample_manual.wgsl",
    "shared/slab_2pp.wgsl",
    "shared/samples_f32.wgsl",
    "shared/samples_f16.wgsl",
    "shared/samples_u16.wgsl",
    "bake_dpp.wgsl",
    "render_dpp.wgsl",
    "shared/dpp.wgsl",
    "shared/window.wgsl",
    "shared/pages.wgsl",
    "shared/pages_one.wgsl",
    "shared/render_lf.wgsl",
    "shared/bake_lf.wgsl",
];

/// How the volume texture is sampled: hardware trilinear, or 8 `textureLoad`s blended in the
/// shader (for adapters without filterable r32float).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Sampling {
    Hardware,
    Manual,
}

impl Sampling {
    /// The shared file implementing `line_sampler` and `sample_line`.
    pub fn include(self) -> &'static str {
        match self {
            Sampling::Hardware => "shared/sample_hw.wgsl",
            Sampling::Manual => "shared/sample_manual.wgsl",
        }
    }
}

fn source(name: &str) -> Result<&'static str> {
    SOURCES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, s)| *s)
        .ok_or_else(|| Error::Gpu(format!("unknown shader source `{name}`")))
}

/// Composes `entry` (a top-level file) with its includes; `#include "SAMPLER"` picks `sampling`.
pub fn compose(entry: &str, sampling: Sampling) -> Result<String> {
    compose_with(entry, &[("SAMPLER", sampling.include())])
}

/// Composes `entry`, replacing `#include "KEY"` by the file that `subs` maps KEY to.
pub fn compose_with(entry: &str, subs: &[(&str, &str)]) -> Result<String> {
    let mut out = String::new();
    let mut seen = Vec::new();
    expand(entry, subs, &mut seen, &mut out)?;
    Ok(out)
}

fn expand(
    name: &str,
    subs: &[(&str, &str)],
    seen: &mut Vec<String>,
    out: &mut String,
) -> Result<()> {
    if seen.iter().any(|s| s == name) {
        return Ok(());
    }
    seen.push(name.to_string());
    for line in source(name)?.lines() {
        if let Some(rest) = line.trim().strip_prefix("#include") {
            let inc = rest.trim().trim_matches('"');
            let inc = subs
                .iter()
                .find(|(k, _)| *k == inc)
                .map(|(_, v)| *v)
                .unwrap_or(inc);
            expand(inc, subs, seen, out)?;
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    Ok(())
}

/// Every substitution a top-level shader may use, for validating all variants.
pub const VARIANTS: &[(&str, &[&str])] = &[
    (
        "SAMPLER",
        &["shared/sample_hw.wgsl", "shared/sample_manual.wgsl"],
    ),
    (
        "SAMPLES",
        &[
            "shared/samples_f32.wgsl",
            "shared/samples_f16.wgsl",
            "shared/samples_u16.wgsl",
        ],
    ),
    // A field in one page: the render pipelines substitute the file itself.
    (
        "shared/pages.wgsl",
        &["shared/pages.wgsl", "shared/pages_one.wgsl"],
    ),
];

/// Parses and validates composed WGSL with naga; returns the module for layout checks.
pub fn validate(name: &str, wgsl: &str) -> Result<naga::Module> {
    let module = naga::front::wgsl::parse_str(wgsl)
        .map_err(|e| Error::Gpu(format!("{name}: {}", e.emit_to_string(wgsl))))?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| Error::Gpu(format!("{name}: {}", e.emit_to_string(wgsl))))?;
    Ok(module)
}

/// Creates a shader module from composed WGSL.
pub fn create_module(device: &wgpu::Device, label: &str, wgsl: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(wgsl.into()),
    })
}
