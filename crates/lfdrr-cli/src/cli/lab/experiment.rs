//! `lfdrr experiment view-dependence` (thesis §6.3, left open there): how much a light field's
//! DRR of one patient pose depends on where the light-field frame sits relative to the patient.
//!
//! Several light fields of the same CT are baked, each in its own frame (the isocenter shifted
//! by a few mm, the gantry rotated by a few degrees), for the 2PP, the DPP and the equal-area
//! DPP at the same byte budget (each planned once, in the first frame, and used unchanged in
//! every frame). One patient pose is rendered from each: in frame k the render pose is the
//! patient pose expressed in that frame, so every field is asked for the very same rays in the
//! CT (checked to 1e-6 mm). Any difference between the DRRs is view dependence of the
//! parameterization. Reported per parameterization, against the ray-march that baked the
//! fields: the spread (per-pixel standard deviation across frames, RMS over pixels), the bias
//! (the frames' mean minus the ray-march) and each frame's error.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use glam::{DMat4, DVec3};

use crate::cli::field::{parse_bytes, plan_layout};
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::Frame;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::field::AnyField;
use lfdrr::lightfield::layout::{DppLayout, Layout, Slab2ppLayout};
use lfdrr::lightfield::parameterization::{Parameterization, PlannedLayout};
use lfdrr::lightfield::plan::{ct_z_range_beam, eps1_stats};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::FieldSession;
use lfdrr::metrics::{compare, Agreement};
use lfdrr::render::projector::Projector;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::volume::Volume;

#[derive(Args)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    which: Experiment,
}

#[derive(Subcommand)]
enum Experiment {
    /// Spread of one pose's DRR across light fields baked in different frames (2PP, DPP,
    /// DPP-equal-area at the same byte budget); writes a Markdown table and a CSV.
    ViewDependence(Box<ViewDependenceArgs>),
    /// Registration with light-field DRRs against the ray-marches by the standard protocol:
    /// success rates, capture range, paired mTRE differences, time per DRR and per
    /// registration, similarity landscapes; writes a Markdown report and CSVs.
    Registration(Box<super::experiment_registration::RegistrationArgs>),
}

#[derive(Args)]
pub struct ViewDependenceArgs {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    #[arg(long)]
    ct: PathBuf,
    /// Average the CT's water-equivalent density over N x N voxel blocks in-plane first (1: the
    /// CT as it is); keeps the bakes short on a small machine.
    #[arg(long, default_value_t = 4)]
    downsample: usize,
    /// Projection space of every field (see `lfdrr space`).
    #[arg(long, default_value = "reference")]
    space: String,
    /// Sample budgets, comma separated: every parameterization is baked at each (the planners
    /// fill it).
    #[arg(long, default_value = "4MiB,16MiB")]
    budgets: String,
    /// Sample type (f32, f16, u16); the budget counts its bytes.
    #[arg(long, default_value = "f32")]
    sample: String,
    /// Detector pixels (square), covering the space's field at the isocenter.
    #[arg(long, default_value_t = 128)]
    pixels: u32,
    /// The patient pose rx,ry,rz,tx,ty,tz (deg, mm) in the first frame.
    #[arg(long, default_value = "1,-1,0.5,4,-3,5", allow_hyphen_values = true)]
    pose: String,
    /// Isocenter shift of the other frames, mm (both ways along each LPS axis, and diagonally).
    #[arg(long, default_value_t = 3.0)]
    shift_mm: f64,
    /// Gantry rotation of the other frames, degrees (once and twice, both senses).
    #[arg(long, default_value_t = 3.0)]
    rotate_deg: f64,
    /// Ray-march step of the bakes and of the reference, voxels.
    #[arg(long, default_value_t = lfdrr::render::raymarch::STEP_DEFAULT_VOX)]
    step: f32,
    /// Where the fields are baked (kept and reused on a rerun with the same arguments).
    #[arg(long, default_value = "target/view-dependence")]
    work_dir: PathBuf,
    /// Markdown report.
    #[arg(long, default_value = "docs/results/view-dependence.md")]
    out: PathBuf,
    /// CSV of the same numbers (for tools/plot_view_dependence.py).
    #[arg(long, default_value = "docs/results/view-dependence.csv")]
    csv: PathBuf,
}

pub fn run(a: ExperimentArgs) -> Result<()> {
    match a.which {
        Experiment::ViewDependence(v) => view_dependence(*v),
        Experiment::Registration(r) => super::experiment_registration::run(*r),
    }
}

/// `vol` with its density averaged over `n x n` in-plane voxel blocks (written back as the HU
/// whose water-equivalent density is the average, so the result is calibrated `Water`); the
/// block centres keep the geometry exact.
pub(super) fn downsample(vol: &Volume, n: usize) -> Result<Volume> {
    if n <= 1 {
        return Ok(vol.clone());
    }
    let [nx, ny, nz] = vol.dims;
    let dims = [nx / n, ny / n, nz];
    anyhow::ensure!(
        dims[0] > 0 && dims[1] > 0,
        "--downsample {n}: the CT has only {nx}x{ny} voxels in-plane"
    );
    let mut hu = vec![0.0f32; dims[0] * dims[1] * nz];
    for k in 0..nz {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let mut acc = 0.0f64;
                for dj in 0..n {
                    for di in 0..n {
                        acc += vol.density(vol.at(i * n + di, j * n + dj, k)) as f64;
                    }
                }
                let d = acc / (n * n) as f64;
                hu[i + dims[0] * (j + dims[1] * k)] = ((d - 1.0) * 1000.0) as f32;
            }
        }
    }
    let half = (n as f64 - 1.0) * 0.5;
    let m = vol.world_from_voxel;
    let world_from_voxel = DMat4::from_cols(
        m.x_axis * n as f64,
        m.y_axis * n as f64,
        m.z_axis,
        m.transform_point3(DVec3::new(half, half, 0.0)).extend(1.0),
    );
    let out = Volume {
        dims,
        spacing_mm: [
            vol.spacing_mm[0] * n as f64,
            vol.spacing_mm[1] * n as f64,
            vol.spacing_mm[2],
        ],
        world_from_voxel,
        hu,
        source: vol.source.clone(),
        calibration: lfdrr::physics::HuCalibration::Water,
        bone_fraction: Default::default(),
    };
    out.validate()?;
    Ok(out)
}

/// One light-field frame: offsets from the first.
#[derive(Clone, Copy, Debug)]
struct FrameOffset {
    iso_mm: DVec3,
    gantry_deg: f64,
}

/// The frames: the first; the isocenter shifted by `shift` both ways along each LPS axis; the
/// gantry rotated by `rot` and `2 rot` both ways; two combinations of both.
fn frame_offsets(shift: f64, rot: f64) -> Vec<FrameOffset> {
    let f = |x: f64, y: f64, z: f64, g: f64| FrameOffset {
        iso_mm: DVec3::new(x, y, z),
        gantry_deg: g,
    };
    let d = shift / 3f64.sqrt();
    let mut out = vec![f(0.0, 0.0, 0.0, 0.0)];
    for s in [shift, -shift] {
        out.extend([
            f(s, 0.0, 0.0, 0.0),
            f(0.0, s, 0.0, 0.0),
            f(0.0, 0.0, s, 0.0),
        ]);
    }
    for g in [rot, -rot, 2.0 * rot, -2.0 * rot] {
        out.push(f(0.0, 0.0, 0.0, g));
    }
    out.push(f(d, -d, d, 0.5 * rot));
    out.push(f(-d, d, d, -1.5 * rot));
    out
}

/// A pose with its components rounded to 1e-3 (deg, mm) for tables.
fn pose_text(p: &Pose) -> String {
    p.rotation_deg
        .iter()
        .chain(&p.translation_mm)
        .map(|v| format!("{:.3}", v + 0.0))
        .collect::<Vec<_>>()
        .join(",")
}

/// What one parameterization's fields gave.
struct Outcome {
    name: &'static str,
    budget: u64,
    config: String,
    samples: u64,
    bytes: u64,
    eps1_dev_mm: f64,
    /// Over the frames: the worst CC, the mean rel L2.
    all: Agreement,
    per_frame: Vec<Agreement>,
    spread_mm: f64,
    spread_rel: f64,
    max_std_mm: f64,
    bias_rel: f64,
    bake_s: f64,
    /// Per-pixel standard deviation across frames, mm.
    std_map: Vec<f32>,
}

impl Outcome {
    /// How much the error level itself changes with the frame: the standard deviation of the
    /// frames' rel L2 over their mean (orientation bias shows here).
    fn level_variation(&self) -> f64 {
        let m = self.all.rel_l2;
        let var = self
            .per_frame
            .iter()
            .map(|g| (g.rel_l2 - m).powi(2))
            .sum::<f64>()
            / self.per_frame.len() as f64;
        var.sqrt() / m
    }
}

/// Spread across frames and bias of the frames' mean, both RMS over pixels (mm), the largest
/// per-pixel standard deviation, and the map of it.
fn spread_of(images: &[Vec<f32>], truth: &[f32]) -> (f64, f64, f64, Vec<f32>) {
    let n = images.len() as f64;
    let (mut var_sum, mut bias_sum, mut max_std) = (0.0f64, 0.0f64, 0.0f64);
    let mut map = Vec::with_capacity(truth.len());
    for (p, &t) in truth.iter().enumerate() {
        let mean = images.iter().map(|im| im[p] as f64).sum::<f64>() / n;
        let var = images
            .iter()
            .map(|im| (im[p] as f64 - mean).powi(2))
            .sum::<f64>()
            / n;
        var_sum += var;
        bias_sum += (mean - t as f64).powi(2);
        max_std = max_std.max(var.sqrt());
        map.push(var.sqrt() as f32);
    }
    let px = truth.len() as f64;
    ((var_sum / px).sqrt(), (bias_sum / px).sqrt(), max_std, map)
}

fn view_dependence(a: ViewDependenceArgs) -> Result<()> {
    let space = ProjectionSpace::load(&a.space)?;
    let sample_type = crate::cli::field::sample_type(&a.sample)?;
    let budgets: Vec<u64> = a
        .budgets
        .split(',')
        .map(parse_bytes)
        .collect::<lfdrr::Result<_>>()
        .context("--budgets")?;
    let pose0: Pose = a.pose.parse().map_err(|e| anyhow::anyhow!("--pose {e}"))?;
    space
        .check_pose(&pose0)
        .map_err(|v| anyhow::anyhow!("--pose: {v}"))?;
    let t_all = Instant::now();
    let vol = downsample(&lfdrr::volume::load(&a.ct)?, a.downsample)?;
    eprintln!(
        "view dependence: {} at {:?} voxels of {:?} mm",
        a.ct.display(),
        vol.dims,
        vol.spacing_mm
    );

    // The first frame's geometry and the offsets of the others.
    let mut geo0 = BeamGeometry::reference(vol.center_mm());
    geo0.sad_mm = space.d_si_mm;
    geo0.detector =
        Detector::from_field(a.pixels, a.pixels, space.field_mm, geo0.sad_mm, geo0.sid_mm)?;
    let offsets = frame_offsets(a.shift_mm, a.rotate_deg);
    let frames = frames_of(&geo0, &pose0, &offsets, &space)?;

    let ctx = crate::cli::gpu()?;
    let adapter = ctx.adapter_line();
    eprintln!("  adapter: {adapter}");
    let (dev, q) = (&ctx.device, &ctx.queue);
    let sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float)?;
    let rm = GpuRaymarcher::new(dev, sampling)?;
    let (cols, rows) = (geo0.detector.cols, geo0.detector.rows);
    let truth = crate::cli::raymarch(&ctx, &rm, &gv, a.step).project(&geo0, &[pose0])?;
    let baker2 = GpuBaker::<Slab2ppLayout>::new(dev, sampling)?;
    let baker_dpp = GpuBaker::<DppLayout>::new(dev, sampling)?;
    let renderers = Renderers::default();
    std::fs::create_dir_all(&a.work_dir)
        .with_context(|| format!("creating {}", a.work_dir.display()))?;
    let frame0 = Frame::of(&geo0);
    let z_range = ct_z_range_beam(&vol, &frame0.ct_from_beam());
    let sample_bytes = sample_type.bytes() as u64;
    let opts = BakeOptions {
        sample_type,
        step_vox: a.step,
        mode: lfdrr::lightfield::store::StoreMode::Overwrite,
        progress: crate::cli::progress_bar(),
        ..Default::default()
    };

    let run = FrameRun {
        a: &a,
        dev,
        q,
        gv: &gv,
        vol: &vol,
        space: &space,
        z_range,
        opts: &opts,
        frames: &frames,
        truth: &truth,
        renderers: &renderers,
    };
    let mut outcomes = Vec::new();
    for (budget, param) in budgets
        .iter()
        .flat_map(|b| Parameterization::ALL.map(move |p| (*b, p)))
    {
        // Planned once, in the first frame; the same layout serves every frame.
        let layout = plan_layout(param, &space, &vol, &frame0, budget, sample_bytes)?;
        let summary = layout.summary();
        outcomes.push(match layout {
            PlannedLayout::TwoPlane(l) => {
                run.outcome(param, budget, summary, &baker2, *l.config())?
            }
            PlannedLayout::Dpp(l) => {
                run.outcome(param, budget, summary, &baker_dpp, *l.config())?
            }
        });
    }
    write_std_maps(&a.work_dir, &truth, &outcomes, [rows, cols])?;
    run.write_report(&geo0, &pose0, &offsets, &outcomes, &adapter)?;
    eprintln!(
        "wrote {} and {} in {:.0} s",
        a.out.display(),
        a.csv.display(),
        t_all.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Each offset's frame (the first frame's geometry moved by it) and the render pose that sees
/// `pose0` of the first frame there: the same rays in the CT (checked to 1e-6 mm), inside the
/// space.
fn frames_of(
    geo0: &BeamGeometry,
    pose0: &Pose,
    offsets: &[FrameOffset],
    space: &ProjectionSpace,
) -> Result<Vec<(BeamGeometry, Pose)>> {
    let mut frames = Vec::new();
    for off in offsets {
        let mut geo = *geo0;
        geo.isocenter_mm += off.iso_mm;
        geo.gantry_deg += off.gantry_deg;
        let pose = pose0.in_other_frame(geo0, &geo);
        let d = geo.ray_fan(&pose).max_distance_mm(&geo0.ray_fan(pose0));
        anyhow::ensure!(
            d < 1e-6,
            "frame {off:?}: the render pose {pose} misses the rays by {d} mm"
        );
        space.check_pose(&pose).map_err(|v| {
            anyhow::anyhow!("frame {off:?}: render pose outside the space ({v}): smaller offsets")
        })?;
        frames.push((geo, pose));
    }
    Ok(frames)
}

/// The reference DRR and each outcome's per-pixel spread, for the plot: `std-maps.npy` in
/// `work_dir`.
fn write_std_maps(
    work_dir: &Path,
    truth: &[f32],
    outcomes: &[Outcome],
    [rows, cols]: [u32; 2],
) -> Result<()> {
    let mut maps = truth.to_vec();
    for o in outcomes {
        maps.extend(&o.std_map);
    }
    let npy = work_dir.join("std-maps.npy");
    lfdrr::output::write_atomic(
        &npy,
        &lfdrr::output::npy_bytes(&maps, &[1 + outcomes.len(), rows as usize, cols as usize]),
    )?;
    eprintln!(
        "  {}: the reference DRR, then the per-pixel spread (mm) of 2PP, DPP, DPP-equal-area at \
         each budget",
        npy.display()
    );
    Ok(())
}

/// What the experiment's renders in every frame and its report share.
struct FrameRun<'a> {
    a: &'a ViewDependenceArgs,
    dev: &'a wgpu::Device,
    q: &'a wgpu::Queue,
    gv: &'a GpuVolume,
    vol: &'a Volume,
    space: &'a ProjectionSpace,
    /// The CT's extent along the first frame's beam axis, mm.
    z_range: [f64; 2],
    opts: &'a BakeOptions,
    frames: &'a [(BeamGeometry, Pose)],
    truth: &'a [f32],
    renderers: &'a Renderers,
}

impl FrameRun<'_> {
    /// Bakes the layout of `config` (parameterization `name`, described by `summary`) in every
    /// frame (reusing a finished field of it), renders the patient pose from each, and judges
    /// the images against the truth.
    fn outcome<L: Layout>(
        &self,
        param: Parameterization,
        budget: u64,
        summary: String,
        baker: &GpuBaker<L>,
        config: L::Config,
    ) -> Result<Outcome> {
        let (dev, q) = (self.dev, self.q);
        // File stem of this layout's fields (`{stem}-{frame}.zarr`).
        let (name, stem) = (param.label(), format!("{param}-{}KiB", budget >> 10));
        let eps1 = eps1_stats::<L>(&config, self.space, self.z_range, 20_000, 1).mean_dev_mm;
        let layout = &L::new(self.space, config)?;
        let samples = layout.total_samples();
        eprintln!(
            "  {stem} at {} MiB: {samples} samples",
            budget as f64 / 1048576.0
        );
        let mut images = Vec::new();
        let mut per_frame = Vec::new();
        let mut bake_s = 0.0;
        for (k, (geo, pose)) in self.frames.iter().enumerate() {
            let frame = Frame::of(geo);
            let path = self.a.work_dir.join(format!("{stem}-{k}.zarr"));
            if !field_matches(&path, self.vol, &frame, samples) {
                let rep = bake(
                    dev,
                    q,
                    baker,
                    &BakeCt::new(self.vol, self.gv, &frame),
                    layout,
                    &path,
                    self.opts,
                )?;
                bake_s += rep.seconds;
            }
            // `field_matches` or the bake has tied the field to this CT; no fallback is used.
            let session = FieldSession::open(
                dev,
                q,
                &path,
                None,
                self.renderers,
                lfdrr::lightfield::session::DeviceChoice::Gpu,
            )?;
            let (img, _) = session.render(
                dev,
                q,
                geo,
                std::slice::from_ref(pose),
                lfdrr::request::Fallback::Refuse,
            )?;
            let ag = compare(&img, self.truth);
            eprintln!(
                "    frame {k} (render pose {}): CC {:.6}, rel L2 {:.3e}",
                pose_text(pose),
                ag.cc,
                ag.rel_l2
            );
            per_frame.push(ag);
            images.push(img);
        }
        let truth = self.truth;
        let (spread_mm, bias_mm, max_std_mm, std_map) = spread_of(&images, truth);
        let truth_rms =
            (truth.iter().map(|t| (*t as f64).powi(2)).sum::<f64>() / truth.len() as f64).sqrt();
        Ok(Outcome {
            name,
            budget,
            config: summary,
            samples,
            bytes: samples * self.opts.sample_type.bytes() as u64,
            eps1_dev_mm: eps1,
            all: super::bench::summarize(&per_frame),
            per_frame,
            spread_mm,
            spread_rel: spread_mm / truth_rms,
            max_std_mm,
            bias_rel: bias_mm / truth_rms,
            bake_s,
            std_map,
        })
    }

    /// Writes the report: the Markdown table (printed too) and the CSV.
    fn write_report(
        &self,
        geo0: &BeamGeometry,
        pose0: &Pose,
        offsets: &[FrameOffset],
        outcomes: &[Outcome],
        adapter: &str,
    ) -> Result<()> {
        let mut md = self.md_header(geo0, pose0, adapter)?;
        let csv = self.summary_rows(&mut md, offsets, outcomes)?;
        self.md_per_frame(&mut md, offsets, outcomes)?;
        crate::cli::write_report(&self.a.out, &md, &self.a.csv, &csv)?;
        Ok(())
    }

    /// The report's title, its setup and the summary table's header.
    fn md_header(&self, geo0: &BeamGeometry, pose0: &Pose, adapter: &str) -> Result<String> {
        let (a, vol, space, frames) = (self.a, self.vol, self.space, self.frames);
        let mut md = String::new();
        writeln!(md, "# View dependence of light-field DRRs (thesis §6.3)\n")?;
        writeln!(md, "{}.\n", super::written_by())?;
        writeln!(
            md,
            "- CT: `{}`, water-equivalent density averaged over {d}x{d} in-plane blocks: {:?} voxels of {:?} mm",
            a.ct.display(),
            vol.dims,
            vol.spacing_mm,
            d = a.downsample
        )?;
        writeln!(
            md,
            "- projection space `{}` (fd {:?} mm, d_si {} mm, pd {:?} mm, tau {} deg); detector {}x{} px \
             over the field, SID {} mm",
            a.space,
            space.field_mm,
            space.d_si_mm,
            space.pd_max_mm,
            space.tau_deg,
            geo0.detector.cols,
            geo0.detector.rows,
            geo0.sid_mm
        )?;
        writeln!(
            md,
            "- patient pose `{}` in the first frame (gantry {} deg, isocenter {:?} mm LPS). Each \
             other frame moves the light-field frame; its render pose is the same patient pose seen \
             from that frame, so every field is asked for the same rays in the CT (checked to 1e-6 mm)",
            pose_text(pose0),
            geo0.gantry_deg,
            geo0.isocenter_mm
                .to_array()
                .map(|v| (v * 100.0).round() / 100.0)
        )?;
        writeln!(
            md,
            "- every field: a budget of {} (each) as {}, planned once in the first frame (2PP: plane positions and \
             steps; DPP: directional against positional step, each minimising eps1), baked with the \
             ray-march (r32float, h = {} vox); the reference is that ray-march at the first frame",
            a.budgets, a.sample, a.step
        )?;
        writeln!(
            md,
            "- machine: {}; GPU adapter: {adapter}\n",
            crate::cli::machine_line()
        )?;
        writeln!(
            md,
            "error-level variation = standard deviation of the frames' rel L2 over their mean (how \
             much the error itself depends on the frame: orientation bias). spread = per-pixel \
             standard deviation across the {} frames, RMS over pixels; relative = over the RMS of \
             the reference DRR (so comparable with rel L2). bias = the frames' mean DRR minus the \
             reference, RMS, relative. spread / error = the view-dependent share of the error.\n",
            frames.len()
        )?;
        writeln!(
            md,
            "| parameterization | budget | configuration | samples | MiB | eps1 mean dev (mm) | CC vs ray-march (worst frame) | rel L2 vs ray-march (mean) | error-level variation | spread (mm) | spread (relative) | max per-pixel std (mm) | bias (relative) | spread / error | bake s |"
        )?;
        writeln!(
            md,
            "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
        )?;
        Ok(md)
    }

    /// One summary row per outcome in `md`; the CSV (a row per frame and one for all).
    fn summary_rows(
        &self,
        md: &mut String,
        offsets: &[FrameOffset],
        outcomes: &[Outcome],
    ) -> Result<String> {
        let frames = self.frames;
        let mut csv = String::from(
            "parameterization,budget_bytes,frame,iso_offset_x_mm,iso_offset_y_mm,iso_offset_z_mm,gantry_offset_deg,\
             render_pose,cc_vs_raymarch,rel_l2_vs_raymarch,level_variation,spread_mm,spread_rel,bias_rel,samples\n",
        );
        for o in outcomes {
            writeln!(
                md,
                "| {} | {} MiB | {} | {} | {:.1} | {:.4} | {:.6} | {:.3e} | {:.2}% | {:.4} | {:.3e} | {:.3} | {:.3e} | {:.2} | {:.0} |",
                o.name,
                o.budget as f64 / 1048576.0,
                o.config,
                o.samples,
                o.bytes as f64 / 1048576.0,
                o.eps1_dev_mm,
                o.all.cc,
                o.all.rel_l2,
                100.0 * o.level_variation(),
                o.spread_mm,
                o.spread_rel,
                o.max_std_mm,
                o.bias_rel,
                o.spread_rel / o.all.rel_l2,
                o.bake_s
            )?;
            for (k, (g, off)) in o.per_frame.iter().zip(offsets).enumerate() {
                writeln!(
                    csv,
                    "{},{},{k},{},{},{},{},\"{}\",{},{},,,,,{}",
                    o.name,
                    o.budget,
                    off.iso_mm.x,
                    off.iso_mm.y,
                    off.iso_mm.z,
                    off.gantry_deg,
                    pose_text(&frames[k].1),
                    g.cc,
                    g.rel_l2,
                    o.samples
                )?;
            }
            writeln!(
                csv,
                "{},{},all,,,,,,{},{},{},{},{},{},{}",
                o.name,
                o.budget,
                o.all.cc,
                o.all.rel_l2,
                o.level_variation(),
                o.spread_mm,
                o.spread_rel,
                o.bias_rel,
                o.samples
            )?;
        }
        Ok(csv)
    }

    /// The per-frame table and each DPP's ratios to the 2PP of its budget.
    fn md_per_frame(
        &self,
        md: &mut String,
        offsets: &[FrameOffset],
        outcomes: &[Outcome],
    ) -> Result<()> {
        let frames = self.frames;
        writeln!(md, "\nPer frame (rel L2 vs the ray-march):\n")?;
        write!(
            md,
            "| frame | isocenter offset (mm, LPS) | gantry offset (deg) | render pose |"
        )?;
        for o in outcomes {
            write!(md, " {} {} MiB |", o.name, o.budget as f64 / 1048576.0)?;
        }
        writeln!(md)?;
        writeln!(md, "|---:|---|---:|---|{}", "---:|".repeat(outcomes.len()))?;
        for (k, off) in offsets.iter().enumerate() {
            write!(
                md,
                "| {k} | {:?} | {} | `{}` |",
                off.iso_mm.to_array().map(|v| (v * 1000.0).round() / 1000.0),
                off.gantry_deg,
                pose_text(&frames[k].1)
            )?;
            for o in outcomes {
                write!(md, " {:.3e} |", o.per_frame[k].rel_l2)?;
            }
            writeln!(md)?;
        }
        writeln!(md)?;
        for two in outcomes.iter().filter(|o| o.name == "2PP") {
            for o in outcomes
                .iter()
                .filter(|o| o.budget == two.budget && o.name != "2PP")
            {
                writeln!(
                    md,
                    "- {} MiB, {} / 2PP: spread {:.2}, error-level variation {:.2}, mean error {:.2}",
                    o.budget as f64 / 1048576.0,
                    o.name,
                    o.spread_mm / two.spread_mm,
                    o.level_variation() / two.level_variation(),
                    o.all.rel_l2 / two.all.rel_l2
                )?;
            }
        }
        Ok(())
    }
}

/// Whether `path` holds a finished field of `vol`, baked in `frame`, of `samples` samples (a
/// rerun reuses it).
fn field_matches(path: &Path, vol: &Volume, frame: &Frame, samples: u64) -> bool {
    AnyField::open(path, Some(vol)).is_ok_and(|f| {
        let m = f.common();
        m.frame == *frame && m.total_samples == samples
    })
}
