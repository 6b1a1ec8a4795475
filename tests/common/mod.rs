//! Shared test helpers: the GPU context (printing the adapter, failing loudly when none exists)
//! and small synthetic volumes.
#![allow(dead_code)]

use glam::{DMat3, DVec3};
use lfdrr::gpu::GpuContext;
use lfdrr::volume::Volume;

/// A fresh headless device on the process's one adapter (enumerated by the first test that
/// asks); panics with a clear message when no adapter exists (never skips).
pub fn gpu() -> GpuContext {
    static ADAPTER: std::sync::OnceLock<Result<wgpu::Adapter, String>> = std::sync::OnceLock::new();
    let adapter = ADAPTER.get_or_init(|| {
        lfdrr::gpu::context::quiet_headless_runtime_dir();
        GpuContext::headless_adapter().map_err(|e| e.to_string())
    });
    let ctx = match adapter {
        Ok(a) => GpuContext::on_adapter(a.clone()),
        Err(e) => panic!(
            "GPU tests need a Vulkan adapter and none was found ({e}). Install Mesa lavapipe: \
             `apt-get install -y mesa-vulkan-drivers` (.ci/run does)"
        ),
    };
    let ctx = ctx.unwrap_or_else(|e| panic!("GPU test device: {e}"));
    eprintln!("GPU test adapter: {}", ctx.adapter_line());
    ctx
}

/// The tests' small thorax phantom: 48x40x48 voxels of 6x5x5 mm.
pub fn small_thorax() -> Volume {
    lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([48, 40, 48], [6.0, 5.0, 5.0], 1)
        .unwrap()
}

/// A projection space around [`small_thorax`]: 160 mm field, SAD 1000, +-10 mm, +-5 deg.
pub fn small_space() -> lfdrr::geometry::space::ProjectionSpace {
    lfdrr::geometry::space::ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    }
}

/// The light-field tests' scene: [`small_thorax`], a 48² detector over its 160 mm field at
/// gantry 0 (SAD 1000, SID 1600), and [`small_space`].
pub struct Scene {
    pub vol: Volume,
    pub geo: lfdrr::geometry::BeamGeometry,
    pub space: lfdrr::geometry::space::ProjectionSpace,
}

pub fn scene() -> Scene {
    let vol = small_thorax();
    let mut geo = lfdrr::geometry::BeamGeometry::reference(vol.center_mm());
    geo.detector =
        lfdrr::geometry::Detector::from_field(48, 48, [160.0, 160.0], 1000.0, 1600.0).unwrap();
    Scene {
        vol,
        geo,
        space: small_space(),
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

/// The `lfdrr` binary of this build: `LFDRR_BIN`, else `lfdrr` in the target directory this
/// test runs from (the CLI crate's binary: `cargo test` at the repository root builds it with
/// the tests). Panics naming the path when it is not there.
pub fn lfdrr_path() -> std::path::PathBuf {
    if let Some(p) = std::env::var_os("LFDRR_BIN") {
        return p.into();
    }
    // target/<profile>/deps/<test> -> target/<profile>/lfdrr
    let exe = std::env::current_exe().expect("the test's own path");
    let bin = exe
        .parent()
        .and_then(|deps| deps.parent())
        .expect("a test runs from target/<profile>/deps")
        .join(format!("lfdrr{}", std::env::consts::EXE_SUFFIX));
    assert!(
        bin.exists(),
        "{}: no lfdrr binary; build it (cargo build --bin lfdrr), or run cargo test at the \
         repository root, which builds it with the tests",
        bin.display()
    );
    bin
}

/// The `lfdrr` binary of this build, as a command ([`lfdrr_path`]).
pub fn lfdrr() -> std::process::Command {
    std::process::Command::new(lfdrr_path())
}

/// A fresh, empty scratch directory `lfdrr-SUITE-PID-NAME` under the temp dir, removed with
/// everything in it when the guard is dropped, unless the test is failing: then it is kept and
/// its path printed, to look at what the test left.
pub fn scratch(suite: &str, name: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("lfdrr-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}

/// A test's scratch directory (see [`scratch`]); derefs to its path.
pub struct Scratch(std::path::PathBuf);

impl std::ops::Deref for Scratch {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::path::Path> for Scratch {
    fn as_ref(&self) -> &std::path::Path {
        &self.0
    }
}

impl AsRef<std::ffi::OsStr> for Scratch {
    fn as_ref(&self) -> &std::ffi::OsStr {
        self.0.as_os_str()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!(
                "scratch directory kept for inspection: {}",
                self.0.display()
            );
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A scratch directory that lives as long as the test process (a fixture shared by its tests
/// through a `static`, which is never dropped): `lfdrr-SUITE-PID` under the temp dir, fresh.
/// The ones that earlier runs of the suite left (their process gone) are removed first, so
/// that at most one stays behind.
pub fn process_scratch(suite: &str) -> std::path::PathBuf {
    let tmp = std::env::temp_dir();
    let prefix = format!("lfdrr-{suite}-");
    if let Ok(entries) = std::fs::read_dir(&tmp) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let Some(pid) = name.strip_prefix(&prefix) else {
                continue;
            };
            let Ok(pid) = pid.parse::<u32>() else {
                continue;
            };
            if pid != std::process::id() && !std::path::Path::new(&format!("/proc/{pid}")).exists()
            {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    let d = tmp.join(format!("{prefix}{}", std::process::id()));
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

/// What [`bake_against_twin`] compared.
pub struct TwinComparison {
    pub sampling: lfdrr::gpu::shaders::Sampling,
    pub samples: usize,
    /// Samples above 1 mm (lines that cross the volume).
    pub nonzero: usize,
    /// The largest |GPU - CPU twin| / (|CPU twin| + 1 mm).
    pub worst: f32,
}

/// Bakes `blocks` of `layout` on the GPU with the CLI's sampling (`preferred_sampling`,
/// r32float texels, 0.5-voxel step) and checks every `every`-th window's every `every`-th
/// sample against the CPU twin: within 1% of the line integral plus 0.1 mm (many GPUs
/// interpolate with 8 fractional bits of weight; lavapipe in full precision).
pub fn bake_against_twin<L: lfdrr::lightfield::layout::Layout>(
    ctx: &GpuContext,
    layout: &L,
    vol: &Volume,
    blocks: &[lfdrr::lightfield::bake::Block],
    every: usize,
) -> TwinComparison {
    use lfdrr::geometry::{BeamGeometry, Frame};
    use lfdrr::lightfield::bake::{BakeJob, GpuBaker};
    use lfdrr::lightfield::layout::{bake_sample_cpu, CpuBakeCt, WindowGpu};
    use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
    let (dev, q) = (&ctx.device, &ctx.queue);
    let sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
    let gv = GpuVolume::upload(dev, q, vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<L>::new(dev, sampling).unwrap();
    let geo = BeamGeometry::reference(vol.center_mm());
    let job = BakeJob::new(layout, vol, &Frame::of(&geo), 0.5);
    let density = lfdrr::render::density_of(vol);
    let ct = CpuBakeCt {
        density: &density,
        dims: vol.dims,
        voxel_from_beam: job.voxel_from_beam,
        step_vox: 0.5,
    };
    let params = layout.params();
    let mut out = TwinComparison {
        sampling,
        samples: 0,
        nonzero: 0,
        worst: 0.0,
    };
    for block in blocks {
        let got = baker.bake_block(dev, q, &gv, &job, block).unwrap();
        for win in (block.st_begin..block.st_end).step_by(every) {
            let w = layout.windows()[win];
            for local in (0..w.len() as u32).step_by(every) {
                let cpu =
                    bake_sample_cpu::<L>(&ct, &params, &WindowGpu::from(&w), win as u32, local);
                let gpu = got[(w.offset - block.sample_begin) as usize + local as usize];
                let d = (cpu - gpu).abs();
                assert!(
                    d <= 0.01 * cpu.abs() + 0.1,
                    "{} {sampling:?}: window {win} sample {local}: CPU twin {cpu} mm, GPU {gpu} mm",
                    L::KIND
                );
                out.worst = out.worst.max(d / (cpu.abs() + 1.0));
                out.samples += 1;
                out.nonzero += usize::from(cpu > 1.0);
            }
        }
    }
    out
}

/// One case of `tests/refusals.json`: a request every front end refuses with the same words.
#[derive(Debug, serde::Deserialize)]
pub struct Refusal {
    pub id: String,
    pub what: String,
    /// Fragments the front end's error must contain.
    pub message: Vec<String>,
    /// Front ends that cannot express the request, and why.
    #[serde(default)]
    pub not_in: std::collections::BTreeMap<String, String>,
}

/// The cases of `tests/refusals.json`.
pub fn refusals() -> Vec<Refusal> {
    #[derive(serde::Deserialize)]
    struct Table {
        cases: Vec<Refusal>,
    }
    let t: Table = serde_json::from_str(include_str!("../refusals.json")).expect("refusals.json");
    t.cases
}

impl Refusal {
    /// Panics unless `error` (a front end's refusal of this case) holds every fragment.
    pub fn assert_refused(&self, front_end: &str, error: &str) {
        for f in &self.message {
            assert!(
                error.contains(f.as_str()),
                "{front_end}, {} ({}): `{error}` lacks `{f}`",
                self.id,
                self.what
            );
        }
        eprintln!("{front_end}, {}: {error}", self.id);
    }
}

/// Every file under `dir`, relative (`/`-separated), with its bytes, sorted: two stores compared
/// file for file.
pub fn files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &std::path::Path, dir: &std::path::Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p
                    .strip_prefix(root)
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/");
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// The thorax phantom at 8 mm (40 x 28 x 32 voxels), written as MetaImage to `dir/ct.mha`.
pub fn thorax_mha(dir: &std::path::Path) -> std::path::PathBuf {
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 1)
        .unwrap();
    let p = dir.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&p, &vol).unwrap();
    p
}
