//! The view-dependence experiment (thesis §6.3, left open there): how much a light field's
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

use glam::DVec3;
use serde::{Deserialize, Serialize};

use super::{list, Hooks};
use crate::geometry::space::ProjectionSpace;
use crate::geometry::{BeamGeometry, Detector, Frame, Pose};
use crate::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use crate::lightfield::field::AnyField;
use crate::lightfield::layout::{DppLayout, Layout, Slab2ppLayout};
use crate::lightfield::parameterization::{Parameterization, PlannedLayout};
use crate::lightfield::plan::{ct_z_range_beam, eps1_stats, parse_bytes};
use crate::lightfield::render::Renderers;
use crate::lightfield::session::FieldSession;
use crate::metrics::{compare, Agreement};
use crate::render::projector::{Projector, Raymarch};
use crate::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use crate::volume::Volume;
use crate::{Error, Result};

/// The report's builders fail only as formatting does.
type Fmt<T> = std::result::Result<T, std::fmt::Error>;

/// Formatting into a `String` fails only when a `Display` does: a bug.
const FORMATTING: &str = "formatting into a String";

/// The experiment's options: what `lfdrr experiment view-dependence` takes as flags and
/// `lfdrr.experiments.view_dependence` as keywords (each flag's help says more).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    pub ct: PathBuf,
    /// In-plane averaging of the CT's water-equivalent density over N x N voxel blocks.
    pub downsample: usize,
    /// Projection space of every field.
    pub space: String,
    /// Sample budgets, comma separated: every parameterization is baked at each.
    pub budgets: String,
    /// Sample type (f32, f16, u16); the budget counts its bytes.
    pub sample: String,
    /// Detector pixels (square), covering the space's field at the isocenter.
    pub pixels: u32,
    /// The patient pose rx,ry,rz,tx,ty,tz (deg, mm) in the first frame.
    pub pose: String,
    /// Isocenter shift of the other frames, mm.
    pub shift_mm: f64,
    /// Gantry rotation of the other frames, degrees.
    pub rotate_deg: f64,
    /// Ray-march step of the bakes and of the reference, voxels.
    pub step: f32,
    /// Where the fields are baked (kept and reused on a rerun with the same options).
    pub work_dir: PathBuf,
    /// Markdown report.
    pub out: PathBuf,
    /// CSV of the same numbers.
    pub csv: PathBuf,
    /// The report's first line: what wrote it, when, which build.
    pub written_by: String,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            ct: PathBuf::new(),
            downsample: 4,
            space: "reference".into(),
            budgets: "4MiB,16MiB".into(),
            sample: "f32".into(),
            pixels: 128,
            pose: "1,-1,0.5,4,-3,5".into(),
            shift_mm: 3.0,
            rotate_deg: 3.0,
            step: crate::render::raymarch::STEP_DEFAULT_VOX,
            work_dir: "target/view-dependence".into(),
            out: "docs/results/view-dependence.md".into(),
            csv: "docs/results/view-dependence.csv".into(),
            written_by: super::written_by("crate::experiment::view_dependence"),
        }
    }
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
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    pub name: &'static str,
    pub budget: u64,
    pub config: String,
    pub samples: u64,
    pub bytes: u64,
    pub eps1_dev_mm: f64,
    /// Over the frames: the worst CC, the mean rel L2.
    pub all: Agreement,
    pub per_frame: Vec<Agreement>,
    pub spread_mm: f64,
    pub spread_rel: f64,
    pub max_std_mm: f64,
    pub bias_rel: f64,
    pub bake_s: f64,
    /// Per-pixel standard deviation across frames, mm.
    #[serde(skip)]
    pub std_map: Vec<f32>,
}

impl Outcome {
    /// How much the error level itself changes with the frame: the standard deviation of the
    /// frames' rel L2 over their mean (orientation bias shows here).
    pub fn level_variation(&self) -> f64 {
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

/// Runs the experiment on `ctx`'s adapter and writes its report, CSV and the spread maps
/// (`std-maps.npy` in the work folder); returns each parameterization's outcome.
pub fn run(ctx: &crate::gpu::GpuContext, a: &Config, hooks: &Hooks) -> Result<Vec<Outcome>> {
    let space = ProjectionSpace::load(&a.space)?;
    let sample_type: crate::lightfield::store::SampleType = a.sample.parse()?;
    let budgets: Vec<u64> = list(&a.budgets, |b| {
        parse_bytes(b).map_err(|e| Error::param("budgets", format!("`{b}`: {e}")))
    })?;
    let pose0 = (a.pose.parse::<Pose>()).map_err(|e| Error::param("pose", e.to_string()))?;
    space
        .check_pose(&pose0)
        .map_err(|v| Error::param("pose", format!("{v}")))?;
    let t_all = Instant::now();
    let vol = crate::volume::load(&a.ct)?.averaged_in_plane(a.downsample)?;
    hooks.say(format!(
        "view dependence: {} at {:?} voxels of {:?} mm",
        a.ct.display(),
        vol.dims,
        vol.spacing_mm
    ));

    // The first frame's geometry and the offsets of the others.
    let mut geo0 = BeamGeometry::reference(vol.center_mm());
    geo0.sad_mm = space.d_si_mm;
    geo0.detector =
        Detector::from_field(a.pixels, a.pixels, space.field_mm, geo0.sad_mm, geo0.sid_mm)?;
    let offsets = frame_offsets(a.shift_mm, a.rotate_deg);
    let frames = frames_of(&geo0, &pose0, &offsets, &space)?;

    let adapter = ctx.adapter_line();
    hooks.say(format!("  adapter: {adapter}"));
    let (dev, q) = (&ctx.device, &ctx.queue);
    let sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float)?;
    let rm = GpuRaymarcher::new(dev, sampling)?;
    let (cols, rows) = (geo0.detector.cols, geo0.detector.rows);
    let truth = Raymarch::new(dev, q, &rm, &gv, a.step).project(&geo0, &[pose0])?;
    let baker2 = GpuBaker::<Slab2ppLayout>::new(dev, sampling)?;
    let baker_dpp = GpuBaker::<DppLayout>::new(dev, sampling)?;
    let renderers = Renderers::default();
    std::fs::create_dir_all(&a.work_dir).map_err(|e| Error::io(&a.work_dir, e))?;
    let frame0 = Frame::of(&geo0);
    let z_range = ct_z_range_beam(&vol, &frame0.ct_from_beam());
    let sample_bytes = sample_type.bytes() as u64;
    let opts = BakeOptions {
        sample_type,
        step_vox: a.step,
        mode: crate::lightfield::store::StoreMode::Overwrite,
        progress: hooks.progress.clone(),
        cancel: hooks.cancel.clone(),
        ..Default::default()
    };

    let run = FrameRun {
        a,
        hooks,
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
        let plan = PlannedLayout::plan(param, &space, z_range, budget, sample_bytes)?;
        hooks.say(&plan.candidates);
        let summary = plan.layout.summary();
        outcomes.push(match plan.layout {
            PlannedLayout::TwoPlane(l) => {
                run.outcome(param, budget, summary, &baker2, *l.config())?
            }
            PlannedLayout::Dpp(l) => {
                run.outcome(param, budget, summary, &baker_dpp, *l.config())?
            }
        });
    }
    write_std_maps(&a.work_dir, &truth, &outcomes, [rows, cols], hooks)?;
    run.write_report(&geo0, &pose0, &offsets, &outcomes, &adapter)?;
    hooks.say(format!(
        "wrote {} and {} in {:.0} s",
        a.out.display(),
        a.csv.display(),
        t_all.elapsed().as_secs_f64()
    ));
    Ok(outcomes)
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
        if d >= 1e-6 {
            let reason = format!("frame {off:?}: the render pose {pose} misses the rays by {d} mm");
            return Err(Error::Coverage(reason));
        }
        space.check_pose(&pose).map_err(|v| {
            let reason =
                format!("frame {off:?}: render pose outside the space ({v}): smaller offsets");
            Error::param("shift_mm", reason)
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
    hooks: &Hooks,
) -> Result<()> {
    let mut maps = truth.to_vec();
    for o in outcomes {
        maps.extend(&o.std_map);
    }
    let npy = work_dir.join("std-maps.npy");
    crate::output::write_atomic(
        &npy,
        &crate::output::npy_bytes(&maps, &[1 + outcomes.len(), rows as usize, cols as usize]),
    )?;
    hooks.say(format!(
        "  {}: the reference DRR, then the per-pixel spread (mm) of 2PP, DPP, DPP-equal-area at \
         each budget",
        npy.display()
    ));
    Ok(())
}

/// What the experiment's renders in every frame and its report share.
struct FrameRun<'a> {
    a: &'a Config,
    hooks: &'a Hooks,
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
        self.hooks.say(format!(
            "  {stem} at {} MiB: {samples} samples",
            budget as f64 / 1048576.0
        ));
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
                crate::lightfield::session::DeviceChoice::Gpu,
            )?;
            let (img, _) = session.render(
                dev,
                q,
                geo,
                std::slice::from_ref(pose),
                crate::request::Fallback::Refuse,
            )?;
            let ag = compare(&img, self.truth);
            self.hooks.say(format!(
                "    frame {k} (render pose {}): CC {:.6}, rel L2 {:.3e}",
                pose_text(pose),
                ag.cc,
                ag.rel_l2
            ));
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
            all: Agreement::summarize(&per_frame),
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
        let texts = || -> Fmt<(String, String)> {
            let mut md = self.md_header(geo0, pose0, adapter)?;
            let csv = self.summary_rows(&mut md, offsets, outcomes)?;
            self.md_per_frame(&mut md, offsets, outcomes)?;
            Ok((md, csv))
        };
        let (md, csv) = texts().expect(FORMATTING);
        super::write_report(&self.a.out, &md, &self.a.csv, &csv)?;
        self.hooks.say(md);
        Ok(())
    }

    /// The report's title, its setup and the summary table's header.
    fn md_header(&self, geo0: &BeamGeometry, pose0: &Pose, adapter: &str) -> Fmt<String> {
        let (a, vol, space, frames) = (self.a, self.vol, self.space, self.frames);
        let mut md = String::new();
        writeln!(md, "# View dependence of light-field DRRs (thesis §6.3)\n")?;
        writeln!(md, "{}.\n", a.written_by)?;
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
            crate::gpu::context::machine_line()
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
    ) -> Fmt<String> {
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
    ) -> Fmt<()> {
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
