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
use lfdrr::geometry::Pose;
use lfdrr::geometry::{BeamGeometry, Frame};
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
use lfdrr::volume::Volume;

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
        vs_rm: Some(Agreement::summarize(&vs_rm)),
        vs_exact: Agreement::summarize(&vs_ex),
        worst_group: worst.1.to_string(),
    })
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

/// What the flags ask to measure, read before any long work.
struct Wanted {
    steps: Vec<f32>,
    budgets: Vec<u64>,
    dpp_budgets: Vec<u64>,
    lf_devices: Vec<RenderDevice>,
    poly_beam: Option<lfdrr::physics::Beam>,
}

impl Wanted {
    fn of(a: &BenchArgs) -> Result<Self> {
        let steps = crate::cli::list(&a.steps, str::parse::<f32>)
            .map_err(|_| anyhow::anyhow!("--steps `{}`: comma-separated numbers", a.steps))?;
        anyhow::ensure!(steps.iter().all(|s| *s > 0.0), "--steps must be > 0");
        let poly_beam = match a.poly_spectrum.trim() {
            "" => None,
            name => Some(lfdrr::physics::Beam::new(
                lfdrr::physics::MU_WATER_DEFAULT,
                None,
                Some(lfdrr::physics::Spectrum::parse(name)?),
                None,
            )?),
        };
        let lf_devices = (a.lf_devices.split(','))
            .filter(|s| !s.trim().is_empty())
            .map(|s| match s.trim() {
                "gpu" => Ok(RenderDevice::Gpu),
                "cpu" => Ok(RenderDevice::Cpu),
                other => Err(anyhow::anyhow!("--lf-devices `{other}`: gpu or cpu")),
            })
            .collect::<Result<_>>()?;
        Ok(Wanted {
            steps,
            budgets: budget_list(&a.lf_budgets)?,
            dpp_budgets: budget_list(&a.dpp_budgets)?,
            lf_devices,
            poly_beam,
        })
    }
}

/// The bench's CT, geometry, poses and device, shared by every stage.
struct Bench<'a> {
    a: &'a BenchArgs,
    vol: Volume,
    load_s: f64,
    geo: BeamGeometry,
    frame: Frame,
    space: ProjectionSpace,
    /// The random poses first (the ray-march variants use those), then the protocol.
    poses: Vec<(&'static str, Pose)>,
    n_random: usize,
    machine: String,
    ctx: lfdrr::gpu::GpuContext,
    device_ms: f64,
    /// The baker's ray-march sampling (r32float): the reference's and the bakes'.
    ref_sampling: Sampling,
    /// The light-field render pipelines, built once for every session.
    renderers: Renderers,
}

impl<'a> Bench<'a> {
    fn new(a: &'a BenchArgs) -> Result<Self> {
        let space = ProjectionSpace::load(&a.space)?;
        let t = Instant::now();
        let vol = lfdrr::volume::load(&a.ct)?;
        let load_s = t.elapsed().as_secs_f64();
        let geo = a.geometry.build_with(vol.center_mm(), 0.0, space.d_si_mm)?;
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
        let machine = crate::cli::machine_line();
        eprintln!(
            "bench: {} ({:?}) loaded in {load_s:.2} s; {} poses; {machine}",
            a.ct.display(),
            vol.dims,
            poses.len()
        );
        let t = Instant::now();
        let ctx = crate::cli::gpu()?;
        let device_ms = t.elapsed().as_secs_f64() * 1e3;
        eprintln!("  adapter: {}", ctx.adapter_line());
        let ref_sampling = GpuRaymarcher::preferred_sampling(&ctx.device, TexelFormat::R32Float);
        Ok(Bench {
            a,
            frame: Frame::of(&geo),
            vol,
            load_s,
            geo,
            space,
            poses,
            n_random,
            machine,
            ctx,
            device_ms,
            ref_sampling,
            renderers: Renderers::default(),
        })
    }

    /// The exact renderer's image of every pose, and its row.
    fn exact(&self) -> Result<(Vec<Vec<f32>>, Row)> {
        let t = Instant::now();
        let exact = ExactRenderer::new(&self.vol);
        let exact_prep = t.elapsed().as_secs_f64();
        let (mut images, mut ms) = (Vec::new(), Vec::new());
        for (i, (_, p)) in self.poses.iter().enumerate() {
            let t = Instant::now();
            images.push(exact.project(&self.geo, std::slice::from_ref(p))?);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            if i % 20 == 0 {
                eprintln!("  exact {}/{}: {:.0} ms", i + 1, self.poses.len(), ms[i]);
            }
        }
        let row = Row {
            method: exact.name(),
            params: "-".into(),
            device: cpu_threads(),
            once: format!(
                "load {:.1} s, density {:.0} ms",
                self.load_s,
                exact_prep * 1e3
            ),
            m: Measured {
                ms: median(&ms),
                batch_ms: None,
                vs_rm: None,
                vs_exact: Agreement {
                    cc: 1.0,
                    rel_l2: 0.0,
                    max_abs: 0.0,
                },
                worst_group: "-".into(),
            },
        };
        Ok((images, row))
    }

    /// The baker's ray-march (r32float, its sampling, h = 0.5) of every pose: the reference
    /// the light fields are judged against.
    fn raymarch_reference(&self, gv32: &GpuVolume) -> Result<Vec<Vec<f32>>> {
        let step = lfdrr::render::raymarch::STEP_DEFAULT_VOX;
        let rm = GpuRaymarcher::new(&self.ctx.device, self.ref_sampling)?;
        let reference = crate::cli::raymarch(&self.ctx, &rm, gv32, step);
        let mut images = Vec::new();
        for (i, (_, p)) in self.poses.iter().enumerate() {
            images.push(reference.project(&self.geo, std::slice::from_ref(p))?);
            if i % 20 == 0 {
                eprintln!("  ray-march reference {}/{}", i + 1, self.poses.len());
            }
        }
        Ok(images)
    }

    /// The ray-march variants on the random poses: (texel format, sampling, empty-space
    /// skipping), the hardware r32float path also without skipping, side by side (the same
    /// sums bit for bit, the time it saves).
    fn raymarch_rows(&self, steps: &[f32], refs: &Refs) -> Result<Vec<Row>> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let mut configs = vec![(TexelFormat::R32Float, Sampling::Manual, true)];
        if self.ctx.float32_filterable() {
            configs.push((TexelFormat::R32Float, Sampling::Hardware, false));
            configs.push((TexelFormat::R32Float, Sampling::Hardware, true));
        }
        configs.push((TexelFormat::R16Float, Sampling::Hardware, true));
        let mut rows = Vec::new();
        for (format, sampling, skipping) in configs {
            let t = Instant::now();
            let rm = GpuRaymarcher::new(dev, sampling)?;
            let pipe_ms = t.elapsed().as_secs_f64() * 1e3;
            let t = Instant::now();
            let gv = GpuVolume::upload_with(dev, q, &self.vol, format, skipping)?;
            dev.poll(wgpu::PollType::wait_indefinitely())
                .map_err(|e| anyhow::anyhow!("poll: {e}"))?;
            let upload_ms = t.elapsed().as_secs_f64() * 1e3;
            for &step in steps {
                let projector = crate::cli::raymarch(&self.ctx, &rm, &gv, step);
                let random = &self.poses[..self.n_random];
                let m = measure(&projector, &self.geo, random, refs, false)?;
                let row = Row {
                    method: format!(
                        "ray-march ({}, {} trilinear{})",
                        format.name(),
                        format!("{sampling:?}").to_lowercase(),
                        if skipping { "" } else { ", no skipping" }
                    ),
                    params: format!("h = {step} vox"),
                    device: self.ctx.info.name.clone(),
                    once: format!(
                        "device {:.0} ms, pipeline {pipe_ms:.0} ms, upload {upload_ms:.0} ms, \
                         occupied blocks {:.0}%",
                        self.device_ms,
                        gv.occupied_fraction * 100.0
                    ),
                    m,
                };
                eprintln!(
                    "  {} {}: {:.1} ms, CC vs exact {:.6}",
                    row.method, row.params, row.m.ms, row.m.vs_exact.cc
                );
                rows.push(row);
            }
        }
        Ok(rows)
    }

    /// Light fields: for each parameterization and budget, plan, bake in f32 (reused on a
    /// rerun), quantize to f16/u16, and render every pose on each renderer.
    fn field_rows(&self, want: &Wanted, refs: &Refs, gv32: &GpuVolume) -> Result<Vec<Row>> {
        if want.budgets.is_empty() && want.dpp_budgets.is_empty() {
            return Ok(Vec::new());
        }
        for (_, p) in &self.poses {
            (self.space.check_pose(p))
                .map_err(|v| anyhow::anyhow!("bench pose outside the space: {v}"))?;
        }
        std::fs::create_dir_all(&self.a.lf_dir)?;
        let mut jobs: Vec<(Parameterization, u64)> = (want.budgets.iter())
            .map(|b| (Parameterization::TwoPlane, *b))
            .collect();
        for &b in &want.dpp_budgets {
            jobs.push((Parameterization::Dpp, b));
            jobs.push((Parameterization::DppEqualArea, b));
        }
        let ct32 = BakeCt::new(&self.vol, gv32, &self.frame);
        let dev = &self.ctx.device;
        let bakers = (
            GpuBaker::<Slab2ppLayout>::new(dev, self.ref_sampling)?,
            GpuBaker::<DppLayout>::new(dev, self.ref_sampling)?,
        );
        let mut rows = Vec::new();
        for (param, budget) in jobs {
            rows.extend(self.job_rows(param, budget, &ct32, &bakers, want, refs)?);
        }
        Ok(rows)
    }

    /// The planned layout's f32 field at `path`, baked or reused, with its description and
    /// (2PP) its share of a classic slab's samples.
    #[allow(clippy::type_complexity)]
    fn bake_planned(
        &self,
        planned: PlannedLayout,
        budget: u64,
        ct32: &BakeCt,
        (baker, baker_dpp): (&GpuBaker<Slab2ppLayout>, &GpuBaker<DppLayout>),
        path: &std::path::Path,
    ) -> Result<(String, Option<f64>, (f64, Vec<f32>, u64, AnyField))> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        Ok(match planned {
            PlannedLayout::TwoPlane(layout) => {
                let params = format!(
                    "budget {} MiB: {}",
                    budget >> 20,
                    summary_2pp(layout.config())
                );
                let frac = layout.stored_samples() as f64 / layout.classic_samples() as f64;
                let baked = bake_or_reuse(dev, q, baker, ct32, &layout, path)?;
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
                let baked = bake_or_reuse(dev, q, baker_dpp, ct32, &layout, path)?;
                (params, None, baked)
            }
        })
    }

    /// The rows of one parameterization and budget: its f32 field, baked or reused, then as
    /// each sample type on each renderer.
    fn job_rows(
        &self,
        param: Parameterization,
        budget: u64,
        ct32: &BakeCt,
        (baker, baker_dpp): &(GpuBaker<Slab2ppLayout>, GpuBaker<DppLayout>),
        want: &Wanted,
        refs: &Refs,
    ) -> Result<Vec<Row>> {
        let (a, vol) = (self.a, &self.vol);
        let (kind, stem) = (param.name(), stem(&a.ct));
        let path = a
            .lf_dir
            .join(format!("{stem}-{kind}-{}MiB-f32.zarr", budget >> 20));
        let t = Instant::now();
        let planned =
            crate::cli::field::plan_layout(param, &self.space, vol, &self.frame, budget, 2)?;
        let (params, stored_frac, (bake_s, values, disk32, field)) =
            self.bake_planned(planned, budget, ct32, (baker, baker_dpp), &path)?;
        let cost = if bake_s.is_nan() {
            let plan_load_s = t.elapsed().as_secs_f64();
            format!("plan+load {plan_load_s:.1} s (the field of an earlier run, reused)")
        } else {
            format!("plan+bake {bake_s:.0} s")
        };
        // The scale a direct u16 bake would use.
        let scale = lfdrr::lightfield::bake::sample_scale(vol, SampleType::U16);
        let mut rows = Vec::new();
        for t in [SampleType::F32, SampleType::F16, SampleType::U16] {
            let (data, sat) = SampleData::quantize(&values, t, scale);
            let disk = if t == SampleType::F32 {
                disk32
            } else {
                // The samples a direct bake of this type writes (it quantizes the same f32 values).
                let p = (a.lf_dir).join(format!(
                    "{stem}-{kind}-{}MiB-{}.zarr",
                    budget >> 20,
                    t.name()
                ));
                lfdrr::with_field!(&field, f => write_field(&p, f, &data))?;
                AnyField::open(&p, None)?.bytes_on_disk()
            };
            let mut quantized =
                Some(lfdrr::with_field!(&field, f => AnyField::from(f.with_samples(data)?)));
            let held = |resident: &str, bytes: u64| {
                format!(
                    "disk {:.0} MiB, {resident} {:.0} MiB{}",
                    disk as f64 / 1048576.0,
                    bytes as f64 / 1048576.0,
                    stored_frac
                        .map(|f| format!(" ({:.0}% of a classic slab)", 100.0 * f))
                        .unwrap_or_default(),
                )
            };
            let saturated = match sat {
                0 => String::new(),
                n => format!(", {n} u16 saturated"),
            };
            let label = format!("{} light field ({}", param.label(), t.name());
            let devices = &want.lf_devices;
            for (n, &on) in devices.iter().enumerate() {
                // Moved into the last session, cloned for the others.
                let this = match n + 1 == devices.len() {
                    true => quantized.take(),
                    false => quantized.clone(),
                };
                let this = this.expect("the quantized field until the last renderer");
                let row = self.session_row(on, this, refs, &label, &held)?;
                let once = format!("{cost}, {}{saturated}", row.once);
                rows.push(Row {
                    params: params.clone(),
                    once,
                    ..row
                });
            }
        }
        Ok(rows)
    }

    /// One field (`label`: its family and sample type) rendered on `on`, timed over every pose.
    fn session_row(
        &self,
        on: RenderDevice,
        field: AnyField,
        refs: &Refs,
        label: &str,
        held: &dyn Fn(&str, u64) -> String,
    ) -> Result<Row> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let tu = Instant::now();
        let (choice, renderer, resident, setup, device) = match on {
            RenderDevice::Gpu => (
                DeviceChoice::Gpu,
                "",
                "device",
                "upload",
                self.ctx.info.name.clone(),
            ),
            RenderDevice::Cpu => (
                DeviceChoice::Cpu,
                ", CPU renderer",
                "host",
                "setup",
                cpu_threads(),
            ),
        };
        let renderers = &self.renderers;
        let session = FieldSession::of_checked_field(dev, q, field, None, renderers, choice)?;
        dev.poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| anyhow::anyhow!("poll: {e}"))?;
        let upload_ms = tu.elapsed().as_secs_f64() * 1e3;
        let resident_bytes = match on {
            RenderDevice::Gpu => session.device_bytes(),
            RenderDevice::Cpu => session.host_bytes(),
        };
        let m = measure(
            &session.projector(dev, q),
            &self.geo,
            &self.poses,
            refs,
            true,
        )?;
        let row = Row {
            method: format!("{label}{renderer})"),
            params: String::new(),
            device,
            once: format!(
                "{}, {setup} {upload_ms:.0} ms",
                held(resident, resident_bytes)
            ),
            m,
        };
        eprintln!(
            "  {}: {:.2} ms, CC vs ray-march {:.6} (worst: {})",
            row.method,
            row.m.ms,
            row.m.vs_rm.map(|v| v.cc).unwrap_or(0.0),
            row.m.worst_group
        );
        Ok(row)
    }

    /// The polychromatic rows ([`super::bench_poly`]), on the random poses.
    fn poly_rows(&self, want: &Wanted) -> Result<Vec<super::bench_poly::PolyRow>> {
        let Some(beam) = &want.poly_beam else {
            return Ok(Vec::new());
        };
        super::bench_poly::PolyBench {
            ctx: &self.ctx,
            vol: &self.vol,
            geo: &self.geo,
            frame: &self.frame,
            space: &self.space,
            poses: &self.poses[..self.n_random],
            beam: beam.clone(),
            budget: self.a.poly_budget,
            lf_dir: &self.a.lf_dir,
            stem: &stem(&self.a.ct),
            devices: &want.lf_devices,
            sampling: self.ref_sampling,
        }
        .rows()
    }
}

pub fn run(a: BenchArgs) -> Result<()> {
    // Refused before the long work when they do not read.
    let want = Wanted::of(&a)?;
    let bench = Bench::new(&a)?;
    let (exact_refs, exact_row) = bench.exact()?;
    let (dev, q) = (&bench.ctx.device, &bench.ctx.queue);
    let gv32 = GpuVolume::upload(dev, q, &bench.vol, TexelFormat::R32Float)?;
    let refs = Refs {
        exact: exact_refs,
        raymarch: bench.raymarch_reference(&gv32)?,
    };
    let mut table = vec![exact_row];
    table.extend(bench.raymarch_rows(&want.steps, &refs)?);
    table.extend(bench.field_rows(&want, &refs, &gv32)?);
    let poly = bench.poly_rows(&want)?;
    let (md, csv) = bench.report(&table)?;
    let mut md = md;
    if let Some(beam) = &want.poly_beam {
        super::bench_poly::write_table(&mut md, &poly, beam, bench.n_random)?;
    }
    crate::cli::write_report(&a.out, &md, &a.csv, &csv)?;
    eprintln!("wrote {} and {}", a.out.display(), a.csv.display());
    Ok(())
}

impl Bench<'_> {
    /// The report's Markdown (machine and adapter named) and the CSV of the same rows.
    fn report(&self, table: &[Row]) -> Result<(String, String)> {
        let (a, vol, geo, space) = (self.a, &self.vol, &self.geo, &self.space);
        let (cols, rows) = (geo.detector.cols, geo.detector.rows);
        let (load_s, machine, ref_sampling) = (self.load_s, &self.machine, self.ref_sampling);
        let ref_step = lfdrr::render::raymarch::STEP_DEFAULT_VOX;
        let adapter = self.ctx.adapter_line();
        let ctx = &self.ctx;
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
        for r in table {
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

        Ok((md, csv))
    }
}
