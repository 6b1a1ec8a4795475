//! `lfdrr bench`: speed against error. Every method on one CT at the reference geometry:
//! the exact renderer, the GPU ray-march (texel formats, samplings, steps) and 2PP light fields
//! (planner-chosen for each budget, f32/f16/u16), over the thesis's pose protocol scaled into the
//! projection space plus random valid poses. Writes a Markdown table (machine and adapter named)
//! and a CSV for `tools/plot_bench.py`.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;

use crate::cli::GeometryArgs;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::Frame;
use lfdrr::geometry::Pose;
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, write_field, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::field::{AnyField, Field};
use lfdrr::lightfield::layout::{DppLayout, Layout, Slab2ppLayout};
use lfdrr::lightfield::parameterization::{summary_2pp, Parameterization, PlannedLayout};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::samples::SampleData;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderDevice};
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::{compare, median, Agreement};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::projector::Projector;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};

#[derive(Args)]
pub struct BenchArgs {
    /// CT to benchmark on (e.g. ../shared/data/chest_ct.nii.gz).
    #[arg(long)]
    ct: PathBuf,
    /// Projection space of the light fields and the poses (see `lfdrr space`).
    #[arg(long, default_value = "reference")]
    space: String,
    /// Random valid poses (besides the protocol); the ray-march variants are timed on these.
    #[arg(long, default_value_t = 10)]
    random_poses: usize,
    /// Run the thesis protocol (Table 6.3) scaled into the space: 40 rotations about x and about
    /// y over [-tau, tau], 30 translations along the beam axis over [-pd_z, pd_z].
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    protocol: bool,
    /// Ray-march steps to measure, voxels, comma separated.
    #[arg(long, default_value = "1,0.5,0.25")]
    steps: String,
    /// Light-field sample budgets (planner input, per f16/u16 sample), comma separated; empty
    /// to skip the light fields.
    #[arg(long, default_value = "32MiB,128MiB,512MiB")]
    lf_budgets: String,
    /// DPP budgets (spherical and equal-area directions), comma separated; empty to skip.
    #[arg(long, default_value = "32MiB,128MiB")]
    dpp_budgets: String,
    /// Light-field renderers to measure, comma separated: `gpu` (WGSL on the adapter), `cpu`
    /// (the native CPU renderer); each field, sample type and pose set is rendered by both, side
    /// by side.
    #[arg(long, default_value = "gpu,cpu")]
    lf_devices: String,
    /// Where baked fields are kept (reused on a rerun when they match the CT and config).
    #[arg(long, default_value = "target/bench-fields")]
    lf_dir: PathBuf,
    /// Markdown file the table is written to.
    #[arg(long, default_value = "docs/results/bench.md")]
    out: PathBuf,
    /// CSV of the same rows (for tools/plot_bench.py).
    #[arg(long, default_value = "docs/results/bench.csv")]
    csv: PathBuf,
    /// The polychromatic rows' spectrum (a built-in or a CSV file; empty to skip them): its
    /// DRRs by the exact renderer, the ray-march and a two-material 2PP field of
    /// --poly-budget, on the random poses.
    #[arg(long, default_value = "70kvp")]
    poly_spectrum: String,
    /// The two-material field's planner budget.
    #[arg(long, default_value = "32MiB", value_parser = |s: &str| crate::cli::field::parse_bytes(s))]
    poly_budget: u64,
    #[command(flatten)]
    geometry: GeometryArgs,
}

/// The thesis protocol scaled into `space`, with a group name per pose.
pub fn protocol_poses(space: &ProjectionSpace) -> Vec<(&'static str, Pose)> {
    let lin = |n: usize, lo: f64, hi: f64| {
        (0..n).map(move |i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
    };
    let tau = space.tau_deg;
    let mut out = Vec::new();
    out.extend(lin(40, -tau, tau).map(|a| ("rot-x", Pose::new([a, 0.0, 0.0], [0.0; 3]))));
    out.extend(lin(40, -tau, tau).map(|a| ("rot-y", Pose::new([0.0, a, 0.0], [0.0; 3]))));
    let pz = space.pd_max_mm[2];
    out.extend(lin(30, -pz, pz).map(|t| ("trans-z", Pose::new([0.0; 3], [0.0, 0.0, t]))));
    out
}

/// The light-field renderer's device column for the CPU.
pub(super) fn cpu_threads() -> String {
    format!("CPU, {} threads", rayon::current_num_threads())
}

/// The f32 field of `layout` at `path`: reused when it holds that layout of `vol`, baked
/// otherwise; with the bake's seconds (NaN when reused), its samples and its bytes on disk.
fn bake_or_reuse<L: Layout>(
    dev: &wgpu::Device,
    q: &wgpu::Queue,
    baker: &GpuBaker<L>,
    ct: &BakeCt,
    layout: &L,
    path: &std::path::Path,
) -> Result<(f64, Vec<f32>, u64, AnyField)>
where
    AnyField: From<Field<L>>,
{
    let vol = ct.volume;
    let reuse = Field::<L>::open(path, Some(vol))
        .ok()
        .filter(|f| f.layout.windows() == layout.windows());
    let (bake_s, f) = match reuse {
        Some(f) => (f64::NAN, f),
        None => {
            let opts = BakeOptions {
                progress: crate::cli::progress_bar(),
                mode: lfdrr::lightfield::store::StoreMode::Overwrite,
                ..Default::default()
            };
            let rep = bake(dev, q, baker, ct, layout, path, &opts)?;
            (rep.seconds, Field::open(path, Some(vol))?)
        }
    };
    let SampleData::F32(v) = &f.samples else {
        anyhow::bail!("expected f32 samples")
    };
    Ok((bake_s, v.clone(), f.bytes_on_disk, AnyField::from(f)))
}

struct Row {
    method: String,
    params: String,
    device: String,
    once: String,
    m: Measured,
}

/// The references every row is judged against, per pose: the exact renderer's and the
/// ray-march's that bakes the light fields.
pub(super) struct Refs {
    pub exact: Vec<Vec<f32>>,
    pub raymarch: Vec<Vec<f32>>,
}

/// A projector timed over poses.
pub(super) struct Measured {
    /// Median ms per DRR, one pose per call (after one warm-up call).
    pub ms: f64,
    /// ms per DRR of all poses in one call, when asked.
    pub batch_ms: Option<f64>,
    /// Against the ray-march reference (none in the exact renderer's own row).
    pub vs_rm: Option<Agreement>,
    pub vs_exact: Agreement,
    /// The pose group of the worst CC against the ray-march.
    pub worst_group: String,
}

/// Times `p` pose by pose over `poses` (the first poses of the references), compares every
/// image with the references, and with `batch` times all poses in one call too.
pub(super) fn measure(
    p: &dyn Projector,
    geo: &lfdrr::geometry::BeamGeometry,
    poses: &[(&str, Pose)],
    refs: &Refs,
    batch: bool,
) -> Result<Measured> {
    let just: Vec<Pose> = poses.iter().map(|(_, p)| *p).collect();
    p.project(geo, &just[..1])?;
    let (mut ms, mut vs_ex, mut vs_rm) = (Vec::new(), Vec::new(), Vec::new());
    let mut worst = (2.0f64, "");
    for (i, pose) in just.iter().enumerate() {
        let t = Instant::now();
        let img = p.project(geo, std::slice::from_ref(pose))?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        let ag = compare(&img, &refs.raymarch[i]);
        if ag.cc < worst.0 {
            worst = (ag.cc, poses[i].0);
        }
        vs_rm.push(ag);
        vs_ex.push(compare(&img, &refs.exact[i]));
    }
    let batch_ms = if batch {
        let t = Instant::now();
        p.project(geo, &just)?;
        Some(t.elapsed().as_secs_f64() * 1e3 / just.len() as f64)
    } else {
        None
    };
    Ok(Measured {
        ms: median(&ms),
        batch_ms,
        vs_rm: Some(summarize(&vs_rm)),
        vs_exact: summarize(&vs_ex),
        worst_group: worst.1.to_string(),
    })
}

/// Worst CC, mean rel L2, max abs over a list.
pub(super) fn summarize(ags: &[Agreement]) -> Agreement {
    Agreement {
        cc: ags.iter().map(|a| a.cc).fold(1.0, f64::min),
        rel_l2: ags.iter().map(|a| a.rel_l2).sum::<f64>() / ags.len().max(1) as f64,
        max_abs: ags.iter().map(|a| a.max_abs).fold(0.0, f64::max),
    }
}

/// The comma-separated budgets of `s` (none for an empty list).
fn budget_list(s: &str) -> lfdrr::Result<Vec<u64>> {
    s.split(',')
        .filter(|s| !s.trim().is_empty())
        .map(crate::cli::field::parse_bytes)
        .collect()
}

/// The CT file's name up to its first dot: the start of the bench's field names.
fn stem(ct: &std::path::Path) -> String {
    ct.file_name().map_or("ct".into(), |n| {
        n.to_string_lossy().split('.').next().unwrap_or("ct").into()
    })
}

pub fn run(a: BenchArgs) -> Result<()> {
    let steps = crate::cli::list(&a.steps, str::parse::<f32>)
        .map_err(|_| anyhow::anyhow!("--steps `{}`: comma-separated numbers", a.steps))?;
    anyhow::ensure!(steps.iter().all(|s| *s > 0.0), "--steps must be > 0");
    let budgets = budget_list(&a.lf_budgets)?;
    // Refused before the long work when it does not read.
    let poly_beam = match a.poly_spectrum.trim() {
        "" => None,
        name => Some(lfdrr::physics::Beam::new(
            lfdrr::physics::MU_WATER_DEFAULT,
            None,
            Some(lfdrr::physics::Spectrum::parse(name)?),
            None,
        )?),
    };
    let dpp_budgets = budget_list(&a.dpp_budgets)?;
    let lf_devices: Vec<RenderDevice> = a
        .lf_devices
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| match s.trim() {
            "gpu" => Ok(RenderDevice::Gpu),
            "cpu" => Ok(RenderDevice::Cpu),
            other => Err(anyhow::anyhow!("--lf-devices `{other}`: gpu or cpu")),
        })
        .collect::<Result<_>>()?;
    let space = ProjectionSpace::load(&a.space)?;
    let t = Instant::now();
    let vol = lfdrr::volume::load(&a.ct)?;
    let load_s = t.elapsed().as_secs_f64();
    let geo = a.geometry.build_with(vol.center_mm(), 0.0, space.d_si_mm)?;
    let frame = Frame::of(&geo);
    let (cols, rows) = (geo.detector.cols, geo.detector.rows);
    let machine = crate::cli::machine_line();

    // Poses: the random ones first (the ray-march variants use those), then the protocol.
    let mut rng = SplitMix(0x5eed_1234);
    let mut poses: Vec<(&str, Pose)> = (0..a.random_poses)
        .map(|_| ("random", space.sample_pose(&mut rng)))
        .collect();
    if a.protocol {
        poses.extend(protocol_poses(&space));
    }
    anyhow::ensure!(
        !poses.is_empty(),
        "no poses: give --random-poses or --protocol true"
    );
    let n_random = a.random_poses.min(poses.len()).max(1);
    eprintln!(
        "bench: {} ({:?}) loaded in {load_s:.2} s; {} poses; {machine}",
        a.ct.display(),
        vol.dims,
        poses.len()
    );

    // Exact references.
    let t = Instant::now();
    let exact = ExactRenderer::new(&vol);
    let exact_prep = t.elapsed().as_secs_f64();
    let (mut exact_refs, mut exact_ms) = (Vec::new(), Vec::new());
    for (i, (_, p)) in poses.iter().enumerate() {
        let t = Instant::now();
        exact_refs.push(exact.project(&geo, std::slice::from_ref(p))?);
        exact_ms.push(t.elapsed().as_secs_f64() * 1e3);
        if i % 20 == 0 {
            eprintln!("  exact {}/{}: {:.0} ms", i + 1, poses.len(), exact_ms[i]);
        }
    }
    let mut table = vec![Row {
        method: exact.name(),
        params: "-".into(),
        device: cpu_threads(),
        once: format!("load {load_s:.1} s, density {:.0} ms", exact_prep * 1e3),
        m: Measured {
            ms: median(&exact_ms),
            batch_ms: None,
            vs_rm: None,
            vs_exact: Agreement {
                cc: 1.0,
                rel_l2: 0.0,
                max_abs: 0.0,
            },
            worst_group: "-".into(),
        },
    }];

    let t = Instant::now();
    let ctx = crate::cli::gpu()?;
    let device_ms = t.elapsed().as_secs_f64() * 1e3;
    let adapter = ctx.adapter_line();
    eprintln!("  adapter: {adapter}");
    let (dev, q) = (&ctx.device, &ctx.queue);

    // The baker's ray-march (r32float, preferred sampling, h = 0.5) on every pose: the reference
    // the light fields are judged against.
    let ref_sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
    let ref_step = lfdrr::render::raymarch::STEP_DEFAULT_VOX;
    let rm_ref = GpuRaymarcher::new(dev, ref_sampling)?;
    let gv32 = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float)?;
    let reference = crate::cli::raymarch(&ctx, &rm_ref, &gv32, ref_step);
    let mut rm_refs = Vec::new();
    for (i, (_, p)) in poses.iter().enumerate() {
        rm_refs.push(reference.project(&geo, std::slice::from_ref(p))?);
        if i % 20 == 0 {
            eprintln!("  ray-march reference {}/{}", i + 1, poses.len());
        }
    }
    let refs = Refs {
        exact: exact_refs,
        raymarch: rm_refs,
    };

    // Ray-march variants, timed on the random poses.
    // (texel format, sampling, empty-space skipping): the hardware r32float path also without
    // skipping, side by side (the same sums bit for bit, the time it saves).
    let mut configs = vec![(TexelFormat::R32Float, Sampling::Manual, true)];
    if ctx.float32_filterable() {
        configs.push((TexelFormat::R32Float, Sampling::Hardware, false));
        configs.push((TexelFormat::R32Float, Sampling::Hardware, true));
    }
    configs.push((TexelFormat::R16Float, Sampling::Hardware, true));
    for (format, sampling, skipping) in configs {
        let t = Instant::now();
        let rm = GpuRaymarcher::new(dev, sampling)?;
        let pipe_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let gv = GpuVolume::upload_with(dev, q, &vol, format, skipping)?;
        dev.poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| anyhow::anyhow!("poll: {e}"))?;
        let upload_ms = t.elapsed().as_secs_f64() * 1e3;
        for &step in &steps {
            let projector = crate::cli::raymarch(&ctx, &rm, &gv, step);
            let m = measure(&projector, &geo, &poses[..n_random], &refs, false)?;
            let row = Row {
                method: format!(
                    "ray-march ({}, {} trilinear{})",
                    format.name(),
                    format!("{sampling:?}").to_lowercase(),
                    if skipping { "" } else { ", no skipping" }
                ),
                params: format!("h = {step} vox"),
                device: ctx.info.name.clone(),
                once: format!(
                    "device {device_ms:.0} ms, pipeline {pipe_ms:.0} ms, upload {upload_ms:.0} ms, \
                     occupied blocks {:.0}%",
                    gv.occupied_fraction * 100.0
                ),
                m,
            };
            eprintln!(
                "  {} {}: {:.1} ms, CC vs exact {:.6}",
                row.method, row.params, row.m.ms, row.m.vs_exact.cc
            );
            table.push(row);
        }
    }

    // Light fields: for each parameterization and budget, plan, bake in f32 (reused on a rerun),
    // quantize to f16/u16, upload, render every pose.
    if !budgets.is_empty() || !dpp_budgets.is_empty() {
        for (_, p) in &poses {
            space
                .check_pose(p)
                .map_err(|v| anyhow::anyhow!("bench pose outside the space: {v}"))?;
        }
        let baker = GpuBaker::<Slab2ppLayout>::new(dev, ref_sampling)?;
        let baker_dpp = GpuBaker::<DppLayout>::new(dev, ref_sampling)?;
        let renderers = Renderers::default();
        let ct32 = BakeCt::new(&vol, &gv32, &frame);
        std::fs::create_dir_all(&a.lf_dir)?;
        let stem = stem(&a.ct);
        let mut jobs: Vec<(Parameterization, u64)> = budgets
            .iter()
            .map(|b| (Parameterization::TwoPlane, *b))
            .collect();
        for &b in &dpp_budgets {
            jobs.push((Parameterization::Dpp, b));
            jobs.push((Parameterization::DppEqualArea, b));
        }
        for (param, budget) in jobs {
            let (kind, family) = (param.name(), param.label());
            let path = a
                .lf_dir
                .join(format!("{stem}-{kind}-{}MiB-f32.zarr", budget >> 20));
            let t = Instant::now();
            // One of the two kinds, as the rows need it: layout summary, f32 samples, and how
            // to write other sample types, upload and render.
            let planned = crate::cli::field::plan_layout(param, &space, &vol, &frame, budget, 2)?;
            let (params, stored_frac, (bake_s, values, disk32, field)) = match planned {
                PlannedLayout::TwoPlane(layout) => {
                    let c = layout.config();
                    let params = format!("budget {} MiB: {}", budget >> 20, summary_2pp(c));
                    let frac = layout.stored_samples() as f64 / layout.classic_samples() as f64;
                    let baked = bake_or_reuse(dev, q, &baker, &ct32, &layout, &path)?;
                    (params, Some(frac), baked)
                }
                PlannedLayout::Dpp(layout) => {
                    let config = layout.config();
                    let params = format!(
                        "budget {} MiB: dir {:.3} deg, pos {:.2} mm, patch ratio {:.3}",
                        budget >> 20,
                        config.dir_step_deg,
                        config.pos_step_mm,
                        layout.patch_area_ratio()
                    );
                    let baked = bake_or_reuse(dev, q, &baker_dpp, &ct32, &layout, &path)?;
                    (params, None, baked)
                }
            };
            let plan_bake_s = t.elapsed().as_secs_f64();
            // The scale a direct u16 bake would use.
            let scale = lfdrr::lightfield::bake::sample_scale(&vol, SampleType::U16);
            for t in [SampleType::F32, SampleType::F16, SampleType::U16] {
                let (data, sat) = SampleData::quantize(&values, t, scale);
                let disk = if t == SampleType::F32 {
                    disk32
                } else {
                    // The samples a direct bake of this type writes (it quantizes the same f32 values).
                    let p = a.lf_dir.join(format!(
                        "{stem}-{kind}-{}MiB-{}.zarr",
                        budget >> 20,
                        t.name()
                    ));
                    lfdrr::with_field!(&field, f => write_field(&p, f, &data))?;
                    AnyField::open(&p, None)?.bytes_on_disk()
                };
                let mut quantized =
                    Some(lfdrr::with_field!(&field, f => AnyField::from(f.with_samples(data)?)));
                // The same field, poses and references through each renderer, one after the
                // other.
                for (n, &on) in lf_devices.iter().enumerate() {
                    let tu = Instant::now();
                    let (choice, renderer, resident, setup, device) = match on {
                        RenderDevice::Gpu => (
                            DeviceChoice::Gpu,
                            "",
                            "device",
                            "upload",
                            ctx.info.name.clone(),
                        ),
                        RenderDevice::Cpu => (
                            DeviceChoice::Cpu,
                            ", CPU renderer",
                            "host",
                            "setup",
                            cpu_threads(),
                        ),
                    };
                    // Moved into the last session, cloned for the others.
                    let this = if n + 1 == lf_devices.len() {
                        quantized.take()
                    } else {
                        quantized.clone()
                    }
                    .expect("the quantized field until the last renderer");
                    let session =
                        FieldSession::of_checked_field(dev, q, this, None, &renderers, choice)?;
                    dev.poll(wgpu::PollType::wait_indefinitely())
                        .map_err(|e| anyhow::anyhow!("poll: {e}"))?;
                    let upload_ms = tu.elapsed().as_secs_f64() * 1e3;
                    let resident_bytes = match on {
                        RenderDevice::Gpu => session.device_bytes(),
                        RenderDevice::Cpu => session.host_bytes(),
                    };
                    let m = measure(&session.projector(dev, q), &geo, &poses, &refs, true)?;
                    let method = format!("{family} light field ({}{renderer})", t.name());
                    let cost = if bake_s.is_nan() {
                        format!(
                            "plan+load {plan_bake_s:.1} s (the field of an earlier run, reused)"
                        )
                    } else {
                        format!("plan+bake {bake_s:.0} s")
                    };
                    let held = format!(
                        "disk {:.0} MiB, {resident} {:.0} MiB{}",
                        disk as f64 / 1048576.0,
                        resident_bytes as f64 / 1048576.0,
                        stored_frac
                            .map(|f| format!(" ({:.0}% of a classic slab)", 100.0 * f))
                            .unwrap_or_default(),
                    );
                    let saturated = if sat > 0 {
                        format!(", {sat} u16 saturated")
                    } else {
                        String::new()
                    };
                    let once = format!("{cost}, {held}, {setup} {upload_ms:.0} ms{saturated}");
                    let row = Row {
                        method,
                        params: params.clone(),
                        device,
                        once,
                        m,
                    };
                    eprintln!(
                        "  {} {}: {:.2} ms, CC vs ray-march {:.6} (worst: {})",
                        row.method,
                        row.params,
                        row.m.ms,
                        row.m.vs_rm.map(|v| v.cc).unwrap_or(0.0),
                        row.m.worst_group
                    );
                    table.push(row);
                }
            }
        }
    }

    let poly = match &poly_beam {
        None => Vec::new(),
        Some(beam) => super::bench_poly::PolyBench {
            ctx: &ctx,
            vol: &vol,
            geo: &geo,
            frame: &frame,
            space: &space,
            poses: &poses[..n_random],
            beam: beam.clone(),
            budget: a.poly_budget,
            lf_dir: &a.lf_dir,
            stem: &stem(&a.ct),
            devices: &lf_devices,
            sampling: ref_sampling,
        }
        .rows()?,
    };

    // Report.
    let mut md = String::new();
    writeln!(md, "# lfdrr bench: speed against error\n")?;
    writeln!(md, "{}.\n", super::written_by())?;
    writeln!(
        md,
        "- CT: `{}` ({:?} voxels, {:?} mm), loaded in {load_s:.2} s",
        a.ct.display(),
        vol.dims,
        vol.spacing_mm
    )?;
    writeln!(
        md,
        "- geometry: SAD {} mm, SID {} mm, {}x{} pixels; projection space `{}` (fd {:?} mm, pd {:?} mm, tau {} deg)",
        geo.sad_mm, geo.sid_mm, cols, rows, a.space, space.field_mm, space.pd_max_mm, space.tau_deg
    )?;
    writeln!(
        md,
        "- poses: {} random valid poses{}",
        a.random_poses,
        if a.protocol {
            " + the thesis protocol (Table 6.3) scaled into the space: 40 rotations about x and 40 about y over [-tau, tau], 30 translations along z_b over [-pd_z, pd_z]"
        } else {
            ""
        }
    )?;
    writeln!(md, "- machine: {machine}")?;
    writeln!(md, "- GPU adapter: {adapter}")?;
    writeln!(
        md,
        "- light-field renderers: the WGSL renderer on that adapter (device column: the adapter) and the \
         native CPU renderer (`CPU renderer` rows: rayon over rows, bitwise the WGSL renderer's CPU twin), \
         the same field and poses side by side; `lfdrr render --lf --device auto` picks the {} renderer here",
        DeviceChoice::Auto.resolve(ctx.info.device_type).name()
    )?;
    writeln!(
        md,
        "- ms: median wall time per {cols}x{rows} DRR, one pose per submission, submit to readback, after one warm-up \
         render; batch: all poses in one submission, per DRR. Ray-march variants run on the random poses, \
         light fields and exact on all. Errors in water-equivalent mm: CC (worst pose), rel L2 (mean), \
         max |d| (worst pixel), vs the exact renderer and vs the ray-march that bakes the light fields \
         (r32float, {ref_sampling:?} trilinear, h = {ref_step})\n"
    )?;
    writeln!(
        md,
        "| method | parameters | device | ms / DRR | batch ms / DRR | speed-up vs exact | one-time costs | CC vs ray-march | CC vs exact | rel L2 vs exact | max abs vs exact (mm) | worst pose group |"
    )?;
    writeln!(
        md,
        "|---|---|---|---:|---:|---:|---|---:|---:|---:|---:|---|"
    )?;
    let exact_med = table[0].m.ms;
    let mut csv =
        String::from("method,params,device,ms,cc_vs_exact,rel_l2_vs_exact,cc_vs_raymarch\n");
    for r in &table {
        let m = &r.m;
        writeln!(
            md,
            "| {} | {} | {} | {:.2} | {} | {:.1}x | {} | {} | {:.6} | {:.2e} | {:.3} | {} |",
            r.method,
            r.params,
            r.device,
            m.ms,
            m.batch_ms
                .map(|b| format!("{b:.2}"))
                .unwrap_or_else(|| "-".into()),
            exact_med / m.ms,
            r.once,
            m.vs_rm
                .map(|v| format!("{:.6}", v.cc))
                .unwrap_or_else(|| "-".into()),
            m.vs_exact.cc,
            m.vs_exact.rel_l2,
            m.vs_exact.max_abs,
            m.worst_group
        )?;
        writeln!(
            csv,
            "\"{}\",\"{}\",\"{}\",{},{},{},{}",
            r.method,
            r.params,
            r.device,
            m.ms,
            m.vs_exact.cc,
            m.vs_exact.rel_l2,
            m.vs_rm.map(|v| v.cc.to_string()).unwrap_or_default()
        )?;
    }
    if let Some(beam) = &poly_beam {
        super::bench_poly::write_table(&mut md, &poly, beam, n_random)?;
    }
    crate::cli::write_report(&a.out, &md, &a.csv, &csv)?;
    eprintln!("wrote {} and {}", a.out.display(), a.csv.display());
    Ok(())
}
