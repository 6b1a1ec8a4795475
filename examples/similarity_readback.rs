//! What scoring DRRs where they are rendered saves: one registration evaluation (render one DRR
//! of a light field, score it against an X-ray) done two ways, side by side in one run:
//! - on the device: `Projector::project_on_device` + `similarity.wgsl` (64 partial sums per
//!   image come back: 2 KiB),
//! - through the host: `Projector::project` (the whole DRR comes back, NaN-checked) + the CPU
//!   twin `score_cpu`,
//!
//! for NCC and GC at several detector sizes, best of `--repeats` means over `--evaluations`.
//! Writes a Markdown table naming the machine and the adapter.
//!
//! ```text
//! cargo run --release --example similarity_readback -- --out docs/results/similarity-readback.md
//! ```

use std::fmt::Write as _;
use std::time::Instant;

use anyhow::Result;
use clap::Parser;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Detector, Frame, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::layout::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::register::similarity::{score_cpu, GpuSimilarity, GpuTarget, Measure, Target};
use lfdrr::render::projector::Projector;
use lfdrr::render::raymarch::{GpuVolume, TexelFormat};
use lfdrr::volume::phantom::Phantom;

#[derive(Parser)]
struct Args {
    /// Detector sizes (square), comma separated.
    #[arg(long, default_value = "128,256,512")]
    pixels: String,
    /// Evaluations per timing.
    #[arg(long, default_value_t = 40)]
    evaluations: usize,
    /// Timings per case (the best is kept).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    #[arg(long, default_value = "docs/results/similarity-readback.md")]
    out: std::path::PathBuf,
}

fn main() -> Result<()> {
    let a = Args::parse();
    let ctx = lfdrr::gpu::GpuContext::new_headless()?;
    let (dev, q) = (&ctx.device, &ctx.queue);
    let vol = Phantom::thorax().voxelize([80, 56, 64], [4.0, 4.0, 4.0], 1)?;
    let space = ProjectionSpace {
        field_mm: [200.0, 200.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    };
    let geo0 = BeamGeometry::reference(vol.center_mm());
    let dir = std::env::temp_dir().join(format!("lfdrr-readback-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("f.zarr");
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float)?;
    let layout = Slab2ppLayout::new(
        &space,
        Slab2ppConfig {
            z_st_mm: -60.0,
            z_uv_mm: 120.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        },
    )?;
    let baker = GpuBaker::<Slab2ppLayout>::new(dev, Sampling::Manual)?;
    let opts = BakeOptions {
        sample_type: lfdrr::lightfield::store::SampleType::F16,
        ..Default::default()
    };
    bake(
        dev,
        q,
        &baker,
        &BakeCt::new(&vol, &gv, &Frame::of(&geo0)),
        &layout,
        &path,
        &opts,
    )?;
    let renderers = Renderers::default();
    let session = FieldSession::open(dev, q, &path, None, &renderers, DeviceChoice::Gpu)?;
    let lf = session.projector(dev, q);
    let sim = GpuSimilarity::new(dev)?;
    let pose = Pose::new([1.0, -0.5, 0.5], [2.0, -1.0, 1.5]);

    let mut md = String::new();
    writeln!(
        md,
        "# Scoring DRRs on the device against reading them back\n"
    )?;
    writeln!(
        md,
        "`cargo run --release --example similarity_readback` (examples/similarity_readback.rs): \
         one registration evaluation = render one DRR of a 2PP light field (f16, the 4 mm thorax \
         phantom) and score it against an X-ray. Mean ms per evaluation over {} evaluations, best \
         of {}, every case in one run.\n",
        a.evaluations, a.repeats
    )?;
    writeln!(
        md,
        "Machine: {}; adapter: {}\n",
        lfdrr::gpu::context::machine_line(),
        ctx.adapter_line()
    )?;
    writeln!(
        md,
        "| pixels | measure | on the device (ms) | read back + CPU twin (ms) | ratio | bytes back: device / host | |score difference| |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|")?;
    for px in a.pixels.split(',') {
        let px: u32 = px.trim().parse()?;
        let mut geo = geo0;
        geo.detector = Detector::from_field(px, px, space.field_mm, 1000.0, 1600.0)?;
        let xray = lf.project(&geo, &[Pose::IDENTITY])?;
        for measure in [Measure::Ncc, Measure::Gc] {
            let target = Target::new(&xray, None, px, px, measure)?;
            let gt = GpuTarget::upload(dev, target.clone());
            let device_once = || -> Result<f64> {
                let buf = lf.project_on_device(&geo, &[pose])?.expect("one dispatch");
                let m = sim.moments(dev, q, &gt, &buf, 1)?;
                Ok(target.score(&m[0])?)
            };
            let host_once = || -> Result<f64> {
                let img = lf.project(&geo, &[pose])?;
                Ok(score_cpu(&target, &img)?[0])
            };
            let (sd, sh) = (device_once()?, host_once()?);
            let time = |f: &dyn Fn() -> Result<f64>| -> Result<f64> {
                let mut best = f64::INFINITY;
                for _ in 0..a.repeats {
                    let t = Instant::now();
                    for _ in 0..a.evaluations {
                        f()?;
                    }
                    best = best.min(t.elapsed().as_secs_f64() * 1e3 / a.evaluations as f64);
                }
                Ok(best)
            };
            let (td, th) = (time(&device_once)?, time(&host_once)?);
            let line = format!(
                "| {px}² | {} | {td:.2} | {th:.2} | {:.2}x | {} / {} | {:.1e} |",
                measure.name(),
                th / td,
                64 * 32,
                px as u64 * px as u64 * 4,
                (sd - sh).abs()
            );
            println!("{line}");
            writeln!(md, "{line}")?;
        }
    }
    writeln!(
        md,
        "\nOn a software adapter the device's memory is the host's, so what reading back costs \
         is the copy and the CPU reduction; on a discrete GPU the DRR would cross PCIe as well. \
         Rerun on the machine you register on."
    )?;
    lfdrr::output::write_atomic(&a.out, md.as_bytes())?;
    println!("{}", a.out.display());
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}
