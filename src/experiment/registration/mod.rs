//! `lfdrr experiment registration`: does a light field register as well as the ray-march it
//! replaces (thesis ch. 1: "the similarity function of a registration performed with a set of
//! DRRs rendered using the light field technique should not be significantly different")?
//!
//! Targets are random poses inside the projection space; their X-rays come from the **exact**
//! renderer on the full-resolution CT (piecewise-constant Siddon: another model than the
//! trilinear ray-march that bakes the fields, which run on the in-plane downsampled CT), then
//! the realistic effects of [`Simulation`] (or the simple model: noise, gain, offset). Each
//! method registers each target from the same starts, placed by the standard protocol
//! ([`crate::register::protocol`]: initial mTREs spread evenly over `(0, max]`), one view
//! (gantry 0) and two (gantry 0 and 90). The report ([`report`])
//! gives per method the success rates, the capture range and the final mTREs, each light field
//! paired against each ray-march on the same targets and starts (bootstrap intervals), per-DRR
//! time beside the wall time; and 1-D similarity landscapes through a true pose.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use serde::Deserialize;

pub mod report;

use self::report::{Landscape, Report, Row, Slice};
use super::{list, Hooks};
use crate::geometry::space::{ProjectionSpace, SplitMix};
use crate::geometry::{BeamGeometry, Detector, Frame, Pose};
use crate::lightfield::bake::{BakeCt, BakeOptions, BAKE_TEXELS};
use crate::lightfield::parameterization::Parameterization;
use crate::lightfield::parameterization::PlannedLayout;
use crate::lightfield::plan::{ct_z_range_beam, parse_bytes};
use crate::lightfield::render::Renderers;
use crate::lightfield::session::{DeviceChoice, FieldSession};
use crate::physics::{Beam, Material};
use crate::register::protocol::starts_by_mtre;
use crate::register::similarity::{score_cpu, GpuSimilarity, Measure, Target};
use crate::register::simulate::{Exposure, Simulation};
use crate::register::xray::{to_line_integral, Image, XrayQuantity};
use crate::register::{self as reg, mtre_points, pose_in_view, Gpu, Options, View};
use crate::render::exact::ExactRenderer;
use crate::render::materials::{beam_map, BeamProjector};
use crate::render::projector::{Projector, Raymarch};
use crate::render::raymarch::{
    GpuRaymarcher, GpuVolume, TexelFormat, RAYMARCH_TEXELS, STEP_DEFAULT_VOX,
};
use crate::render::DensityPart;
use crate::request::Fallback;
use crate::volume::Volume;
use crate::{Error, Result};
use glam::DVec3;

/// The experiment's options: what `lfdrr experiment registration` takes as flags and
/// `lfdrr.experiments.registration` as keywords (each flag's help says more). Lists are comma
/// separated, as on the command line; every option is checked by [`Setup::parse`].
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    pub ct: PathBuf,
    /// In-plane averaging of the CT for the ray-march and the bakes (the X-rays use the CT as
    /// it is).
    pub downsample: usize,
    /// Projection space of the fields and of the targets (`reference`, `quality-test` or a
    /// TOML file).
    pub space: String,
    /// Methods: `raymarch`, `raymarch:FORMAT:STEP`, `2pp:BUDGET`, `dpp:BUDGET`,
    /// `dpp-equal-area:BUDGET`.
    pub methods: String,
    /// Sample type of the fields.
    pub sample: String,
    /// Detector pixels (square) over the space's field.
    pub pixels: u32,
    /// Random target poses (every method registers every one).
    pub targets: usize,
    /// Starts per target, their initial mTREs spread evenly over `(0, start_mtre_max]`.
    pub starts: usize,
    /// The largest initial mTRE of the starts, mm.
    pub start_mtre_max: f64,
    /// View counts (1: gantry 0; 2: gantry 0 and 90).
    pub views: String,
    /// Similarity of the registrations (`ncc` or `gc`).
    pub similarity: String,
    /// The beam the DRRs simulate: `xray` (water and bone) or `water`.
    pub drr_beam: String,
    /// How the X-rays are simulated: `realistic` or `simple`.
    pub xray_model: String,
    /// The realistic X-rays' tube spectrum (a built-in or a CSV file).
    pub xray_spectrum: String,
    /// The realistic X-rays' HU calibration.
    pub xray_hu_table: String,
    /// Photons per unattenuated pixel of the X-rays (Poisson noise).
    pub photons: f64,
    /// Detector gain of the X-rays (intensity = gain * counts + offset).
    pub gain: f64,
    /// Detector offset of the X-rays.
    pub offset: f64,
    /// Steps of each landscape profile over +-10 mm / +-10 deg (0: none).
    pub landscape_steps: usize,
    /// Steps of each 2-D landscape slice per parameter (0: none).
    pub landscape_2d_steps: usize,
    /// Targets the 2-D landscape slices go through.
    pub landscape_poses: usize,
    /// The 2-D slices' CSV.
    pub landscapes_2d_csv: PathBuf,
    /// Bootstrap resamples of each paired comparison's interval.
    pub bootstrap: usize,
    pub seed: u64,
    /// Ray-march step of the bakes, voxels.
    pub step: f32,
    /// Where the light fields are rendered and scored: `auto`, `gpu` or `cpu`.
    #[serde(deserialize_with = "super::parsed")]
    pub lf_device: DeviceChoice,
    /// Where the fields are baked (kept and reused by a rerun of the same settings).
    pub work_dir: PathBuf,
    /// Markdown report.
    pub out: PathBuf,
    /// One row per registration.
    pub csv: PathBuf,
    /// The landscape profiles' CSV.
    pub landscapes_csv: PathBuf,
    /// The report's first line: what wrote it, when, which build.
    pub written_by: String,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            ct: PathBuf::new(),
            downsample: 2,
            space: "reference".into(),
            methods: DEFAULT_METHODS.into(),
            sample: "f16".into(),
            pixels: 256,
            targets: 10,
            starts: 10,
            start_mtre_max: 20.0,
            views: "1,2".into(),
            similarity: "gc".into(),
            drr_beam: "xray".into(),
            xray_model: "realistic".into(),
            xray_spectrum: "70kvp".into(),
            xray_hu_table: "bilinear".into(),
            photons: 1e4,
            gain: 0.8,
            offset: 40.0,
            landscape_steps: 81,
            landscape_2d_steps: 15,
            landscape_poses: 3,
            landscapes_2d_csv: "docs/results/registration-landscapes-2d.csv".into(),
            bootstrap: 2000,
            seed: 7,
            step: STEP_DEFAULT_VOX,
            lf_device: DeviceChoice::Auto,
            work_dir: "target/registration".into(),
            out: "docs/results/registration.md".into(),
            csv: "docs/results/registration.csv".into(),
            landscapes_csv: "docs/results/registration-landscapes.csv".into(),
            written_by: super::written_by("crate::experiment::registration"),
        }
    }
}

/// The methods of [`Config::default`].
pub const DEFAULT_METHODS: &str =
    "raymarch:r16float:1,2pp:32MiB,2pp:128MiB,dpp-equal-area:32MiB,dpp-equal-area:128MiB";

/// One method of the experiment.
#[derive(Clone, Debug, PartialEq)]
pub enum Method {
    Raymarch {
        format: TexelFormat,
        step_vox: f32,
    },
    Field {
        param: Parameterization,
        budget: u64,
    },
}

impl Method {
    /// `raymarch`, `raymarch:FORMAT:STEP` or `PARAM:BUDGET`.
    pub fn parse(s: &str) -> Result<Self> {
        let bad = |why: &str| {
            let reason = format!("`{s}`: raymarch[:FORMAT:STEP] or PARAM:BUDGET{why}");
            Error::param("methods", reason)
        };
        if s == "raymarch" {
            return Ok(Method::Raymarch {
                format: RAYMARCH_TEXELS,
                step_vox: STEP_DEFAULT_VOX,
            });
        }
        if let Some(rest) = s.strip_prefix("raymarch:") {
            let (format, step) = rest.split_once(':').ok_or_else(|| bad(""))?;
            let format = match format {
                "r16float" => TexelFormat::R16Float,
                "r32float" => TexelFormat::R32Float,
                _ => return Err(bad(": texels r16float or r32float")),
            };
            let step_vox: f32 = step.parse().map_err(|_| bad(": a step in voxels"))?;
            if !(step_vox > 0.0 && step_vox.is_finite()) {
                return Err(bad(": a step > 0 voxels"));
            }
            return Ok(Method::Raymarch { format, step_vox });
        }
        let (param, budget) = s.split_once(':').ok_or_else(|| bad(""))?;
        let why = |e: Error| bad(&format!(" ({e})"));
        Ok(Method::Field {
            param: param.parse().map_err(why)?,
            budget: parse_bytes(budget).map_err(why)?,
        })
    }

    pub fn label(&self) -> String {
        match self {
            Method::Raymarch { format, step_vox } => {
                format!("ray-march {} h {step_vox}", format.name())
            }
            Method::Field { param, budget } => {
                format!("{} {} MiB", param.name().to_uppercase(), budget >> 20)
            }
        }
    }

    pub fn is_raymarch(&self) -> bool {
        matches!(self, Method::Raymarch { .. })
    }
}

/// The experiment's parsed options (what the report states besides the flags).
pub struct Setup {
    pub space: ProjectionSpace,
    pub methods: Vec<Method>,
    pub view_counts: Vec<usize>,
    pub measure: Measure,
    /// The DRRs' beam.
    pub beam: Beam,
    pub levels: Vec<u32>,
}

impl Setup {
    /// Checks every option of `a` (the one validation of every front end).
    pub fn parse(a: &Config) -> Result<Self> {
        let view_counts = list(&a.views, |s| match s.parse::<usize>() {
            Ok(v @ (1 | 2)) => Ok(v),
            _ => Err(Error::param("views", format!("`{s}`: 1 or 2"))),
        })?;
        if a.targets == 0 || a.starts == 0 {
            return Err(Error::param("targets", "targets and starts: at least 1"));
        }
        if !(a.start_mtre_max > 0.0 && a.start_mtre_max.is_finite()) {
            let reason = format!("{}: a distance > 0 mm", a.start_mtre_max);
            return Err(Error::param("start_mtre_max", reason));
        }
        let beam = match a.drr_beam.as_str() {
            "xray" => {
                let spectrum = crate::physics::Spectrum::parse(&a.xray_spectrum)?;
                Beam::new(crate::physics::MU_WATER_DEFAULT, None, Some(spectrum), None)?
            }
            "water" => Beam::new(crate::physics::MU_WATER_DEFAULT, None, None, None)?,
            other => {
                let reason = format!("`{other}`: xray or water");
                return Err(Error::param("drr_beam", reason));
            }
        };
        if !matches!(a.xray_model.as_str(), "realistic" | "simple") {
            let reason = format!("`{}`: realistic or simple", a.xray_model);
            return Err(Error::param("xray_model", reason));
        }
        let measure: Measure = a.similarity.parse()?;
        Ok(Setup {
            space: ProjectionSpace::load(&a.space)?,
            methods: list(&a.methods, Method::parse)?,
            view_counts,
            measure,
            beam,
            levels: Options::for_detector(measure, a.pixels, a.pixels).levels,
        })
    }
}

/// What one run gave: a row per registration (the report's CSV) and its wall time.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Outcome {
    pub rows: Vec<Row>,
    pub seconds: f64,
}

/// Runs the experiment on `ctx`'s adapter and writes its report and CSVs (the paths of `a`).
pub fn run(ctx: &crate::gpu::GpuContext, a: &Config, hooks: &Hooks) -> Result<Outcome> {
    let t_all = Instant::now();
    let setup = Setup::parse(a)?;
    let sample_type: crate::lightfield::store::SampleType = a.sample.parse()?;
    let (full, vol) = load_ct(a, hooks)?;
    let max_views = *setup.view_counts.iter().max().unwrap_or(&1);
    let geos = geometries(a, &setup.space, &vol, max_views)?;
    let adapter = ctx.adapter_line();
    hooks.say(format!("  adapter: {adapter}"));
    let (dev, q) = (&ctx.device, &ctx.queue);
    let sim = GpuSimilarity::new(dev)?;
    let gpu = Gpu {
        device: dev,
        queue: q,
        similarity: &sim,
        between: None,
    };
    let renderers = Renderers::default();
    let baking = Baking::new(a, hooks, ctx, &vol, &setup, sample_type, &renderers);
    let (sessions, bake_notes) = baking.fields(&setup.methods, &geos)?;
    let marches = Marches::upload(ctx, &vol, &setup)?;

    // Targets and their X-rays (exact renderer, full-resolution CT), and the starts.
    let exact = ExactRenderer::new(&full);
    let mut rng = SplitMix(a.seed);
    hooks.say(format!("  X-rays: {}", report::xray_description(a)));
    let xray_source = XraySource::new(a, &full, &exact)?;
    let xray_of = |pose: &Pose, rng: &mut SplitMix| -> Result<Vec<Image>> {
        geos.iter()
            .map(|g| {
                let p = pose_in_view(pose, &g.beam_from_beam(&geos[0]));
                xray_source.xray(g, &p, rng)
            })
            .collect()
    };
    let targets = make_targets(a.targets, &setup.space, &xray_of, &mut rng, hooks)?;
    let points = mtre_points(100.0);
    let start_of: Vec<Vec<Pose>> = (targets.iter())
        .map(|(truth, _)| starts_by_mtre(truth, &points, a.start_mtre_max, a.starts, &mut rng))
        .collect();
    let map = Arc::new(beam_map(&setup.beam, &vol));
    let projectors_of = |mi: usize| -> Result<Vec<Box<dyn Projector + '_>>> {
        let m = &setup.methods[mi];
        match m {
            Method::Raymarch { .. } => Ok(marches.projectors(ctx, m, &setup.beam, &map, &geos)),
            Method::Field { .. } => (sessions[mi].iter())
                .map(|s| field_projector(s, ctx, &setup.beam))
                .collect(),
        }
    };
    let trials = Trials {
        a,
        hooks,
        setup: &setup,
        gpu,
        geos: &geos,
        targets: &targets,
        start_of: &start_of,
    };
    let rows = trials.register(&projectors_of)?;
    let landscapes = match a.landscape_steps >= 3 {
        // One view, through the identity pose (every profile stays inside the space).
        true => {
            let xray = xray_of(&Pose::IDENTITY, &mut rng)?.remove(0);
            landscapes(
                &setup.methods,
                &projectors_of,
                &geos[0],
                &xray,
                a.landscape_steps,
                hooks,
            )?
        }
        false => Vec::new(),
    };
    let slices =
        SlicePlan::of(a, hooks, &geos[0], &targets).slices(&setup.methods, &projectors_of)?;
    let seconds = t_all.elapsed().as_secs_f64();
    report::write(
        a,
        hooks,
        &Report {
            setup: &setup,
            vol: &vol,
            full: &full,
            geo: &geos[0],
            adapter: &adapter,
            lf_renderer: a.lf_device.resolve_for(dev).describe(),
            rows: &rows,
            landscapes: &landscapes,
            slices: &slices,
            bake_notes: &bake_notes,
            seconds,
        },
    )?;
    Ok(Outcome { rows, seconds })
}

/// The CT as it is (for the X-rays) and averaged in-plane (for the ray-marches and bakes).
fn load_ct(a: &Config, hooks: &Hooks) -> Result<(Volume, Volume)> {
    let full = crate::volume::load(&a.ct)?;
    let vol = full.averaged_in_plane(a.downsample)?;
    hooks.say(format!(
        "registration: {} ({:?} voxels; ray-march and bakes at {:?} voxels of {:?} mm)",
        a.ct.display(),
        full.dims,
        vol.dims,
        vol.spacing_mm
    ));
    Ok((full, vol))
}

/// The views' geometries: gantry 0 (and 90), the space's source distance and field.
fn geometries(
    a: &Config,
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

/// A field's projector of the DRRs' beam (the WEPL, or the beam's line integral from a field
/// of two materials).
fn field_projector<'a>(
    s: &'a FieldSession,
    ctx: &'a crate::gpu::GpuContext,
    beam: &Beam,
) -> Result<Box<dyn Projector + 'a>> {
    let (dev, q) = (&ctx.device, &ctx.queue);
    Ok(match beam.two_materials() {
        true => Box::new(s.beam_projector(dev, q, beam, Fallback::Refuse)?),
        false => Box::new(s.projector(dev, q)),
    })
}

/// Each ray-march method's pipeline and CT parts on the device (the whole density, or the
/// water and bone parts for a beam through two materials).
struct Marches {
    /// Per ray-march method, in the order of the methods.
    sets: Vec<(Method, GpuRaymarcher, Vec<GpuVolume>)>,
}

impl Marches {
    fn upload(ctx: &crate::gpu::GpuContext, vol: &Volume, setup: &Setup) -> Result<Self> {
        let (dev, q) = (&ctx.device, &ctx.queue);
        let mut sets = Vec::new();
        for m in setup.methods.iter().filter(|m| m.is_raymarch()) {
            let Method::Raymarch { format, .. } = *m else {
                continue;
            };
            let march = GpuRaymarcher::new(dev, GpuRaymarcher::preferred_sampling(dev, format))?;
            let volumes = (DensityPart::for_beam(&setup.beam).into_iter())
                .map(|part| GpuVolume::upload_part(dev, q, vol, part, format, true))
                .collect::<crate::Result<Vec<_>>>()?;
            sets.push((m.clone(), march, volumes));
        }
        Ok(Marches { sets })
    }

    /// Ray-march method `m`'s projector per view.
    fn projectors<'a>(
        &'a self,
        ctx: &'a crate::gpu::GpuContext,
        m: &Method,
        beam: &Beam,
        map: &Arc<crate::physics::beam::BeamMap>,
        geos: &[BeamGeometry],
    ) -> Vec<Box<dyn Projector + 'a>> {
        let (_, march, volumes) = (self.sets.iter())
            .find(|(k, _, _)| k == m)
            .expect("every ray-march method is uploaded");
        let Method::Raymarch { step_vox, .. } = *m else {
            unreachable!("a ray-march method")
        };
        let one = |volume| Raymarch::new(&ctx.device, &ctx.queue, march, volume, step_vox);
        (geos.iter())
            .map(|_| -> Box<dyn Projector + 'a> {
                match beam.two_materials() {
                    true => Box::new(BeamProjector::new(
                        beam,
                        volumes.iter().map(one).collect(),
                        map.clone(),
                    )),
                    false => Box::new(one(&volumes[0])),
                }
            })
            .collect()
    }
}

/// What the fields are baked from and with.
struct Baking<'a> {
    a: &'a Config,
    hooks: &'a Hooks,
    ctx: &'a crate::gpu::GpuContext,
    vol: &'a Volume,
    space: &'a ProjectionSpace,
    sample_type: crate::lightfield::store::SampleType,
    renderers: &'a Renderers,
    /// Fields of water and bone (the DRRs' beam needs both).
    two_materials: bool,
}

impl<'a> Baking<'a> {
    fn new(
        a: &'a Config,
        hooks: &'a Hooks,
        ctx: &'a crate::gpu::GpuContext,
        vol: &'a Volume,
        setup: &'a Setup,
        sample_type: crate::lightfield::store::SampleType,
        renderers: &'a Renderers,
    ) -> Self {
        Baking {
            a,
            hooks,
            ctx,
            vol,
            space: &setup.space,
            sample_type,
            renderers,
            two_materials: setup.beam.two_materials(),
        }
    }

    /// Per method, one field session per view frame (none for the ray-march), and a note of
    /// each field: baked once, kept by a rerun of the same settings.
    fn fields(
        &self,
        methods: &[Method],
        geos: &[BeamGeometry],
    ) -> Result<(Vec<Vec<FieldSession>>, Vec<String>)> {
        let a = self.a;
        std::fs::create_dir_all(&a.work_dir).map_err(|e| Error::io(&a.work_dir, e))?;
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let needs_bake = methods.iter().any(|m| !m.is_raymarch());
        // The CT as `lfdrr bake` uploads it (its texels, and the bone part for two materials).
        let uploaded = needs_bake
            .then(|| -> Result<_> {
                let gv = GpuVolume::upload_part(
                    dev,
                    q,
                    self.vol,
                    DensityPart::Whole,
                    BAKE_TEXELS,
                    true,
                )?;
                let bone = (self.two_materials)
                    .then(|| {
                        let part = DensityPart::Of(Material::Bone);
                        GpuVolume::upload_part(dev, q, self.vol, part, BAKE_TEXELS, true)
                    })
                    .transpose()?;
                Ok((gv, bone))
            })
            .transpose()?;
        let mut sessions: Vec<Vec<FieldSession>> = Vec::new();
        let mut bake_notes = Vec::new();
        for m in methods {
            let mut per_view = Vec::new();
            if let (Method::Field { param, budget }, Some((gv, bone))) = (m, &uploaded) {
                for geo in geos {
                    let (s, note) = self.field(m, (*param, *budget), geo, gv, bone.as_ref())?;
                    self.hooks.say(format!("  {note}"));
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
        (param, budget): (Parameterization, u64),
        geo: &BeamGeometry,
        gv: &GpuVolume,
        bone: Option<&GpuVolume>,
    ) -> Result<(FieldSession, String)> {
        let (a, vol) = (self.a, self.vol);
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let opts = BakeOptions {
            sample_type: self.sample_type,
            step_vox: a.step,
            progress: self.hooks.progress.clone(),
            cancel: self.hooks.cancel.clone(),
            mode: crate::lightfield::store::StoreMode::Resume,
            ..Default::default()
        };
        let frame = Frame::of(geo);
        let materials = if bone.is_some() { "-water-bone" } else { "" };
        let path = a.work_dir.join(format!(
            "{param}-{}MiB-g{:.0}{materials}.zarr",
            budget >> 20,
            geo.gantry_deg
        ));
        let t = Instant::now();
        let mut ct = BakeCt::new(vol, gv, &frame);
        if let Some(bone) = bone {
            ct = ct.with_bone(bone);
        }
        let sb = self.sample_type.bytes() as u64;
        let z_range = ct_z_range_beam(vol, &frame.ct_from_beam());
        let plan = PlannedLayout::plan(param, self.space, z_range, budget, sb)?;
        self.hooks.say(&plan.candidates);
        let layout = plan.layout;
        let sampling = GpuRaymarcher::preferred_sampling(dev, BAKE_TEXELS);
        // Kept only when the store holds these settings (CT, space, planned layout, sample
        // type, step, materials: the store's own resume check); baked anew otherwise.
        let report = match layout.bake(dev, q, sampling, &ct, &path, &opts) {
            Err(e @ crate::Error::Format { .. }) => {
                self.hooks.say(format!("  {e}; baking it anew"));
                let anew = BakeOptions {
                    mode: crate::lightfield::store::StoreMode::Overwrite,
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
            "{} gantry {:.0}: {} samples{}, {baked}, {:.0} s",
            m.label(),
            geo.gantry_deg,
            s.total_samples,
            if bone.is_some() {
                " (water and bone)"
            } else {
                ""
            },
            t.elapsed().as_secs_f64()
        );
        Ok((s, note))
    }
}

/// A target pose and its X-ray per view.
type TargetXrays = (Pose, Vec<Image>);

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

/// `n` random targets inside the space (rotations up to 3 deg, translations up to 40% of
/// pd_max) with their X-rays.
fn make_targets(
    n: usize,
    space: &ProjectionSpace,
    xray_of: &dyn Fn(&Pose, &mut SplitMix) -> Result<Vec<Image>>,
    rng: &mut SplitMix,
    hooks: &Hooks,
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
    hooks.say(format!(
        "  {} targets and their X-rays in {:.1} s",
        targets.len(),
        t.elapsed().as_secs_f64()
    ));
    Ok(targets)
}

/// Method `i`'s projector per view.
type ProjectorsOf<'p> = dyn Fn(usize) -> Result<Vec<Box<dyn Projector + 'p>>> + 'p;

/// The registrations to run: every method, view count, target and start.
struct Trials<'a> {
    a: &'a Config,
    hooks: &'a Hooks,
    setup: &'a Setup,
    gpu: Gpu<'a>,
    geos: &'a [BeamGeometry],
    targets: &'a [TargetXrays],
    start_of: &'a [Vec<Pose>],
}

impl Trials<'_> {
    /// Every registration's row (the CSV rewritten as they come: a run cut short still leaves
    /// its rows).
    fn register<'p>(&self, projectors_of: &ProjectorsOf<'p>) -> Result<Vec<Row>> {
        let mut rows: Vec<Row> = Vec::new();
        for (mi, m) in self.setup.methods.iter().enumerate() {
            let projectors = projectors_of(mi)?;
            for &nv in &self.setup.view_counts {
                let t = Instant::now();
                for ti in 0..self.targets.len() {
                    for si in 0..self.start_of[ti].len() {
                        self.hooks.cancel.check("the registration experiment")?;
                        rows.push(self.one(m, &projectors[..nv], ti, si)?);
                        report::write_rows(&self.a.csv, &rows)?;
                    }
                }
                let done = &rows[rows.len() - self.targets.len() * self.a.starts..];
                self.hooks.say(format!(
                    "  {} {nv} view(s): {} of {} below 1 mm, {:.1} s",
                    m.label(),
                    done.iter().filter(|r| r.mtre < 1.0).count(),
                    done.len(),
                    t.elapsed().as_secs_f64()
                ));
            }
        }
        Ok(rows)
    }

    /// Method `m` registering target `ti` from its start `si` with `projectors` (one per
    /// view).
    fn one(
        &self,
        m: &Method,
        projectors: &[Box<dyn Projector + '_>],
        ti: usize,
        si: usize,
    ) -> Result<Row> {
        let (truth, xrays) = &self.targets[ti];
        let geos = self.geos;
        let views: Vec<View> = (projectors.iter().enumerate())
            .map(|(v, p)| {
                let (name, xray) = (format!("view {v}"), xrays[v].clone());
                View::new(name, p.as_ref(), geos[v], xray, None, &geos[0])
            })
            .collect::<crate::Result<_>>()?;
        let init = self.start_of[ti][si];
        // A start outside a field's space is moved in, as the report says (and as `lfdrr
        // register`'s default `--fallback clamp` does), not refused.
        let options = Options {
            cancel: self.hooks.cancel.clone(),
            clamp_start: true,
            ..Options::for_detector(self.setup.measure, self.a.pixels, self.a.pixels)
        };
        let out = reg::register(Some(self.gpu), &views, init, &options, &mut |_| {})?;
        let got = Pose::from_array(out.pose);
        let points = mtre_points(100.0);
        Ok(Row {
            method: m.label(),
            views: projectors.len(),
            target: ti,
            start: si,
            mtre_start: init.mtre_mm(truth, &points),
            start_clamped: out.start_clamped.is_some(),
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
    projectors_of: &ProjectorsOf<'p>,
    geo: &BeamGeometry,
    xray: &Image,
    steps: usize,
    hooks: &Hooks,
) -> Result<Vec<Landscape>> {
    let xs: Vec<f64> = (0..steps)
        .map(|i| -10.0 + 20.0 * i as f64 / (steps - 1) as f64)
        .collect();
    let d = geo.detector;
    let targets: Vec<(Measure, Target)> = [Measure::Ncc, Measure::Gc]
        .into_iter()
        .map(|ms| Ok((ms, Target::new(&xray.pixels, None, d.cols, d.rows, ms)?)))
        .collect::<crate::Result<_>>()?;
    let mut landscapes = Vec::new();
    for (mi, m) in methods.iter().enumerate() {
        let p = projectors_of(mi)?.swap_remove(0);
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
        hooks.say(format!(
            "  landscapes of {} in {:.1} s",
            m.label(),
            t.elapsed().as_secs_f64()
        ));
    }
    Ok(landscapes)
}

/// The pairs of degrees of freedom (rx ry rz tx ty tz) of the 2-D slices: the in-plane
/// translations, and three pairs a projection couples or leaves loose.
pub const PAIRS: [(usize, usize); 4] = [(3, 4), (0, 4), (1, 3), (2, 5)];

/// 2-D similarity slices through targets: every pair of [`PAIRS`] over +-10 about each
/// target's true pose, scored against its first view's X-ray.
struct SlicePlan<'a> {
    hooks: &'a Hooks,
    geo: &'a BeamGeometry,
    through: &'a [TargetXrays],
    steps: usize,
}

impl<'a> SlicePlan<'a> {
    /// The slices `a` asks for (none with fewer than 3 steps) through its first targets.
    fn of(a: &Config, hooks: &'a Hooks, geo: &'a BeamGeometry, targets: &'a [TargetXrays]) -> Self {
        let n = match a.landscape_2d_steps >= 3 {
            true => a.landscape_poses.min(targets.len()),
            false => 0,
        };
        SlicePlan {
            hooks,
            geo,
            through: &targets[..n],
            steps: a.landscape_2d_steps,
        }
    }

    fn offsets(&self) -> Vec<f64> {
        let n = self.steps;
        (0..n)
            .map(|i| -10.0 + 20.0 * i as f64 / (n - 1) as f64)
            .collect()
    }

    /// Every method's slices, NCC and GC; poses a field cannot serve are NaN.
    fn slices<'p>(
        &self,
        methods: &[Method],
        projectors_of: &ProjectorsOf<'p>,
    ) -> Result<Vec<Slice>> {
        let mut out = Vec::new();
        for (mi, m) in methods.iter().enumerate() {
            let p = projectors_of(mi)?.swap_remove(0);
            let t = Instant::now();
            for (ti, (truth, xrays)) in self.through.iter().enumerate() {
                for &pair in &PAIRS {
                    out.extend(self.slice(m, p.as_ref(), (ti, truth, &xrays[0]), pair)?);
                }
            }
            self.hooks.say(format!(
                "  2-D slices of {} in {:.1} s",
                m.label(),
                t.elapsed().as_secs_f64()
            ));
        }
        Ok(out)
    }

    /// One pair's slice about target `ti`, for both measures.
    fn slice(
        &self,
        m: &Method,
        p: &dyn Projector,
        (ti, truth, xray): (usize, &Pose, &Image),
        (i, j): (usize, usize),
    ) -> Result<Vec<Slice>> {
        let xs = self.offsets();
        let base = truth.to_array();
        let poses: Vec<Pose> = (0..xs.len() * xs.len())
            .map(|k| {
                let mut v = base;
                v[i] += xs[k % xs.len()];
                v[j] += xs[k / xs.len()];
                Pose::from_array(v)
            })
            .collect();
        let inside: Vec<usize> = (0..poses.len())
            .filter(|&k| p.check(self.geo, &poses[k]).is_ok())
            .collect();
        let sel: Vec<Pose> = inside.iter().map(|&k| poses[k]).collect();
        let mut images = Vec::new();
        for chunk in sel.chunks(16) {
            images.extend(p.project(self.geo, chunk)?);
        }
        let d = self.geo.detector;
        let mut out = Vec::new();
        for measure in [Measure::Ncc, Measure::Gc] {
            let target = Target::new(&xray.pixels, None, d.cols, d.rows, measure)?;
            let scores = score_cpu(&target, &images)?;
            let mut grid = vec![f64::NAN; poses.len()];
            for (k, &at) in inside.iter().enumerate() {
                grid[at] = scores[k];
            }
            out.push(Slice {
                method: m.label(),
                measure,
                target: ti,
                pair: (i, j),
                xs: xs.clone(),
                grid,
            });
        }
        Ok(out)
    }
}

/// How the experiment's X-rays are made ([`Config::xray_model`]).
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
    fn new(a: &Config, full: &Volume, exact: &'a ExactRenderer) -> Result<Self> {
        if a.xray_model == "simple" {
            let exposure = Exposure {
                photons: a.photons,
                gain: a.gain,
                offset: a.offset,
                mu_water: crate::physics::MU_WATER_DEFAULT,
            };
            exposure.check()?;
            return Ok(XraySource::Simple { exact, exposure });
        }
        let calibration = crate::physics::HuCalibration::parse(&a.xray_hu_table)?;
        let ct = full.clone().with_calibration(calibration);
        let spectrum = crate::physics::Spectrum::parse(&a.xray_spectrum)?;
        let beam = Beam::new(crate::physics::MU_WATER_DEFAULT, None, Some(spectrum), None)?;
        let parts = DensityPart::for_beam(&beam)
            .into_iter()
            .map(|p| ExactRenderer::of_part(&ct, p))
            .collect();
        let map = Arc::new(beam_map(&beam, &ct));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_parse_and_name_their_settings() {
        let rm = Method::parse("raymarch").unwrap();
        assert_eq!(
            rm,
            Method::Raymarch {
                format: RAYMARCH_TEXELS,
                step_vox: STEP_DEFAULT_VOX
            }
        );
        let acc = Method::parse("raymarch:r32float:0.25").unwrap();
        assert_eq!(acc.label(), "ray-march r32float h 0.25");
        assert_eq!(Method::parse("2pp:32MiB").unwrap().label(), "2PP 32 MiB");
        for bad in [
            "raymarch:r8:1",
            "raymarch:r32float:-1",
            "raymarch:r32float",
            "2pp",
        ] {
            let e = Method::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{bad}: {e}");
        }
    }
}
