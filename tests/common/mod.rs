//! Shared test helpers: the GPU context (printing the adapter, failing loudly when none exists)
//! and small synthetic volumes.
#![allow(dead_code)]

use glam::{DMat3, DVec3};
use lfdrr::gpu::GpuContext;
use lfdrr::volume::Volume;

/// A headless device; panics with a clear message when no adapter exists (never skips).
pub fn gpu() -> GpuContext {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(lfdrr::gpu::context::quiet_headless_runtime_dir);
    match GpuContext::new_headless() {
        Ok(ctx) => {
            eprintln!("GPU test adapter: {}", ctx.adapter_line());
            ctx
        }
        Err(e) => panic!(
            "GPU tests need a Vulkan adapter and none was found ({e}). Install Mesa lavapipe: \
             `apt-get install -y mesa-vulkan-drivers` (.ci/run does)"
        ),
    }
}

/// A volume of constant HU, axis-aligned, centred at the origin.
pub fn constant_volume(dims: [usize; 3], spacing_mm: [f64; 3], hu: f32) -> Volume {
    let n = dims[0] * dims[1] * dims[2];
    let origin = -DVec3::new(
        (dims[0] as f64 - 1.0) * 0.5 * spacing_mm[0],
        (dims[1] as f64 - 1.0) * 0.5 * spacing_mm[1],
        (dims[2] as f64 - 1.0) * 0.5 * spacing_mm[2],
    );
    Volume::new(dims, spacing_mm, origin, DMat3::IDENTITY, vec![hu; n], None).unwrap()
}

/// A deterministic pseudo-random stream in [0, 1): the library's SplitMix64.
pub use lfdrr::geometry::space::SplitMix as Rng;

/// A volume of random HU in [-1000, 2000] with the given geometry.
pub fn random_volume(
    dims: [usize; 3],
    spacing_mm: [f64; 3],
    origin: DVec3,
    direction: DMat3,
    seed: u64,
) -> Volume {
    let mut rng = Rng(seed);
    let n = dims[0] * dims[1] * dims[2];
    let hu = (0..n).map(|_| rng.range(-1000.0, 2000.0) as f32).collect();
    Volume::new(dims, spacing_mm, origin, direction, hu, None).unwrap()
}

/// Writes a store's `zarr.json` (the parsed `json`) with its `attributes_digest` recomputed, as
/// a consistent forgery (or a writer bug) would leave it: the checks behind the digest (the
/// windows recomputed from the config, the plane, the parameterization) then get their turn.
pub fn write_attributes_with_digest(meta: &std::path::Path, json: &mut serde_json::Value) {
    let d = lfdrr::lightfield::store::attributes_digest(json["attributes"].as_object().unwrap());
    json["attributes"]["attributes_digest"] = serde_json::json!(d);
    std::fs::write(meta, json.to_string()).unwrap();
}

/// The `lfdrr` binary of this build.
pub fn lfdrr() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_lfdrr"))
}

/// A fresh, empty scratch directory `lfdrr-SUITE-PID-NAME` under the temp dir.
pub fn scratch(suite: &str, name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("lfdrr-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `cmd`: (success, stderr).
pub fn run_status(cmd: &mut std::process::Command) -> (bool, String) {
    let out = cmd.output().expect("lfdrr runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
