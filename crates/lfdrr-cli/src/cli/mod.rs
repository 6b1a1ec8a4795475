//! Argument definitions (clap) and dispatch. Units are in every `--help`.

mod dataset;
mod demo;
mod field;
mod lab;
mod reference;
mod register;
mod render;
mod serve;

use lab::{bench, experiment, profile};

use std::path::{Path, PathBuf};

use anyhow::Result;
use clap::{Args, Parser, Subcommand, ValueEnum};
use glam::DVec3;

use lfdrr::clinical::plan::PlanBeam;
use lfdrr::geometry::{self, BeamGeometry, Pose};
use lfdrr::physics::Quantity;
use lfdrr::render::projector::Raymarch;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::request::GeometrySpec;
use lfdrr::volume::Volume;

/// `lfdrr --version`: the version (CHANGELOG.md) and the commit the binary was built from.
pub const VERSION: &str = concat!(
    env!("CARGO_PKG_VERSION"),
    " (commit ",
    env!("LFDRR_COMMIT"),
    ")"
);

#[derive(Parser)]
#[command(
    name = "lfdrr",
    version = VERSION,
    about = "Digitally reconstructed radiographs (DRRs) from CT: exact (CPU Siddon) or GPU ray-march",
    long_about = "Digitally reconstructed radiographs (DRRs) from CT.\n\n\
        Frames (DESIGN §2): CT in DICOM LPS mm; beam frame IEC 61217 (origin at the isocenter, z toward \
        the source, x = image right, y = image up); HFS at gantry 0: source anterior, patient left on \
        the image's right, superior at the top. Millimetres and degrees everywhere.\n\n\
        GPU: Vulkan through wgpu (WGPU_BACKEND, WGPU_ADAPTER_NAME honoured); without a GPU install \
        Mesa lavapipe (`apt-get install mesa-vulkan-drivers`)."
)]
pub struct Cli {
    #[command(subcommand)]
    cmd: Command,
}

/// `lfdrr info` flags.
#[derive(Args)]
pub struct InfoArgs {
    /// A baked light field (Zarr store): print its parameterization, space, frame, samples,
    /// materials and the CT and bake it records (no GPU needed).
    #[arg(long = "light-field", visible_alias = "lf")]
    light_field: Option<PathBuf>,
}

#[derive(Subcommand)]
enum Command {
    /// Print the GPU adapter: name, driver, features and the limits lfdrr depends on; with
    /// --lf, what a baked light field holds instead.
    Info(InfoArgs),
    /// Render DRRs of the built-in thorax phantom (no CT needed) with every method, and compare.
    Demo(demo::DemoArgs),
    /// Render DRRs of a CT (NIfTI .nii/.nii.gz, MetaImage .mha/.mhd, or a DICOM series directory).
    Render(render::RenderArgs),
    /// Register one or two X-rays: the patient pose at which DRRs match them.
    Register(register::RegisterArgs),
    /// Speed against error: every method on a CT at the reference geometry; writes a table.
    Bench(bench::BenchArgs),
    /// Where the time goes: per-dispatch setup, submission, GPU time and readback of every stage.
    Profile(profile::ProfileArgs),
    /// Describe a projection space (built-in `reference`, `quality-test`, or a TOML file).
    Space(field::SpaceArgs),
    /// Plan a light field: the layout (2PP planes and steps, DPP steps) minimising eps1 under a
    /// memory budget.
    Plan(field::PlanArgs),
    /// Bake a light field (2PP, DPP or equal-area DPP) of a CT for a projection space into a Zarr
    /// store; with --shard, one share of it; with --finish, finish a sharded bake.
    Bake(field::BakeArgs),
    /// DRRs of many CTs at many poses into one Zarr v3 store (light fields baked or reused per
    /// CT, or the ray-march); resumable.
    Dataset(dataset::DatasetArgs),
    /// Experiments: `view-dependence` (the spread of one pose's DRR across light-field frames),
    /// `registration` (light-field DRRs against ray-marches by the standard protocol).
    Experiment(experiment::ExperimentArgs),
    /// Serve DRRs from baked light fields over HTTP (loopback by default).
    Serve(serve::ServeArgs),
    /// Write the CLI and HTTP references (docs/reference/cli.md, http.md) from the definitions.
    Reference(reference::ReferenceArgs),
}

/// Rendering method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Method {
    /// CPU f64 Siddon over piecewise-constant voxels (the reference).
    Exact,
    /// GPU trilinear ray-march at step `--step` voxels.
    Raymarch,
}

/// How the ray-march samples the volume texture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum SamplingArg {
    /// Hardware trilinear when the adapter can filter the texture, else manual.
    Auto,
    /// Texture-unit trilinear (needs FLOAT32_FILTERABLE for r32float).
    Hardware,
    /// 8 texel loads blended in the shader.
    Manual,
}

/// Texel format of the volume texture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum TexelArg {
    R32float,
    R16float,
}

impl TexelArg {
    /// The format `--texels` names, or `default` where it was not given.
    pub fn or_default(arg: Option<TexelArg>, default: TexelFormat) -> TexelFormat {
        match arg {
            Some(TexelArg::R32float) => TexelFormat::R32Float,
            Some(TexelArg::R16float) => TexelFormat::R16Float,
            None => default,
        }
    }
}

/// Imaging geometry flags shared by render, demo and bench.
#[derive(Args, Clone, Debug)]
pub struct GeometryArgs {
    /// Source-to-isocenter distance (SAD), mm [default: 1000, or the light field's d_si].
    #[arg(long)]
    sad: Option<f64>,
    /// Source-to-detector distance (SID), mm.
    #[arg(long, default_value_t = geometry::SID_DEFAULT_MM)]
    sid: f64,
    /// Detector pixels: COLS[,ROWS].
    #[arg(long, default_value = "512")]
    pixels: String,
    /// Field covered by the detector at the isocenter plane: X[,Y] mm (ignored with --pitch).
    #[arg(long, default_value = "200")]
    field: String,
    /// Pixel pitch at the detector: X[,Y] mm (overrides --field).
    #[arg(long)]
    pitch: Option<String>,
    /// Principal-point offset at the detector: X,Y mm along the image right / up axes.
    #[arg(long)]
    principal_offset: Option<String>,
    /// Gantry angle, degrees (IEC 61217: rotation of source and detector about the fixed Y axis)
    /// [default: 0, or the light field's].
    #[arg(long, allow_hyphen_values = true)]
    gantry: Option<f64>,
    /// Isocenter X,Y,Z in CT (LPS) mm [default: the volume's centre].
    #[arg(long)]
    isocenter: Option<String>,
    /// A DICOM RT Plan: the gantry angle, isocenter and SAD of `--beam` come from it (instead
    /// of --gantry, --isocenter, --sad); a DICOM CT must share its FrameOfReferenceUID.
    #[arg(long, requires = "beam", value_name = "RTPLAN.dcm")]
    plan: Option<PathBuf>,
    /// The plan's beam: its BeamNumber or its BeamName.
    #[arg(long, requires = "plan", value_name = "NUMBER|NAME")]
    beam: Option<String>,
    /// The beam read from --plan (read once per command).
    #[arg(skip)]
    plan_read: std::sync::OnceLock<PlanBeam>,
}

/// The comma-separated items of `s`, each trimmed and parsed by `parse`.
pub fn list<T, E>(s: &str, parse: impl FnMut(&str) -> Result<T, E>) -> Result<Vec<T>, E> {
    s.split(',').map(str::trim).map(parse).collect()
}

/// Parses `A[,B]` into two numbers (B = A when absent).
fn pair(name: &'static str, s: &str) -> Result<[f64; 2]> {
    let v = numbers(name, s)?;
    match v.as_slice() {
        [a] => Ok([*a, *a]),
        [a, b] => Ok([*a, *b]),
        _ => anyhow::bail!("--{name} `{s}`: expected one or two numbers"),
    }
}

fn numbers(name: &'static str, s: &str) -> Result<Vec<f64>> {
    s.split(',')
        .map(|p| {
            let v: f64 = p
                .trim()
                .parse()
                .map_err(|_| anyhow::anyhow!("--{name} `{s}`: `{p}` is not a number"))?;
            anyhow::ensure!(v.is_finite(), "--{name} `{s}`: `{p}` is not finite");
            Ok(v)
        })
        .collect()
}

/// `s` as exactly `N` numbers, else `--{name} `{s}`: expected {what}`.
fn exactly<const N: usize>(name: &'static str, s: &str, what: &str) -> Result<[f64; N]> {
    let v = numbers(name, s)?;
    v.try_into()
        .map_err(|_| anyhow::anyhow!("--{name} `{s}`: expected {what}"))
}

/// `--isocenter X,Y,Z` (LPS mm), or `default_iso` where it was not given.
fn isocenter_or(isocenter: &Option<String>, default_iso: DVec3) -> Result<DVec3> {
    Ok(match isocenter {
        Some(s) => DVec3::from_array(exactly("isocenter", s, "X,Y,Z mm (LPS)")?),
        None => default_iso,
    })
}

impl GeometryArgs {
    /// The flags as the library's geometry request (numbers parsed; `--plan`'s beam attached).
    /// Every check of their values is the library's ([`GeometrySpec::check`]).
    pub fn spec(&self) -> Result<GeometrySpec> {
        let pitch = self.pitch.as_ref().map(|p| pair("pitch", p)).transpose()?;
        // The field matters (and is parsed) only without a pitch.
        let field = match pitch {
            Some(_) => None,
            None => Some(pair("field", &self.field).map_err(|e| {
                if self.field.ends_with(".zarr") || std::path::Path::new(&self.field).exists() {
                    anyhow::anyhow!(
                        "{e}: --field is the detector field in mm; a light field is --lf PATH"
                    )
                } else {
                    e
                }
            })?),
        };
        let spec = GeometrySpec {
            sad_mm: self.sad,
            sid_mm: Some(self.sid),
            pixels: Some(pair("pixels", &self.pixels)?),
            field_mm: field,
            pitch_mm: pitch,
            principal_offset_mm: self
                .principal_offset
                .as_ref()
                .map(|o| exactly("principal-offset", o, "X,Y mm"))
                .transpose()?,
            gantry_deg: self.gantry,
            isocenter_mm: self
                .isocenter
                .as_ref()
                .map(|s| exactly("isocenter", s, "X,Y,Z mm (LPS)"))
                .transpose()?,
            plan_beam: None,
        };
        Ok(match self.plan_beam()? {
            Some(b) => spec.with_plan(b),
            None => spec,
        })
    }

    /// The beam geometry about `default_iso` (the volume's centre) unless `--isocenter` is given.
    pub fn build(&self, default_iso: DVec3) -> Result<BeamGeometry> {
        self.build_with(default_iso, 0.0, geometry::SAD_DEFAULT_MM)
    }

    /// The beam `--plan` / `--beam` name, read from the plan (`None` without `--plan`).
    pub fn plan_beam(&self) -> Result<Option<PlanBeam>> {
        let (Some(plan), Some(beam)) = (&self.plan, &self.beam) else {
            return Ok(None);
        };
        if let Some(b) = self.plan_read.get() {
            return Ok(Some(b.clone()));
        }
        for (given, flag) in [
            (self.gantry.is_some(), "--gantry"),
            (self.isocenter.is_some(), "--isocenter"),
            (self.sad.is_some(), "--sad"),
        ] {
            anyhow::ensure!(
                !given,
                "{flag} conflicts with --plan: the beam's geometry comes from the plan"
            );
        }
        let b = lfdrr::clinical::plan::read_plan_beam(plan, beam)?;
        tracing::info!(
            "{} {}: gantry {} deg, collimator {} deg, isocenter {:?} mm (LPS), SAD {} mm",
            plan.display(),
            b.label(),
            b.gantry_deg,
            b.collimator_deg,
            b.isocenter_mm.to_array(),
            b.sad_mm
        );
        Ok(Some(self.plan_read.get_or_init(|| b).clone()))
    }

    /// Refuses a plan made on another CT than `ct` (its FrameOfReferenceUID), or for a patient
    /// position lfdrr does not model; nothing to check without `--plan`. Returns the CT's DICOM
    /// identity (`None` for a NIfTI / MetaImage CT or none), for an RT Image to reference.
    pub fn check_plan_ct(
        &self,
        beam: Option<&PlanBeam>,
        ct: Option<&Path>,
    ) -> Result<Option<lfdrr::clinical::CtRefs>> {
        let refs = ct.map(lfdrr::clinical::ct_refs).transpose()?.flatten();
        if let Some(b) = beam {
            b.check_ct(refs.as_ref())?;
        }
        Ok(refs)
    }

    /// As `build`, with `default_gantry` and `default_sad` where the flags are silent.
    pub fn build_with(
        &self,
        default_iso: DVec3,
        default_gantry: f64,
        default_sad: f64,
    ) -> Result<BeamGeometry> {
        Ok(self
            .spec()?
            .build(default_iso, default_gantry, default_sad)?)
    }

    /// The geometry of a render of a light field with `meta` ([`GeometrySpec::for_field`]).
    pub fn for_field(&self, meta: &lfdrr::lightfield::field::CommonMeta) -> Result<BeamGeometry> {
        Ok(self.spec()?.for_field(meta)?)
    }
}

/// What a rendered pixel holds: a physical quantity of the WEPL, or the path length (mm) of the
/// chosen labels (the WEPL of their indicator volume).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputQuantity {
    Physics(Quantity),
    PathLength,
}

impl OutputQuantity {
    fn parse(s: &str) -> Result<Self, String> {
        match s {
            "path-length" => Ok(OutputQuantity::PathLength),
            _ => s
                .parse::<Quantity>()
                .map(OutputQuantity::Physics)
                .map_err(|e| {
                    format!("{e}, or path-length (mm of the --label structures along each ray)")
                }),
        }
    }

    /// The CLI spelling.
    pub fn name(self) -> &'static str {
        match self {
            OutputQuantity::Physics(q) => q.name(),
            OutputQuantity::PathLength => "path-length",
        }
    }
}

/// Output quantity flags.
#[derive(Args, Clone, Debug)]
pub struct QuantityArgs {
    /// What a pixel holds: line-integral (mu_water * WEPL), wepl (mm), intensity (exp(-mu W)),
    /// or path-length (mm of the --label structures along each ray; needs --labels).
    #[arg(long, default_value = "line-integral", value_parser = OutputQuantity::parse)]
    quantity: OutputQuantity,
    /// Linear attenuation of water, 1/mm.
    #[arg(long, default_value_t = lfdrr::physics::MU_WATER_DEFAULT)]
    mu_water: f64,
}

/// The beam flags: a DRR at one energy or of a tube spectrum, through water and bone.
#[derive(Args, Clone, Debug)]
pub struct BeamArgs {
    /// DRRs of a monoenergetic beam at this energy, keV (1-150), through water and bone (NIST
    /// attenuation; docs/physics.md), instead of the water-equivalent model.
    #[arg(long, value_name = "KEV", conflicts_with = "spectrum")]
    energy: Option<f64>,
    /// DRRs of a polychromatic beam of this tube spectrum through water and bone: a built-in
    /// (`70kvp`, `120kvp`) or a CSV file of `energy_kev,fluence` rows (e.g. from spekpy).
    #[arg(long, value_name = "NAME|FILE.csv")]
    spectrum: Option<String>,
    /// With --spectrum: how the detector weighs each energy: energy-integrating (the default)
    /// or photon-counting.
    #[arg(long, requires = "spectrum", value_parser = |s: &str| s.parse::<lfdrr::physics::DetectorResponse>())]
    detector: Option<lfdrr::physics::DetectorResponse>,
    /// With --energy or --spectrum: the fraction of each voxel's density that is bone, by HU:
    /// `default` (0 up to 100 HU, rising linearly to 1 at 1000 HU) or a CSV file of
    /// `hu,bone_fraction` rows (piecewise linear, clamped at its ends).
    #[arg(
        long = "bone-fraction",
        value_name = "default|FILE.csv",
        default_value = "default"
    )]
    bone_fraction: String,
}

impl BeamArgs {
    /// Sets the request's beam fields.
    pub fn apply(&self, request: &mut lfdrr::request::RenderRequest) -> Result<()> {
        request.energy_kev = self.energy;
        request.spectrum = self.spectrum()?;
        request.detector = self.detector;
        Ok(())
    }

    /// Sets the registration's beam fields.
    pub fn apply_register(
        &self,
        request: &mut lfdrr::register::request::RegisterRequest,
    ) -> Result<()> {
        request.energy_kev = self.energy;
        request.spectrum = self.spectrum()?;
        request.detector = self.detector;
        Ok(())
    }

    /// The --spectrum read (a built-in or a CSV file).
    fn spectrum(&self) -> Result<Option<lfdrr::physics::Spectrum>> {
        let spectrum = self.spectrum.as_deref();
        Ok(spectrum.map(lfdrr::physics::Spectrum::parse).transpose()?)
    }

    /// Whether a beam through water and bone is asked for.
    pub fn two_materials(&self) -> bool {
        self.energy.is_some() || self.spectrum.is_some()
    }

    /// `vol` with the --bone-fraction curve.
    pub fn split(&self, vol: Volume) -> Result<Volume> {
        let f = lfdrr::physics::BoneFraction::parse(&self.bone_fraction)?;
        Ok(vol.with_bone_fraction(f))
    }
}

/// The HU calibration flag of every command that reads a CT.
#[derive(Args, Clone, Debug)]
pub struct HuTableArgs {
    /// CT-to-density calibration: `water` ((1 + HU/1000)+, the default), `bilinear`
    /// (water-equivalent up to 0 HU, 0.6 times as steep above, clamped at 3071 HU), or a CSV
    /// file of `hu,density_g_cm3` rows (piecewise linear, clamped at its ends). A light field
    /// records it and refuses a CT given under another.
    #[arg(
        long = "hu-table",
        value_name = "NAME|FILE.csv",
        default_value = "water"
    )]
    hu_table: String,
}

impl HuTableArgs {
    /// The CT at `path` under this calibration.
    pub fn load(&self, path: &std::path::Path) -> Result<Volume> {
        let calibration = lfdrr::physics::HuCalibration::parse(&self.hu_table)?;
        Ok(lfdrr::volume::load(path)?.with_calibration(calibration))
    }
}

/// Label-map flags: DRRs of chosen structures only.
#[derive(Args, Clone, Debug)]
pub struct LabelArgs {
    /// A label map on the CT's grid (integer structure ids; any CT format): with --label, only
    /// those structures are rendered (every other voxel is air).
    #[arg(long, requires = "label", value_name = "LABELS")]
    labels: Option<PathBuf>,
    /// The structures to keep: ids `5`, `5,7`, ranges `10-20`, or a mix.
    #[arg(long, requires = "labels", value_name = "IDS")]
    label: Option<String>,
}

impl LabelArgs {
    /// Whether no label map was given.
    pub fn is_empty(&self) -> bool {
        self.labels.is_none()
    }

    /// `ct` restricted to the chosen labels: their density (`path_length` false) or their
    /// indicator (0 HU inside, air outside: its WEPL is the path length). Unchanged without
    /// --labels; `path_length` without --labels is an error.
    pub fn apply(&self, ct: Volume, path_length: bool) -> Result<Volume> {
        let (Some(path), Some(ids)) = (&self.labels, &self.label) else {
            anyhow::ensure!(
                !path_length,
                "path length needs the structures: give --labels LABELS --label IDS"
            );
            return Ok(ct);
        };
        let ids = lfdrr::volume::labels::parse_ids(ids)?;
        let labels = lfdrr::volume::load(path)?;
        lfdrr::volume::labels::check_same_grid(&ct, &labels)?;
        let out = if path_length {
            lfdrr::volume::labels::indicator(&labels, &ids)?
        } else {
            lfdrr::volume::labels::keep_labels(&ct, &labels, &ids)?
        };
        let kept = out
            .hu
            .iter()
            .filter(|v| **v != lfdrr::volume::labels::AIR_HU)
            .count();
        tracing::info!(
            "labels {ids:?} of {}: {kept} voxels kept ({:.2}% of the CT){}",
            path.display(),
            100.0 * kept as f64 / out.hu.len().max(1) as f64,
            if path_length {
                ", as their indicator (path length)"
            } else {
                ""
            }
        );
        Ok(out)
    }
}

/// Reads `--pose` / `--poses FILE` into a list (identity when neither is given).
pub fn poses_from(pose: &Option<String>, poses: &Option<PathBuf>) -> Result<Vec<Pose>> {
    match (pose, poses) {
        (Some(_), Some(_)) => anyhow::bail!("give either --pose or --poses, not both"),
        (Some(p), None) => Ok(vec![p
            .parse::<Pose>()
            .map_err(|e| anyhow::anyhow!("--pose {e}"))?]),
        (None, Some(f)) => {
            let text =
                std::fs::read_to_string(f).map_err(|e| anyhow::anyhow!("{}: {e}", f.display()))?;
            Ok(Pose::parse_list(&text, &f.display().to_string())?)
        }
        (None, None) => Ok(vec![Pose::IDENTITY]),
    }
}

/// Creates the GPU context, logging the adapter.
pub fn gpu() -> Result<lfdrr::gpu::GpuContext> {
    Ok(lfdrr::gpu::GpuContext::new_headless()?)
}

/// The ray-march of `volume` by `march` on `ctx`'s device, at most `step_vox` voxels a step.
pub fn raymarch<'a>(
    ctx: &'a lfdrr::gpu::GpuContext,
    march: &'a GpuRaymarcher,
    volume: &'a GpuVolume,
    step_vox: f32,
) -> Raymarch<'a> {
    Raymarch::new(&ctx.device, &ctx.queue, march, volume, step_vox)
}

/// Writes a report's Markdown `md` to `out` and its `csv` to `csv_path` (creating their
/// folders), then prints the Markdown.
pub fn write_report(out: &Path, md: &str, csv_path: &Path, csv: &str) -> Result<()> {
    for p in [out, csv_path] {
        if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| anyhow::anyhow!("creating folder {}: {e}", dir.display()))?;
        }
    }
    lfdrr::output::write_atomic(out, md.as_bytes())?;
    lfdrr::output::write_atomic(csv_path, csv.as_bytes())?;
    print!("{md}");
    Ok(())
}

pub use lfdrr::gpu::context::machine_line;

/// A progress bar on stderr for a bake's [`lfdrr::lightfield::bake::Progress`].
pub fn progress_bar() -> lfdrr::lightfield::bake::Progress {
    use lfdrr::lightfield::bake::BakeEvent;
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} baking [{bar:40}] {percent}% {human_pos}/{human_len} rays  {per_sec}  ETA {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    lfdrr::lightfield::bake::Progress::new(move |e| match e {
        BakeEvent::Start { samples } => bar.set_length(samples),
        BakeEvent::Advance { samples } => bar.inc(samples),
        BakeEvent::Finish { completed: true } => bar.finish_and_clear(),
        BakeEvent::Finish { completed: false } => bar.abandon(),
    })
}

/// Dispatches a parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Command::Info(InfoArgs {
            light_field: Some(path),
        }) => {
            let meta = lfdrr::lightfield::field::read_common_meta(&path)?;
            println!("{}", path.display());
            for line in meta.summary_lines() {
                println!("  {line}");
            }
            Ok(())
        }
        Command::Info(InfoArgs { light_field: None }) => {
            let ctx = gpu()?;
            println!("lfdrr {VERSION}");
            println!("{}", ctx.describe());
            let auto = lfdrr::lightfield::session::DeviceChoice::Auto.resolve(ctx.info.device_type);
            println!(
                "light-field renderer:\n  --device auto picks: {} ({}; adapter type {:?})\n  \
                 --device gpu: the WGSL renderer on this adapter; --device cpu: the native CPU \
                 renderer",
                auto.name(),
                auto.describe(),
                ctx.info.device_type
            );
            Ok(())
        }
        Command::Demo(a) => demo::run(a),
        Command::Render(a) => render::run(a),
        Command::Register(a) => register::run(a),
        Command::Bench(a) => bench::run(a),
        Command::Profile(a) => profile::run(a),
        Command::Space(a) => field::space(a),
        Command::Bake(a) => field::bake(a),
        Command::Experiment(a) => experiment::run(a),
        Command::Serve(a) => serve::run(a),
        Command::Dataset(a) => dataset::run(a),
        Command::Reference(a) => reference::run(a),
        Command::Plan(a) => field::plan(a),
    }
}
