//! `lfdrr space`, `lfdrr bake` and the light-field half of `lfdrr render`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use super::{GeometryArgs, TexelArg};
use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::lightfield::bake::{bake_2pp, BakeOptions, GpuBaker2pp};
use lfdrr::lightfield::field::Frame;
use lfdrr::lightfield::session::{FieldSession, RenderedBy};
use lfdrr::lightfield::layout_2pp::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::plan::{ct_z_range_beam, plan_2pp, PlanOptions};
use lfdrr::lightfield::space::ProjectionSpace;
use lfdrr::lightfield::store::SampleType;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};

#[derive(Args)]
pub struct SpaceArgs {
    /// `reference` (fd 200x200 mm, d_si 1000 mm, pd 20/20/20 mm, tau 10 deg), `quality-test`
    /// (tau 20 deg) or a TOML file with field_mm, d_si_mm, pd_max_mm, tau_deg.
    #[arg(long, default_value = "reference")]
    space: String,
    /// Print the derived source box, field box and sigmas (the default action).
    #[arg(long)]
    describe: bool,
    /// Also write the space as TOML to this file (a template to edit).
    #[arg(long)]
    write: Option<PathBuf>,
}

pub fn space(a: SpaceArgs) -> Result<()> {
    let sp = ProjectionSpace::load(&a.space)?;
    println!("{}", sp.describe());
    if let Some(p) = a.write {
        lfdrr::output::write_atomic(&p, sp.to_toml().as_bytes())?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// Parses `512MiB`, `1GiB`, `300MB`, `1000000` into bytes.
pub fn parse_bytes(s: &str) -> Result<u64> {
    let t = s.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let v: f64 = num
        .parse()
        .map_err(|_| anyhow::anyhow!("`{s}`: not a size (e.g. 512MiB)"))?;
    let mult = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "kib" => 1024.0,
        "mib" => 1024.0 * 1024.0,
        "gib" => 1024.0 * 1024.0 * 1024.0,
        "kb" => 1e3,
        "mb" => 1e6,
        "gb" => 1e9,
        u => anyhow::bail!("`{s}`: unknown unit `{u}` (B, KiB, MiB, GiB, kB, MB, GB)"),
    };
    anyhow::ensure!(v > 0.0, "`{s}`: must be > 0");
    Ok((v * mult) as u64)
}

#[derive(Args)]
pub struct BakeArgs {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    #[arg(long)]
    ct: PathBuf,
    /// Projection space: `reference`, `quality-test` or a TOML file (see `lfdrr space`).
    #[arg(long, default_value = "reference")]
    space: String,
    /// Memory budget for the samples when the planner chooses planes and steps (e.g. 512MiB).
    #[arg(long, default_value = "512MiB")]
    budget: String,
    /// st-plane position along the beam axis, mm from the isocenter (+ toward the source).
    /// With --z-uv, --st-step and --uv-step, skips the planner.
    #[arg(long, allow_hyphen_values = true)]
    z_st: Option<f64>,
    /// uv-plane position along the beam axis, mm from the isocenter.
    #[arg(long, allow_hyphen_values = true)]
    z_uv: Option<f64>,
    /// st lattice step, mm.
    #[arg(long)]
    st_step: Option<f64>,
    /// uv lattice step, mm.
    #[arg(long)]
    uv_step: Option<f64>,
    /// Sample type: f32, f16 (half the bytes) or u16 (half the bytes, fixed-point with a per-field scale).
    #[arg(long, default_value = "f16")]
    sample: String,
    /// Ray-march step of the baker, voxels.
    #[arg(long, default_value_t = lfdrr::render::raymarch::STEP_DEFAULT_VOX)]
    step: f32,
    /// Texel format of the CT texture the baker samples.
    #[arg(long, value_enum, default_value = "r32float")]
    texels: TexelArg,
    /// Gantry angle of the light-field frame, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    gantry: f64,
    /// Isocenter X,Y,Z in CT (LPS) mm [default: the volume's centre].
    #[arg(long)]
    isocenter: Option<String>,
    /// Replace an existing field at --out.
    #[arg(long)]
    overwrite: bool,
    /// Samples per block (one store chunk and one GPU dispatch).
    #[arg(long, default_value_t = 1 << 22)]
    block_samples: u64,
    /// Output light field (a Zarr v3 store, a directory). An interrupted bake resumes from
    /// OUT.partial when run again with the same arguments.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
pub struct PlanArgs {
    /// CT whose extent along the beam axis the planes are placed against.
    #[arg(long)]
    ct: PathBuf,
    /// Projection space: `reference`, `quality-test` or a TOML file.
    #[arg(long, default_value = "reference")]
    space: String,
    /// Memory budget for the samples (e.g. 512MiB).
    #[arg(long, default_value = "512MiB")]
    budget: String,
    /// Sample type the budget is counted in (f32: 4 bytes, f16/u16: 2 bytes).
    #[arg(long, default_value = "f16")]
    sample: String,
    /// Candidates to print.
    #[arg(long, default_value_t = 25)]
    show: usize,
    /// Random valid rays per eps1 estimate.
    #[arg(long, default_value_t = 20_000)]
    rays: usize,
    /// Gantry angle of the light-field frame, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    gantry: f64,
}

/// `lfdrr plan`: the 2PP planner's candidates (plane positions, steps, eps1) under a budget.
pub fn plan(a: PlanArgs) -> Result<()> {
    let space = ProjectionSpace::load(&a.space)?;
    let sample_type: SampleType = a.sample.parse().map_err(|e| anyhow::anyhow!("--sample: {e}"))?;
    let budget = parse_bytes(&a.budget).context("--budget")?;
    let vol = lfdrr::volume::load(&a.ct)?;
    let frame = Frame { gantry_deg: a.gantry, isocenter_mm: vol.center_mm().to_array() };
    let z_range = ct_z_range_beam(&vol, &frame.ct_from_beam());
    let opts = PlanOptions { n_rays: a.rays, ..PlanOptions::default() };
    let t = Instant::now();
    let cands = plan_2pp(&space, z_range, budget, sample_type.bytes() as u64, &opts)?;
    println!("{}", lfdrr::lightfield::plan::format_candidates(&cands, z_range, a.show));
    println!(
        "{} candidates in {:.1} s; best: z_st {:+.1} mm, z_uv {:+.1} mm (beam frame, from the isocenter),          st {:.3} mm, uv {:.3} mm",
        cands.len(),
        t.elapsed().as_secs_f64(),
        cands[0].config.z_st_mm,
        cands[0].config.z_uv_mm,
        cands[0].config.st_step_mm,
        cands[0].config.uv_step_mm
    );
    Ok(())
}

/// The planner's best configuration for `space` and `vol`, printing what it tried.
pub fn plan_config(
    space: &ProjectionSpace,
    vol: &lfdrr::volume::Volume,
    frame: &Frame,
    budget: u64,
    sample_bytes: u64,
) -> Result<Slab2ppConfig> {
    let z_range = ct_z_range_beam(vol, &frame.ct_from_beam());
    let t = Instant::now();
    let cands = plan_2pp(
        space,
        z_range,
        budget,
        sample_bytes,
        &PlanOptions::default(),
    )?;
    eprintln!(
        "{}",
        lfdrr::lightfield::plan::format_candidates(&cands, z_range, 8)
    );
    tracing::info!(
        "planned {} candidates in {:.1} s",
        cands.len(),
        t.elapsed().as_secs_f64()
    );
    Ok(cands[0].config)
}

pub fn bake(a: BakeArgs) -> Result<()> {
    let space = ProjectionSpace::load(&a.space)?;
    let sample_type: SampleType = a
        .sample
        .parse()
        .map_err(|e| anyhow::anyhow!("--sample: {e}"))?;
    let budget = parse_bytes(&a.budget).context("--budget")?;
    let t = Instant::now();
    let vol = lfdrr::volume::load(&a.ct)?;
    tracing::info!(
        "loaded {} in {:.2} s",
        a.ct.display(),
        t.elapsed().as_secs_f64()
    );
    let iso = match &a.isocenter {
        Some(s) => {
            let v = super::numbers("isocenter", s)?;
            anyhow::ensure!(v.len() == 3, "--isocenter `{s}`: expected X,Y,Z mm (LPS)");
            glam::DVec3::new(v[0], v[1], v[2])
        }
        None => vol.center_mm(),
    };
    let frame = Frame {
        gantry_deg: a.gantry,
        isocenter_mm: iso.to_array(),
    };
    let config = match (a.z_st, a.z_uv, a.st_step, a.uv_step) {
        (Some(z_st_mm), Some(z_uv_mm), Some(st_step_mm), Some(uv_step_mm)) => Slab2ppConfig {
            z_st_mm,
            z_uv_mm,
            st_step_mm,
            uv_step_mm,
        },
        (None, None, None, None) => {
            plan_config(&space, &vol, &frame, budget, sample_type.bytes() as u64)?
        }
        _ => anyhow::bail!(
            "give all of --z-st, --z-uv, --st-step, --uv-step, or none (the planner chooses)"
        ),
    };
    let layout = Slab2ppLayout::new(&space, config)?;
    let bytes = layout.total_samples * sample_type.bytes() as u64;
    println!(
        "2PP layout: planes z_st {:.1} mm, z_uv {:.1} mm; steps st {:.3} mm, uv {:.3} mm; {}x{} st samples; \
         {} samples ({:.1} MiB as {}), {:.1}% of a classic slab",
        config.z_st_mm,
        config.z_uv_mm,
        config.st_step_mm,
        config.uv_step_mm,
        layout.st_count[0],
        layout.st_count[1],
        layout.total_samples,
        bytes as f64 / 1048576.0,
        sample_type.name(),
        100.0 * layout.stored_samples() as f64 / layout.classic_samples() as f64
    );
    let ctx = super::gpu()?;
    tracing::info!("adapter: {}", ctx.adapter_line());
    let format = match a.texels {
        TexelArg::R32float => TexelFormat::R32Float,
        TexelArg::R16float => TexelFormat::R16Float,
    };
    let sampling = GpuRaymarcher::preferred_sampling(&ctx.device, format);
    let baker = GpuBaker2pp::new(&ctx.device, sampling)?;
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, format)?;
    let opts = BakeOptions {
        sample_type,
        step_vox: a.step,
        block_samples: a.block_samples,
        overwrite: a.overwrite,
        stop_after_blocks: None,
        progress: true,
    };
    let rep = bake_2pp(
        &ctx.device,
        &ctx.queue,
        &baker,
        &gv,
        &vol,
        &layout,
        &frame,
        &a.out,
        &opts,
    )?;
    println!(
        "baked {} of {} blocks ({} samples) in {:.1} s ({:.2} M rays/s){}; wrote {}",
        rep.blocks_baked,
        rep.blocks_total,
        rep.samples,
        rep.seconds,
        rep.samples as f64 / rep.seconds.max(1e-9) / 1e6,
        if rep.saturated > 0 {
            format!(", {} u16 samples saturated", rep.saturated)
        } else {
            String::new()
        },
        a.out.display()
    );
    Ok(())
}

/// Renders `poses` from a light field (WEPL mm, concatenated). Poses outside the space are an
/// error naming the bound, or are ray-marched through `ct` when `fallback` is set.
pub fn render_field(
    path: &Path,
    ct: Option<&lfdrr::volume::Volume>,
    geometry: &GeometryArgs,
    poses: &[Pose],
    fallback: bool,
    step: f32,
) -> Result<(Vec<f32>, BeamGeometry)> {
    let meta = lfdrr::lightfield::field::read_meta(path)?;
    let geo = geometry.build_with(
        glam::DVec3::from_array(meta.frame.isocenter_mm),
        meta.frame.gantry_deg,
        meta.space.d_si_mm,
    )?;
    if fallback && ct.is_none() {
        anyhow::bail!("--fallback raymarch needs --ct");
    }
    let ctx = super::gpu()?;
    tracing::info!("adapter: {}", ctx.adapter_line());
    let t = Instant::now();
    let session = FieldSession::open(&ctx.device, &ctx.queue, path, ct)?;
    tracing::info!(
        "opened {} ({} samples, {:.1} MiB on disk) and uploaded in {:.2} s",
        path.display(),
        session.total_samples,
        session.bytes_on_disk as f64 / 1048576.0,
        t.elapsed().as_secs_f64()
    );
    let (images, how) = session
        .render(&ctx.device, &ctx.queue, &geo, poses, fallback, step)
        .map_err(|e| match e {
            lfdrr::Error::OutsideSpace(_) if !fallback => {
                anyhow::anyhow!("{e} (use --fallback raymarch with --ct to ray-march such poses)")
            }
            e => e.into(),
        })?;
    for (i, h) in how.iter().enumerate() {
        if *h == RenderedBy::RaymarchFallback {
            tracing::warn!("pose {i} ({}) is outside the projection space: ray-marched", poses[i]);
        }
    }
    Ok((images, geo))
}
