//! `lfdrr bench`: speed against error. Every method on one CT at the reference geometry over a
//! fixed set of poses; median ms per DRR after a warm-up render, one-time costs, and error vs the
//! exact renderer, written as a Markdown table naming the machine and adapter.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;

use super::GeometryArgs;
use lfdrr::geometry::Pose;
use lfdrr::gpu::shaders::Sampling;
use lfdrr::metrics::{compare, median};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};

#[derive(Args)]
pub struct BenchArgs {
    /// CT to benchmark on (e.g. ../shared/data/chest_ct.nii.gz).
    #[arg(long)]
    ct: PathBuf,
    /// Number of poses (deterministic, inside +-10 deg / +-20 mm).
    #[arg(long, default_value_t = 5)]
    poses: usize,
    /// Ray-march steps to measure, voxels, comma separated.
    #[arg(long, default_value = "1,0.5,0.25")]
    steps: String,
    /// Markdown file the table is written to.
    #[arg(long, default_value = "docs/bench.md")]
    out: PathBuf,
    #[command(flatten)]
    geometry: GeometryArgs,
}

/// Deterministic poses (SplitMix64), rotations within +-tau/sqrt(3) per axis, translations +-20 mm.
pub fn bench_poses(n: usize, tau_deg: f64, pd_mm: f64) -> Vec<Pose> {
    let mut state = 0x5eed_1234_u64;
    let mut next = move || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    };
    let r = tau_deg / 3f64.sqrt();
    let mut out = vec![Pose::IDENTITY];
    while out.len() < n {
        out.push(Pose::new(
            [next() * r, next() * r, next() * r],
            [next() * pd_mm, next() * pd_mm, next() * pd_mm],
        ));
    }
    out.truncate(n.max(1));
    out
}

/// The machine, for the table's header.
pub fn machine_line() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cpu}, {cores} cores")
}

struct Row {
    method: String,
    params: String,
    device: String,
    ms: f64,
    once: String,
    worst_cc: f64,
    mean_rel_l2: f64,
    max_abs: f64,
}

pub fn run(a: BenchArgs) -> Result<()> {
    let steps: Vec<f32> = a
        .steps
        .split(',')
        .map(|s| s.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--steps `{}`: comma-separated numbers", a.steps))?;
    anyhow::ensure!(steps.iter().all(|s| *s > 0.0), "--steps must be > 0");
    let t = Instant::now();
    let vol = lfdrr::volume::load(&a.ct)?;
    let load_s = t.elapsed().as_secs_f64();
    let geo = a.geometry.build(vol.center_mm())?;
    let poses = bench_poses(a.poses, 10.0, 20.0);
    let fans: Vec<_> = poses.iter().map(|p| geo.ray_fan(p)).collect();
    let (cols, rows) = (geo.detector.cols, geo.detector.rows);
    let machine = machine_line();
    eprintln!(
        "bench: {} loaded in {load_s:.2} s; {} poses; {machine}",
        a.ct.display(),
        poses.len()
    );

    // Exact references (also the exact renderer's timing).
    let t = Instant::now();
    let exact = ExactRenderer::new(&vol);
    let exact_prep = t.elapsed().as_secs_f64();
    let mut refs = Vec::new();
    let mut exact_ms = Vec::new();
    for f in &fans {
        let t = Instant::now();
        refs.push(exact.render(f));
        exact_ms.push(t.elapsed().as_secs_f64() * 1e3);
        eprintln!("  exact: {:.0} ms", exact_ms.last().unwrap());
    }
    let mut rows_out = vec![Row {
        method: "exact (CPU f64 Siddon)".into(),
        params: "-".into(),
        device: format!("CPU, {} rayon threads", rayon::current_num_threads()),
        ms: median(&exact_ms),
        once: format!("density {:.0} ms", exact_prep * 1e3),
        worst_cc: 1.0,
        mean_rel_l2: 0.0,
        max_abs: 0.0,
    }];

    let t = Instant::now();
    let ctx = super::gpu()?;
    let device_s = t.elapsed().as_secs_f64();
    let adapter = ctx.adapter_line();
    eprintln!("  adapter: {adapter}");
    let mut configs = vec![(TexelFormat::R32Float, Sampling::Manual)];
    if ctx.float32_filterable() {
        configs.push((TexelFormat::R32Float, Sampling::Hardware));
    }
    configs.push((TexelFormat::R16Float, Sampling::Hardware));
    for (format, sampling) in configs {
        let t = Instant::now();
        let rm = GpuRaymarcher::new(&ctx.device, sampling)?;
        let pipe_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, format)?;
        ctx.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| anyhow::anyhow!("poll: {e}"))?;
        let upload_ms = t.elapsed().as_secs_f64() * 1e3;
        let params: Vec<_> = fans
            .iter()
            .map(|f| FanParams::new(&gv.voxel_from_world, f))
            .collect();
        for &step in &steps {
            // Warm-up.
            rm.render(&ctx.device, &ctx.queue, &gv, &params[..1], cols, rows, step)?;
            let mut ms = Vec::new();
            let mut ags = Vec::new();
            for (p, r) in params.iter().zip(&refs) {
                let t = Instant::now();
                let img = rm.render(
                    &ctx.device,
                    &ctx.queue,
                    &gv,
                    std::slice::from_ref(p),
                    cols,
                    rows,
                    step,
                )?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
                ags.push(compare(&img, r));
            }
            let row = Row {
                method: format!("ray-march ({}, {:?} trilinear)", format.name(), sampling)
                    .to_lowercase(),
                params: format!("h = {step} vox"),
                device: ctx.info.name.clone(),
                ms: median(&ms),
                once: format!(
                    "device {:.0} ms, pipeline {pipe_ms:.0} ms, upload {upload_ms:.0} ms",
                    device_s * 1e3
                ),
                worst_cc: ags.iter().map(|a| a.cc).fold(1.0, f64::min),
                mean_rel_l2: ags.iter().map(|a| a.rel_l2).sum::<f64>() / ags.len() as f64,
                max_abs: ags.iter().map(|a| a.max_abs).fold(0.0, f64::max),
            };
            eprintln!(
                "  {} {}: {:.1} ms, CC {:.6}",
                row.method, row.params, row.ms, row.worst_cc
            );
            rows_out.push(row);
        }
    }

    let mut md = String::new();
    writeln!(md, "# lfdrr bench: speed against error\n")?;
    writeln!(
        md,
        "- CT: `{}` ({:?} voxels, {:?} mm), loaded in {load_s:.2} s",
        a.ct.display(),
        vol.dims,
        vol.spacing_mm
    )?;
    writeln!(
        md,
        "- geometry: SAD {} mm, SID {} mm, {}x{} pixels, {} poses within +-10 deg / +-20 mm",
        geo.sad_mm,
        geo.sid_mm,
        cols,
        rows,
        poses.len()
    )?;
    writeln!(md, "- machine: {machine}")?;
    writeln!(md, "- GPU adapter: {adapter}")?;
    writeln!(
        md,
        "- ms: median wall time per DRR (submit to readback) after one warm-up render; errors are \
         vs the exact renderer, water-equivalent path length in mm, over all poses (worst CC, \
         mean rel L2, max |d|)\n"
    )?;
    writeln!(
        md,
        "| method | parameters | device | ms / DRR | speed-up vs exact | one-time costs | CC (worst) | rel L2 (mean) | max abs (mm) |"
    )?;
    writeln!(md, "|---|---|---|---:|---:|---|---:|---:|---:|")?;
    let exact_med = rows_out[0].ms;
    for r in &rows_out {
        writeln!(
            md,
            "| {} | {} | {} | {:.1} | {:.2}x | {} | {:.6} | {:.2e} | {:.3} |",
            r.method,
            r.params,
            r.device,
            r.ms,
            exact_med / r.ms,
            r.once,
            r.worst_cc,
            r.mean_rel_l2,
            r.max_abs
        )?;
    }
    if let Some(dir) = a.out.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    lfdrr::output::write_atomic(&a.out, md.as_bytes())?;
    print!("{md}");
    eprintln!("wrote {}", a.out.display());
    Ok(())
}
