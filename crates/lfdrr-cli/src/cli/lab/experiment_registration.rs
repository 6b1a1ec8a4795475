//! `lfdrr experiment registration`: does a light field register as well as the ray-march it
//! replaces (thesis ch. 1: "the similarity function of a registration performed with a set of
//! DRRs rendered using the light field technique should not be significantly different")?
//!
//! Targets are random poses inside the projection space; their X-rays come from the **exact**
//! renderer on the full-resolution CT (piecewise-constant Siddon: another model than the
//! trilinear ray-march that bakes the fields, which run on the in-plane downsampled CT), as
//! intensity images with Poisson noise, a detector gain and an offset, converted back with the
//! flat-field I0. Each method registers each target from random starts at a given distance
//! (degrees and mm, inside the space), one view (gantry 0) and two (gantry 0 and 90). Reported
//! per method: success rates (mTRE < 1 / 2 mm over a 9-point 100 mm cube about the isocenter),
//! mTRE mean / median / p95, rotation and translation errors, DRRs and wall time per
//! registration; and 1-D similarity landscapes along each degree of freedom through a true pose,
//! with their local optima and RMS difference to the ray-march's.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use crate::cli::field::{parse_bytes, plan_layout};
use glam::DVec3;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::{BeamGeometry, Detector, Frame, Pose};
use lfdrr::lightfield::bake::{BakeCt, BakeOptions};
use lfdrr::lightfield::parameterization::Parameterization;
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::physics::Beam;
use lfdrr::register::similarity::{score_cpu, GpuSimilarity, Measure, Target};
use lfdrr::register::simulate::{Exposure, Simulation};
use lfdrr::register::xray::{to_line_integral, Image, XrayQuantity};
use lfdrr::register::{self as reg, mtre_points, pose_in_view, Gpu, Options, View};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::materials::BeamProjector;
use lfdrr::render::projector::{Projector, Raymarch};
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::render::DensityPart;
use lfdrr::volume::Volume;

#[derive(Args)]
pub struct RegistrationArgs {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    #[arg(long)]
    ct: PathBuf,
    /// In-plane averaging of the CT for the ray-march and the bakes (the X-rays use the CT as
    /// it is).
    #[arg(long, default_value_t = 2)]
    downsample: usize,
    /// Projection space of the fields, of the targets and of the starts.
    #[arg(long, default_value = "reference")]
    space: String,
    /// Methods, comma separated: `raymarch`, `2pp:BUDGET`, `dpp:BUDGET`,
    /// `dpp-equal-area:BUDGET`.
    #[arg(
        long,
        default_value = "raymarch,2pp:32MiB,2pp:128MiB,dpp-equal-area:32MiB,dpp-equal-area:128MiB"
    )]
    methods: String,
    /// Sample type of the fields.
    #[arg(long, default_value = "f16")]
    sample: String,
    /// Detector pixels (square) over the space's field; levels 4, 2, 1.
    #[arg(long, default_value_t = 256)]
    pixels: u32,
    /// Random target poses.
    #[arg(long, default_value_t = 20)]
    targets: usize,
    /// Targets the ray-march registers (the first ones; it is slow on a software adapter).
    #[arg(long, default_value_t = 5)]
    raymarch_targets: usize,
    /// Start distances, comma separated: each D puts the start D degrees and D mm from the
    /// truth (random directions, inside the space).
    #[arg(long, default_value = "5,10")]
    starts: String,
    /// View counts, comma separated (1: gantry 0; 2: gantry 0 and 90).
    #[arg(long, default_value = "1,2")]
    views: String,
    /// Similarity of the registrations (the landscapes show both).
    #[arg(long, default_value = "ncc")]
    similarity: String,
    /// How the X-rays are simulated: `realistic` (the line integral of --xray-spectrum through
    /// water and bone of the CT read under --xray-hu-table, then focal-spot and detector blur,
    /// scatter, Poisson noise, a flat field, gain and offset: `Simulation::realistic`; I0
    /// estimated from the background) or `simple` (the water model's WEPL with Poisson noise,
    /// gain and offset; I0 known).
    #[arg(long, default_value = "realistic", value_parser = ["realistic", "simple"])]
    xray_model: String,
    /// The realistic X-rays' tube spectrum (a built-in or a CSV file); the DRRs keep the water
    /// model.
    #[arg(long, default_value = "70kvp")]
    xray_spectrum: String,
    /// The realistic X-rays' HU calibration; the DRRs keep the CT's `water`: a calibration the
    /// registration does not know.
    #[arg(long, default_value = "bilinear")]
    xray_hu_table: String,
    /// Photons per unattenuated pixel of the X-rays (Poisson noise).
    #[arg(long, default_value_t = 1e4)]
    photons: f64,
    /// Detector gain and offset of the X-rays (intensity = gain * counts + offset).
    #[arg(long, default_value_t = 0.8)]
    gain: f64,
    #[arg(long, default_value_t = 40.0)]
    offset: f64,
    /// Steps of each landscape profile over +-10 mm / +-10 deg (0: no landscapes).
    #[arg(long, default_value_t = 81)]
    landscape_steps: usize,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Ray-march step of the bakes and of the ray-march method, voxels.
    #[arg(long, default_value_t = lfdrr::render::raymarch::STEP_DEFAULT_VOX)]
    step: f32,
    /// Where the light fields are rendered (and their DRRs scored): `auto` (the native CPU
    /// renderer when the adapter is a CPU, e.g. lavapipe), `gpu` or `cpu`. The ray-march method
    /// always runs on the adapter.
    #[arg(long, default_value = "auto", value_parser = |s: &str| s.parse::<DeviceChoice>())]
    lf_device: DeviceChoice,
    /// Where the fields are baked (kept and reused by a rerun).
    #[arg(long, default_value = "target/registration")]
    work_dir: PathBuf,
    /// Markdown report.
    #[arg(long, default_value = "docs/results/registration.md")]
    out: PathBuf,
    /// One row per registration.
    #[arg(long, default_value = "docs/results/registration.csv")]
    csv: PathBuf,
    /// The landscape profiles (for tools/plot_registration.py).
    #[arg(long, default_value = "docs/results/registration-landscapes.csv")]
    landscapes_csv: PathBuf,
}

/// One method of the experiment.
#[derive(Clone, Debug)]
enum Method {
    Raymarch,
    Field {
        param: Parameterization,
        budget: u64,
    },
}

impl Method {
    fn parse(s: &str) -> Result<Self> {
        if s == "raymarch" {
            return Ok(Method::Raymarch);
        }
        let (param, budget) = s
            .split_once(':')
            .with_context(|| format!("--methods `{s}`: raymarch or PARAM:BUDGET"))?;
        Ok(Method::Field {
            param: param.parse().with_context(|| format!("--methods `{s}`"))?,
            budget: parse_bytes(budget).with_context(|| format!("--methods `{s}`"))?,
        })
    }

    fn label(&self) -> String {
        match self {
            Method::Raymarch => "ray-march".into(),
            Method::Field { param, budget } => {
                format!("{} {} MiB", param.name().to_uppercase(), budget >> 20)
            }
        }
    }
}

/// One registration's outcome.
struct Row {
    method: String,
    views: usize,
    start: f64,
    target: usize,
    mtre_start: f64,
    mtre: f64,
    /// Mean projection distance in the first view (the in-plane error).
    mpd: f64,
    rot_err_deg: f64,
    trans_err_mm: f64,
    drrs: u64,
    seconds: f64,
    converged: bool,
}

/// A random direction scaled to `len`.
fn direction(len: f64, rng: &mut SplitMix) -> [f64; 3] {
    loop {
        let v: [f64; 3] = std::array::from_fn(|_| rng.range(-1.0, 1.0));
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 1e-3 && n <= 1.0 {
            return v.map(|c| c / n * len);
        }
    }
}

fn offset_pose(p: &Pose, r: [f64; 3], t: [f64; 3]) -> Pose {
    Pose::new(
        std::array::from_fn(|i| p.rotation_deg[i] + r[i]),
        std::array::from_fn(|i| p.translation_mm[i] + t[i]),
    )
}

fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let i = ((s.len() as f64 - 1.0) * q).round() as usize;
    s[i]
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Local maxima of `profile` (interior points above both neighbours) within `|x| <= 5`.
fn local_maxima(xs: &[f64], profile: &[f64]) -> Vec<f64> {
    (1..profile.len().saturating_sub(1))
        .filter(|&i| {
            xs[i].abs() <= 5.0 + 1e-9
                && profile[i].is_finite()
                && profile[i] > profile[i - 1]
                && profile[i] > profile[i + 1]
        })
        .map(|i| xs[i])
        .collect()
}

pub fn run(a: RegistrationArgs) -> Result<()> {
    let t_all = Instant::now();
    let space = ProjectionSpace::load(&a.space)?;
    let sample_type = crate::cli::field::sample_type(&a.sample)?;
    let methods = crate::cli::list(&a.methods, Method::parse)?;
    let starts = crate::cli::list(&a.starts, |s| s.parse::<f64>().context("--starts"))?;
    let view_counts = crate::cli::list(&a.views, |s| s.parse::<usize>().context("--views"))?;
    anyhow::ensure!(
        view_counts.iter().all(|&v| v == 1 || v == 2),
        "--views: 1 or 2"
    );
    let measure: Measure = a.similarity.parse()?;
    let full = lfdrr::volume::load(&a.ct)?;
    let vol = super::experiment::downsample(&full, a.downsample)?;
    eprintln!(
        "registration: {} ({:?} voxels; ray-march and bakes at {:?} voxels of {:?} mm)",
        a.ct.display(),
        full.dims,
        vol.dims,
        vol.spacing_mm
    );
    let max_views = *view_counts.iter().max().unwrap_or(&1);
    let geos = geometries(&a, &space, &vol, max_views)?;
    let ctx = crate::cli::gpu()?;
    let adapter = ctx.adapter_line();
    eprintln!("  adapter: {adapter}");
    let (dev, q) = (&ctx.device, &ctx.queue);
    let sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float)?;
    let march = GpuRaymarcher::new(dev, sampling)?;
    let sim = GpuSimilarity::new(dev)?;
    let gpu = Gpu {
        device: dev,
        queue: q,
        similarity: &sim,
        between: None,
    };
    let renderers = Renderers::default();
    let baking = Baking {
        a: &a,
        ctx: &ctx,
        vol: &vol,
        gv: &gv,
        space: &space,
        sampling,
        sample_type,
        renderers: &renderers,
    };
    let (sessions, bake_notes) = baking.fields(&methods, &geos)?;

    // Targets and their X-rays (exact renderer, full-resolution CT, noisy intensities).
    let exact = ExactRenderer::new(&full);
    let mut rng = SplitMix(a.seed);
    eprintln!("  X-rays: {}", xray_description(&a));
    let xray_source = XraySource::new(&a, &full, &exact)?;
    let xray_of = |pose: &Pose, rng: &mut SplitMix| -> Result<Vec<Image>> {
        geos.iter()
            .map(|g| {
                let p = pose_in_view(pose, &g.beam_from_beam(&geos[0]));
                xray_source.xray(g, &p, rng)
            })
            .collect()
    };
    let targets = make_targets(a.targets, &space, &xray_of, &mut rng)?;
    let start_of = make_starts(&targets, &starts, &space, &mut rng)?;
    let raymarch = crate::cli::raymarch(&ctx, &march, &gv, a.step);
    let projectors_of = |mi: usize| -> Vec<Box<dyn Projector + '_>> {
        match &methods[mi] {
            Method::Raymarch => (geos.iter())
                .map(|_| Box::new(Raymarch { ..raymarch }) as Box<dyn Projector>)
                .collect(),
            Method::Field { .. } => (sessions[mi].iter())
                .map(|s| Box::new(s.projector(dev, q)) as Box<dyn Projector>)
                .collect(),
        }
    };
    let trials = Trials {
        a: &a,
        gpu,
        geos: &geos,
        measure,
        targets: &targets,
        start_of: &start_of,
        starts: &starts,
        view_counts: &view_counts,
    };
    let rows = trials.register(&methods, &projectors_of)?;
    let landscapes = match a.landscape_steps >= 3 {
        // One view, through the identity pose (every profile stays inside the space).
        true => {
            let xray = xray_of(&Pose::IDENTITY, &mut rng)?.remove(0);
            landscapes(&methods, &projectors_of, &geos[0], &xray, a.landscape_steps)?
        }
        false => Vec::new(),
    };
    write_outputs(
        &a,
        &Context2 {
            vol: &vol,
            full: &full,
            space: &space,
            adapter: &adapter,
            lf_renderer: a.lf_device.resolve_for(dev).describe(),
            methods: &methods,
            rows: &rows,
            landscapes: &landscapes,
            bake_notes: &bake_notes,
            measure,
            seconds: t_all.elapsed().as_secs_f64(),
        },
    )?;
    eprintln!(
        "wrote {}, {} and {} in {:.0} s",
        a.out.display(),
        a.csv.display(),
        a.landscapes_csv.display(),
        t_all.elapsed().as_secs_f64()
    );
    Ok(())
}

/// The views' geometries: gantry 0 (and 90), the space's source distance and field.
fn geometries(
    a: &RegistrationArgs,
    space: &ProjectionSpace,
    vol: &Volume,
    max_views: usize,
) -> Result<Vec<BeamGeometry>> {
    let mut geos = Vec::new();
    for g in [0.0, 90.0].iter().take(max_views) {
        let mut geo = BeamGeometry::reference(vol.center_mm());
        geo.sad_mm = space.d_si_mm;
        geo.gantry_deg = *g;
        geo.detector =
            Detector::from_field(a.pixels, a.pixels, space.field_mm, geo.sad_mm, geo.sid_mm)?;
        geos.push(geo);
    }
    Ok(geos)
}

/// What the fields are baked from and with.
struct Baking<'a> {
    a: &'a RegistrationArgs,
    ctx: &'a lfdrr::gpu::GpuContext,
    vol: &'a Volume,
    gv: &'a GpuVolume,
    space: &'a ProjectionSpace,
    sampling: lfdrr::gpu::shaders::Sampling,
    sample_type: lfdrr::lightfield::store::SampleType,
    renderers: &'a Renderers,
}

impl Baking<'_> {
    /// Per method, one field session per view frame (none for the ray-march), and a note of
    /// each field: baked once, kept by a rerun of the same settings.
    fn fields(
        &self,
        methods: &[Method],
        geos: &[BeamGeometry],
    ) -> Result<(Vec<Vec<FieldSession>>, Vec<String>)> {
        let a = self.a;
        std::fs::create_dir_all(&a.work_dir)
            .with_context(|| format!("creating {}", a.work_dir.display()))?;
        let mut sessions: Vec<Vec<FieldSession>> = Vec::new();
        let mut bake_notes = Vec::new();
        for m in methods {
            let mut per_view = Vec::new();
            if let Method::Field { param, budget } = m {
                for geo in geos {
                    let (s, note) = self.field(m, *param, *budget, geo)?;
                    eprintln!("  {note}");
                    bake_notes.push(note);
                    per_view.push(s);
                }
            }
            sessions.push(per_view);
        }
        Ok((sessions, bake_notes))
    }

    /// The field of `param` at `budget` in `geo`'s frame, and its note.
    fn field(
        &self,
        m: &Method,
        param: Parameterization,
        budget: u64,
        geo: &BeamGeometry,
    ) -> Result<(FieldSession, String)> {
        let (a, vol, sampling) = (self.a, self.vol, self.sampling);
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let opts = BakeOptions {
            sample_type: self.sample_type,
            step_vox: a.step,
            progress: crate::cli::progress_bar(),
            mode: lfdrr::lightfield::store::StoreMode::Resume,
            ..Default::default()
        };
        let frame = Frame::of(geo);
        let path = a.work_dir.join(format!(
            "{param}-{}MiB-g{:.0}.zarr",
            budget >> 20,
            geo.gantry_deg
        ));
        let t = Instant::now();
        let ct = BakeCt::new(vol, self.gv, &frame);
        let sb = self.sample_type.bytes() as u64;
        let layout = plan_layout(param, self.space, vol, &frame, budget, sb)?;
        // Kept only when the store holds these settings (CT, space, planned layout, sample
        // type, step: the store's own resume check); baked anew otherwise.
        let report = match layout.bake(dev, q, sampling, &ct, &path, &opts) {
            Err(e @ lfdrr::Error::Format { .. }) => {
                eprintln!("  {e}; baking it anew");
                let anew = BakeOptions {
                    mode: lfdrr::lightfield::store::StoreMode::Overwrite,
                    ..opts.clone()
                };
                layout.bake(dev, q, sampling, &ct, &path, &anew)?
            }
            r => r?,
        };
        let baked = match report.kept {
            true => format!("{} (a field of an earlier run, kept)", layout.summary()),
            false => layout.summary(),
        };
        // Checked against the CT above (or baked from it just now); only the light field is
        // used, so no fallback CT goes to the device and none is hashed again.
        let s = FieldSession::open(dev, q, &path, None, self.renderers, a.lf_device)?;
        let note = format!(
            "{} gantry {:.0}: {} samples, {baked}, {:.0} s",
            m.label(),
            geo.gantry_deg,
            s.total_samples,
            t.elapsed().as_secs_f64()
        );
        Ok((s, note))
    }
}

/// A target pose and its X-ray per view.
type TargetXrays = (Pose, Vec<Image>);

/// `n` random targets inside the space (rotations up to 3 deg, translations up to 40% of
/// pd_max) with their X-rays.
fn make_targets(
    n: usize,
    space: &ProjectionSpace,
    xray_of: &dyn Fn(&Pose, &mut SplitMix) -> Result<Vec<Image>>,
    rng: &mut SplitMix,
) -> Result<Vec<TargetXrays>> {
    let t = Instant::now();
    let mut targets = Vec::new();
    while targets.len() < n {
        let pose = Pose::new(direction(rng.range(0.0, 3.0), rng), {
            let v: [f64; 3] = std::array::from_fn(|i| rng.range(-0.4, 0.4) * space.pd_max_mm[i]);
            v
        });
        if space.check_pose(&pose).is_err() {
            continue;
        }
        let xrays = xray_of(&pose, rng)?;
        targets.push((pose, xrays));
    }
    eprintln!(
        "  {} targets and their X-rays in {:.1} s",
        targets.len(),
        t.elapsed().as_secs_f64()
    );
    Ok(targets)
}

/// Per target and distance D, a start D deg and D mm away in random directions, inside the
/// space.
fn make_starts(
    targets: &[TargetXrays],
    starts: &[f64],
    space: &ProjectionSpace,
    rng: &mut SplitMix,
) -> Result<Vec<Vec<Pose>>> {
    let mut start_of = Vec::new();
    for (truth, _) in targets {
        let mut per = Vec::new();
        for &d in starts {
            let mut tries = 0;
            let s = loop {
                tries += 1;
                anyhow::ensure!(
                    tries < 100_000,
                    "no start {d} deg / mm from {truth} inside the space"
                );
                let s = offset_pose(truth, direction(d, rng), direction(d, rng));
                if space.check_pose(&s).is_ok() {
                    break s;
                }
            };
            per.push(s);
        }
        start_of.push(per);
    }
    Ok(start_of)
}

/// The registrations to run: every method, view count, start distance and target.
struct Trials<'a> {
    a: &'a RegistrationArgs,
    gpu: Gpu<'a>,
    geos: &'a [BeamGeometry],
    measure: Measure,
    targets: &'a [TargetXrays],
    start_of: &'a [Vec<Pose>],
    starts: &'a [f64],
    view_counts: &'a [usize],
}

impl Trials<'_> {
    /// Every registration's row (the CSV rewritten as they come: a run cut short still leaves
    /// its rows); `projectors_of(i)`: method `i`'s projector per view.
    fn register<'p>(
        &self,
        methods: &[Method],
        projectors_of: &dyn Fn(usize) -> Vec<Box<dyn Projector + 'p>>,
    ) -> Result<Vec<Row>> {
        let mut rows: Vec<Row> = Vec::new();
        for (mi, m) in methods.iter().enumerate() {
            let projectors = projectors_of(mi);
            let n_targets = match m {
                Method::Raymarch => self.a.raymarch_targets.min(self.targets.len()),
                _ => self.targets.len(),
            };
            for &nv in self.view_counts {
                for (si, &d) in self.starts.iter().enumerate() {
                    for ti in 0..n_targets {
                        let row = self.one(m, &projectors[..nv], ti, si, d)?;
                        eprintln!(
                            "  {} {nv} view(s), start {d}: target {ti} mTRE {:.2} -> {:.3} mm, {} DRRs, {:.1} s",
                            row.method, row.mtre_start, row.mtre, row.drrs, row.seconds
                        );
                        rows.push(row);
                        write_rows(&self.a.csv, &rows)?;
                    }
                }
            }
        }
        Ok(rows)
    }

    /// Method `m` registering target `ti` from its start `si` (distance `d`) with
    /// `projectors` (one per view).
    fn one(
        &self,
        m: &Method,
        projectors: &[Box<dyn Projector + '_>],
        ti: usize,
        si: usize,
        d: f64,
    ) -> Result<Row> {
        let (truth, xrays) = &self.targets[ti];
        let geos = self.geos;
        let views: Vec<View> = (projectors.iter().enumerate())
            .map(|(v, p)| {
                let (name, xray) = (format!("view {v}"), xrays[v].clone());
                View::new(name, p.as_ref(), geos[v], xray, None, &geos[0])
            })
            .collect::<lfdrr::Result<_>>()?;
        let init = self.start_of[ti][si];
        let options = Options::for_detector(self.measure, self.a.pixels, self.a.pixels);
        let out = reg::register(Some(self.gpu), &views, init, &options, &mut |_| {})?;
        let got = Pose::from_array(out.pose);
        let points = mtre_points(100.0);
        Ok(Row {
            method: m.label(),
            views: projectors.len(),
            start: d,
            target: ti,
            mtre_start: init.mtre_mm(truth, &points),
            mtre: got.mtre_mm(truth, &points),
            mpd: got.mpd_mm(truth, &points, DVec3::new(0.0, 0.0, geos[0].sad_mm)),
            rot_err_deg: got.rotation_error_deg(truth),
            trans_err_mm: (got.translation() - truth.translation()).length(),
            drrs: out.drrs,
            seconds: out.seconds,
            converged: out.converged,
        })
    }
}

/// Every method's similarity profiles (NCC and GC, each degree of freedom over +-10 in
/// `steps` steps) of `xray` through the identity in `geo`; poses a field cannot serve are
/// left out (NaN).
fn landscapes<'p>(
    methods: &[Method],
    projectors_of: &dyn Fn(usize) -> Vec<Box<dyn Projector + 'p>>,
    geo: &BeamGeometry,
    xray: &Image,
    steps: usize,
) -> Result<Vec<Landscape>> {
    let xs: Vec<f64> = (0..steps)
        .map(|i| -10.0 + 20.0 * i as f64 / (steps - 1) as f64)
        .collect();
    let d = geo.detector;
    let targets: Vec<(Measure, Target)> = [Measure::Ncc, Measure::Gc]
        .into_iter()
        .map(|ms| Ok((ms, Target::new(&xray.pixels, None, d.cols, d.rows, ms)?)))
        .collect::<lfdrr::Result<_>>()?;
    let mut landscapes = Vec::new();
    for (mi, m) in methods.iter().enumerate() {
        let p = projectors_of(mi).swap_remove(0);
        let t = Instant::now();
        for dof in 0..6 {
            let poses: Vec<Pose> = (xs.iter())
                .map(|&x| {
                    let mut v = [0.0; 6];
                    v[dof] = x;
                    Pose::from_array(v)
                })
                .collect();
            let inside: Vec<usize> = (0..poses.len())
                .filter(|&i| p.check(geo, &poses[i]).is_ok())
                .collect();
            let sel: Vec<Pose> = inside.iter().map(|&i| poses[i]).collect();
            let mut images = Vec::new();
            for chunk in sel.chunks(16) {
                images.extend(p.project(geo, chunk)?);
            }
            for (ms, target) in &targets {
                let scores = score_cpu(target, &images)?;
                let mut profile = vec![f64::NAN; xs.len()];
                for (k, &i) in inside.iter().enumerate() {
                    profile[i] = scores[k];
                }
                landscapes.push(Landscape {
                    method: m.label(),
                    measure: *ms,
                    dof,
                    xs: xs.clone(),
                    profile,
                });
            }
        }
        eprintln!(
            "  landscapes of {} in {:.1} s",
            m.label(),
            t.elapsed().as_secs_f64()
        );
    }
    Ok(landscapes)
}

/// One similarity profile through the true pose.
struct Landscape {
    method: String,
    measure: Measure,
    dof: usize,
    xs: Vec<f64>,
    profile: Vec<f64>,
}

/// Everything the report needs.
struct Context2<'a> {
    vol: &'a Volume,
    full: &'a Volume,
    space: &'a ProjectionSpace,
    adapter: &'a str,
    lf_renderer: String,
    methods: &'a [Method],
    rows: &'a [Row],
    landscapes: &'a [Landscape],
    bake_notes: &'a [String],
    measure: Measure,
    seconds: f64,
}

const DOF: [&str; 6] = ["rx", "ry", "rz", "tx", "ty", "tz"];

/// The per-registration CSV.
fn write_rows(path: &std::path::Path, rows: &[Row]) -> Result<()> {
    let mut csv = String::from(
        "method,views,start,target,mtre_start_mm,mtre_mm,mpd_mm,rot_err_deg,trans_err_mm,drrs,seconds,converged\n",
    );
    for r in rows {
        writeln!(
            csv,
            "{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.4},{},{:.3},{}",
            r.method,
            r.views,
            r.start,
            r.target,
            r.mtre_start,
            r.mtre,
            r.mpd,
            r.rot_err_deg,
            r.trans_err_mm,
            r.drrs,
            r.seconds,
            r.converged
        )?;
    }
    lfdrr::output::write_atomic(path, csv.as_bytes())?;
    Ok(())
}

fn write_outputs(a: &RegistrationArgs, c: &Context2) -> Result<()> {
    write_rows(&a.csv, c.rows)?;
    write_landscapes_csv(a, c)?;
    let mut md = String::new();
    md_header(&mut md, a, c)?;
    md_registrations(&mut md, c)?;
    md_against_raymarch(&mut md, c)?;
    md_landscapes(&mut md, a, c)?;
    lfdrr::output::write_atomic(&a.out, md.as_bytes())?;
    Ok(())
}

/// The landscape profiles, one line per point (for tools/plot_registration.py).
fn write_landscapes_csv(a: &RegistrationArgs, c: &Context2) -> Result<()> {
    let mut lcsv = String::from("method,measure,dof,offset,similarity\n");
    for l in c.landscapes {
        for (x, s) in l.xs.iter().zip(&l.profile) {
            writeln!(
                lcsv,
                "{},{},{},{x:.3},{s:.8}",
                l.method,
                l.measure.name(),
                DOF[l.dof]
            )?;
        }
    }
    lfdrr::output::write_atomic(&a.landscapes_csv, lcsv.as_bytes())?;
    Ok(())
}

/// The (method, views, start distance) groups of `rows`, in order of appearance.
fn groups(rows: &[Row]) -> Vec<(String, usize, f64)> {
    let mut groups: Vec<(String, usize, f64)> = Vec::new();
    for r in rows {
        let k = (r.method.clone(), r.views, r.start);
        if !groups.contains(&k) {
            groups.push(k);
        }
    }
    groups
}

/// The registrations of one method, view count and start distance.
fn group_rows<'r>(rows: &'r [Row], m: &str, v: usize, s: f64) -> Vec<&'r Row> {
    (rows.iter())
        .filter(|r| r.method == m && r.views == v && r.start == s)
        .collect()
}

/// The report's title, how it was made, and the setup.
fn md_header(md: &mut String, a: &RegistrationArgs, c: &Context2) -> Result<()> {
    writeln!(md, "# Registration on light-field DRRs\n")?;
    writeln!(
        md,
        "{}, in {:.0} s. Everything below was measured side by side in that one run.\n",
        super::written_by(),
        c.seconds
    )?;
    writeln!(
        md,
        "- Machine: {}; adapter: {}",
        crate::cli::machine_line(),
        c.adapter
    )?;
    writeln!(
        md,
        "- Light fields rendered by the {} (`--lf-device {}`), their DRRs scored where they are \
         rendered; the ray-march on the adapter, scored there (GPU reduction).",
        c.lf_renderer, a.lf_device
    )?;
    writeln!(
        md,
        "- Command: `lfdrr experiment registration --ct {} --downsample {} --space {} --methods {} --sample {} --pixels {} --targets {} --raymarch-targets {} --starts {} --views {} --similarity {} --photons {} --gain {} --offset {} --landscape-steps {} --seed {} --lf-device {}`",
        a.ct.display(),
        a.downsample,
        a.space,
        a.methods,
        a.sample,
        a.pixels,
        a.targets,
        a.raymarch_targets,
        a.starts,
        a.views,
        a.similarity,
        a.photons,
        a.gain,
        a.offset,
        a.landscape_steps,
        a.seed,
        a.lf_device
    )?;
    writeln!(
        md,
        "- CT: {:?} voxels of {:?} mm for the X-rays (exact renderer, piecewise-constant voxels); \
         {:?} voxels of {:?} mm (in-plane average) for the ray-march (h = {} voxel) and the bakes.",
        c.full.dims, c.full.spacing_mm, c.vol.dims, c.vol.spacing_mm, a.step
    )?;
    writeln!(
        md,
        "- Space `{}`: pd_max {:?} mm, tau {} deg. Detector {}² over {:?} mm at the isocenter, \
         SAD {} mm, SID 1600 mm; levels 4, 2, 1 ({}², {}², {}²). Views: gantry 0 (and 90 for \
         two views), one pose.",
        a.space,
        c.space.pd_max_mm,
        c.space.tau_deg,
        a.pixels,
        c.space.field_mm,
        c.space.d_si_mm,
        a.pixels / 4,
        a.pixels / 2,
        a.pixels
    )?;
    writeln!(
        md,
        "- X-rays: {}; targets: random rotations up to 3 deg (angle) and translations up to 40% \
         of pd_max; starts: D deg and D mm away in random directions, inside the space.",
        xray_description(a)
    )?;
    writeln!(
        md,
        "- Registration: {} (Nelder-Mead, argmin), mTRE over a 9-point 100 mm cube about the \
         isocenter; mPD (mean projection distance: the in-plane error, what one view \
         determines) over the same points and the first view's source. Success: mTRE < 1 mm \
         (and < 2 mm).",
        c.measure.name().to_uppercase()
    )?;
    for n in c.bake_notes {
        writeln!(md, "- Field: {n}")?;
    }
    Ok(())
}

/// The table of every method, view count and start distance.
fn md_registrations(md: &mut String, c: &Context2) -> Result<()> {
    writeln!(md, "\n## Registration\n")?;
    writeln!(
        md,
        "| method | views | start | n | < 1 mm | < 2 mm | mTRE mean | median | p95 | mPD median | rot err (deg) | trans err (mm) | DRRs / reg | s / reg | converged |"
    )?;
    writeln!(
        md,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )?;
    let groups = groups(c.rows);
    let group = |m: &str, v: usize, s: f64| group_rows(c.rows, m, v, s);
    for (m, v, s) in &groups {
        let g = group(m, *v, *s);
        let mtre: Vec<f64> = g.iter().map(|r| r.mtre).collect();
        let n = g.len();
        let ok1 = g.iter().filter(|r| r.mtre < 1.0).count();
        let ok2 = g.iter().filter(|r| r.mtre < 2.0).count();
        writeln!(
            md,
            "| {m} | {v} | {s} | {n} | {ok1}/{n} | {ok2}/{n} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.0} | {:.1} | {}/{n} |",
            mean(&mtre),
            percentile(&mtre, 0.5),
            percentile(&mtre, 0.95),
            percentile(&g.iter().map(|r| r.mpd).collect::<Vec<_>>(), 0.5),
            mean(&g.iter().map(|r| r.rot_err_deg).collect::<Vec<_>>()),
            mean(&g.iter().map(|r| r.trans_err_mm).collect::<Vec<_>>()),
            mean(&g.iter().map(|r| r.drrs as f64).collect::<Vec<_>>()),
            mean(&g.iter().map(|r| r.seconds).collect::<Vec<_>>()),
            g.iter().filter(|r| r.converged).count()
        )?;
    }
    Ok(())
}

/// Each field against the ray-march on the same targets and starts.
fn md_against_raymarch(md: &mut String, c: &Context2) -> Result<()> {
    let groups = groups(c.rows);
    let group = |m: &str, v: usize, s: f64| group_rows(c.rows, m, v, s);
    // Against the ray-march on the same targets.
    writeln!(
        md,
        "\n## Against the ray-march (the same targets and starts)\n"
    )?;
    writeln!(
        md,
        "| method | views | start | targets | median mTRE | ray-march median | difference | wall time ratio (ray-march / method) |"
    )?;
    writeln!(md, "|---|---|---|---|---|---|---|---|")?;
    let rm_label = Method::Raymarch.label();
    for (m, v, s) in &groups {
        if *m == rm_label {
            continue;
        }
        let rm = group(&rm_label, *v, *s);
        if rm.is_empty() {
            continue;
        }
        let ids: Vec<usize> = rm.iter().map(|r| r.target).collect();
        let mut me = group(m, *v, *s);
        me.retain(|r| ids.contains(&r.target));
        let (a_med, b_med) = (
            percentile(&me.iter().map(|r| r.mtre).collect::<Vec<_>>(), 0.5),
            percentile(&rm.iter().map(|r| r.mtre).collect::<Vec<_>>(), 0.5),
        );
        let ratio = mean(&rm.iter().map(|r| r.seconds).collect::<Vec<_>>())
            / mean(&me.iter().map(|r| r.seconds).collect::<Vec<_>>());
        writeln!(
            md,
            "| {m} | {v} | {s} | {} | {a_med:.3} | {b_med:.3} | {:+.3} | {ratio:.1}x |",
            ids.len(),
            a_med - b_med
        )?;
    }
    Ok(())
}

/// The landscapes' local maxima and their difference to the ray-march's.
fn md_landscapes(md: &mut String, a: &RegistrationArgs, c: &Context2) -> Result<()> {
    let rm_label = Method::Raymarch.label();
    if !c.landscapes.is_empty() {
        writeln!(md, "\n## Similarity landscapes\n")?;
        writeln!(
            md,
            "One view, through the identity pose, each degree of freedom over +-10 (mm or deg), \
             {} steps; poses a field cannot serve are left out. Local maxima: interior points above \
             both neighbours within +-5; RMS: difference to the ray-march's profile where both \
             exist. Plot: `tools/plot_registration.py` -> docs/results/registration.png.\n",
            a.landscape_steps
        )?;
        writeln!(md, "| method | measure | local maxima within +-5 (rx ry rz tx ty tz) | extra maxima vs ray-march | RMS difference to ray-march |")?;
        writeln!(md, "|---|---|---|---|---|")?;
        for m in c.methods {
            for ms in [Measure::Ncc, Measure::Gc] {
                let mut counts = Vec::new();
                let (mut extra, mut d2, mut n) = (0usize, 0.0, 0usize);
                for dof in 0..6 {
                    let find = |label: &str| {
                        c.landscapes
                            .iter()
                            .find(|l| l.method == label && l.measure == ms && l.dof == dof)
                    };
                    let Some(l) = find(&m.label()) else { continue };
                    let maxima = local_maxima(&l.xs, &l.profile);
                    counts.push(maxima.len().to_string());
                    if let Some(rm) = find(&rm_label) {
                        let rm_max = local_maxima(&rm.xs, &rm.profile);
                        extra += maxima
                            .iter()
                            .filter(|x| !rm_max.iter().any(|y| (*x - y).abs() <= 0.5 + 1e-9))
                            .count();
                        for (a, b) in l.profile.iter().zip(&rm.profile) {
                            if a.is_finite() && b.is_finite() {
                                d2 += (a - b) * (a - b);
                                n += 1;
                            }
                        }
                    }
                }
                writeln!(
                    md,
                    "| {} | {} | {} | {} | {:.2e} |",
                    m.label(),
                    ms.name(),
                    counts.join(" "),
                    extra,
                    (d2 / n.max(1) as f64).sqrt()
                )?;
            }
        }
    }
    Ok(())
}

/// How the experiment's X-rays are made ([`RegistrationArgs::xray_model`]).
enum XraySource<'a> {
    /// The water model's WEPL through the exact renderer, noise, gain and offset.
    Simple {
        exact: &'a ExactRenderer,
        exposure: Exposure,
    },
    /// A spectrum's line integral through the water and bone of the CT under another HU
    /// calibration, then every effect of [`Simulation::realistic`].
    Realistic {
        parts: BeamProjector<ExactRenderer>,
        simulation: Simulation,
    },
}

impl<'a> XraySource<'a> {
    fn new(a: &RegistrationArgs, full: &Volume, exact: &'a ExactRenderer) -> Result<Self> {
        if a.xray_model == "simple" {
            let exposure = Exposure {
                photons: a.photons,
                gain: a.gain,
                offset: a.offset,
                mu_water: lfdrr::physics::MU_WATER_DEFAULT,
            };
            exposure.check()?;
            return Ok(XraySource::Simple { exact, exposure });
        }
        let calibration = lfdrr::physics::HuCalibration::parse(&a.xray_hu_table)?;
        let ct = full.clone().with_calibration(calibration);
        let spectrum = lfdrr::physics::Spectrum::parse(&a.xray_spectrum)?;
        let beam = Beam::new(lfdrr::physics::MU_WATER_DEFAULT, None, Some(spectrum), None)?;
        let parts = DensityPart::for_beam(&beam)
            .into_iter()
            .map(|p| ExactRenderer::of_part(&ct, p))
            .collect();
        let map = std::sync::Arc::new(lfdrr::render::materials::beam_map(&beam, &ct));
        let simulation = Simulation {
            photons: a.photons,
            gain: a.gain,
            offset: a.offset,
            ..Simulation::realistic()
        };
        simulation.check()?;
        Ok(XraySource::Realistic {
            parts: BeamProjector::new(&beam, parts, map),
            simulation,
        })
    }

    /// The X-ray of `g` at `pose` (in that view's frame) as the registration reads it: a line
    /// integral, by -ln(I / I0).
    fn xray(&self, g: &BeamGeometry, pose: &Pose, rng: &mut SplitMix) -> Result<Image> {
        let (cols, rows) = (g.detector.cols, g.detector.rows);
        let (pixels, i0) = match self {
            XraySource::Simple { exact, exposure } => {
                let wepl = exact.render(&g.ray_fan(pose));
                (exposure.read(&wepl, rng), Some(exposure.i0()))
            }
            XraySource::Realistic { parts, simulation } => {
                let line = parts.project(g, std::slice::from_ref(pose))?;
                let sim = Simulation {
                    seed: (rng.next_f64() * 2f64.powi(53)) as u64,
                    ..*simulation
                };
                let px = sim.read(&line, cols as usize, rows as usize, g.detector.pitch_mm)?;
                // The flat field and the scatter are not known: I0 from the background.
                (px, None)
            }
        };
        let mut img = Image { cols, rows, pixels };
        to_line_integral(&mut img, XrayQuantity::Intensity { i0 }, "xray")?;
        Ok(img)
    }
}

/// The X-rays' model in words, for the log and the report.
fn xray_description(a: &RegistrationArgs) -> String {
    if a.xray_model == "simple" {
        return format!(
            "intensity = {} x Poisson({} exp(-mu W)) + {}, the water model's WEPL W by the exact \
             renderer, converted by -ln(I / I0) with the flat field I0 = {}",
            a.gain,
            a.photons,
            a.offset,
            a.gain * a.photons + a.offset
        );
    }
    let s = Simulation::realistic();
    format!(
        "the {} spectrum's -ln(I/I0) through water and bone (energy-integrating detector) by the \
         exact renderer of the full CT read under the `{}` HU calibration (the DRRs: the water \
         model under `water`), then a focal-spot blur of sigma {} mm and a detector blur of {} mm \
         at the detector, scatter {} of the primary low-passed over {} mm, Poisson noise of {} \
         photons per unattenuated pixel, a {}% flat field, gain {} and offset {} \
         (`Simulation::realistic`); converted by -ln(I / I0) with I0 estimated as the 99.5th \
         percentile (neither the flat field nor the scatter given)",
        a.xray_spectrum,
        a.xray_hu_table,
        s.focal_blur_mm,
        s.detector_blur_mm,
        s.scatter_to_primary,
        s.scatter_width_mm,
        a.photons,
        100.0 * s.flat_field,
        a.gain,
        a.offset
    )
}
