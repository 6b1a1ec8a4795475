//! `lfdrr experiment`: the view-dependence and registration experiments of
//! [`lfdrr::experiment`], their options as flags. The library runs them and writes their
//! reports; this module converts the flags and prints the progress.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use clap::{Args, Subcommand};

use lfdrr::experiment::{registration, view_dependence, Hooks};
use lfdrr::lightfield::session::DeviceChoice;
use lfdrr::render::raymarch::STEP_DEFAULT_VOX;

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
    Registration(Box<RegistrationArgs>),
}

#[derive(Args, serde::Serialize)]
pub struct ViewDependenceArgs {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    #[arg(long)]
    pub ct: PathBuf,
    /// Average the CT's water-equivalent density over N x N voxel blocks in-plane first (1: the
    /// CT as it is); keeps the bakes short on a small machine.
    #[arg(long, default_value_t = 4)]
    pub downsample: usize,
    /// Projection space of every field (see `lfdrr space`).
    #[arg(long, default_value = "reference")]
    pub space: String,
    /// Sample budgets, comma separated: every parameterization is baked at each (the planners
    /// fill it).
    #[arg(long, default_value = "4MiB,16MiB")]
    pub budgets: String,
    /// Sample type (f32, f16, u16); the budget counts its bytes.
    #[arg(long, default_value = "f32")]
    pub sample: String,
    /// Detector pixels (square), covering the space's field at the isocenter.
    #[arg(long, default_value_t = 128)]
    pub pixels: u32,
    /// The patient pose rx,ry,rz,tx,ty,tz (deg, mm) in the first frame.
    #[arg(long, default_value = "1,-1,0.5,4,-3,5", allow_hyphen_values = true)]
    pub pose: String,
    /// Isocenter shift of the other frames, mm (both ways along each LPS axis, and diagonally).
    #[arg(long, default_value_t = 3.0)]
    pub shift_mm: f64,
    /// Gantry rotation of the other frames, degrees (once and twice, both senses).
    #[arg(long, default_value_t = 3.0)]
    pub rotate_deg: f64,
    /// Ray-march step of the bakes and of the reference, voxels.
    #[arg(long, default_value_t = STEP_DEFAULT_VOX)]
    pub step: f32,
    /// Where the fields are baked (kept and reused on a rerun with the same arguments).
    #[arg(long, default_value = "target/view-dependence")]
    pub work_dir: PathBuf,
    /// Markdown report.
    #[arg(long, default_value = "docs/results/view-dependence.md")]
    pub out: PathBuf,
    /// CSV of the same numbers (for tools/plot_view_dependence.py).
    #[arg(long, default_value = "docs/results/view-dependence.csv")]
    pub csv: PathBuf,
}

#[derive(Args, serde::Serialize)]
pub struct RegistrationArgs {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    #[arg(long)]
    pub ct: PathBuf,
    /// In-plane averaging of the CT for the ray-march and the bakes (the X-rays use the CT as
    /// it is).
    #[arg(long, default_value_t = 2)]
    pub downsample: usize,
    /// Projection space of the fields and of the targets (`reference`, `quality-test` or a
    /// TOML file): large enough for the starts, or starts outside it are moved in.
    #[arg(long, default_value = "reference")]
    pub space: String,
    /// Methods, comma separated: `raymarch` (the CLI's default texels and step),
    /// `raymarch:FORMAT:STEP` (r16float or r32float, voxels), `2pp:BUDGET`, `dpp:BUDGET`,
    /// `dpp-equal-area:BUDGET`.
    #[arg(
        long,
        default_value = "raymarch:r16float:1,2pp:32MiB,2pp:128MiB,dpp-equal-area:32MiB,dpp-equal-area:128MiB"
    )]
    pub methods: String,
    /// Sample type of the fields.
    #[arg(long, default_value = "f16")]
    pub sample: String,
    /// Detector pixels (square) over the space's field.
    #[arg(long, default_value_t = 256)]
    pub pixels: u32,
    /// Random target poses (every method registers every one).
    #[arg(long, default_value_t = 10)]
    pub targets: usize,
    /// Starts per target, their initial mTREs spread evenly over (0, --start-mtre-max]
    /// (rotations and translations mixed in random directions): the standard protocol.
    #[arg(long, default_value_t = 10)]
    pub starts: usize,
    /// The largest initial mTRE of the starts, mm.
    #[arg(long, default_value_t = 20.0)]
    pub start_mtre_max: f64,
    /// View counts, comma separated (1: gantry 0; 2: gantry 0 and 90).
    #[arg(long, default_value = "1,2")]
    pub views: String,
    /// Similarity of the registrations (the landscapes show both): `gc` is not pulled by the
    /// realistic X-rays' scatter and flat field.
    #[arg(long, default_value = "gc")]
    pub similarity: String,
    /// The beam the DRRs simulate: `xray` (the X-rays' spectrum through water and bone; the
    /// fields are baked with both materials) or `water` (the water model's WEPL).
    #[arg(long, default_value = "xray", value_parser = ["xray", "water"])]
    pub drr_beam: String,
    /// How the X-rays are simulated: `realistic` (the line integral of --xray-spectrum through
    /// water and bone of the CT read under --xray-hu-table, then focal-spot and detector blur,
    /// scatter, Poisson noise, a flat field, gain and offset: `Simulation::realistic`; I0
    /// estimated from the background) or `simple` (the water model's WEPL with Poisson noise,
    /// gain and offset; I0 known).
    #[arg(long, default_value = "realistic", value_parser = ["realistic", "simple"])]
    pub xray_model: String,
    /// The realistic X-rays' tube spectrum (a built-in or a CSV file), also the DRRs' with
    /// --drr-beam xray.
    #[arg(long, default_value = "70kvp")]
    pub xray_spectrum: String,
    /// The realistic X-rays' HU calibration; the DRRs keep the CT's `water`: a calibration the
    /// registration does not know.
    #[arg(long, default_value = "bilinear")]
    pub xray_hu_table: String,
    /// Photons per unattenuated pixel of the X-rays (Poisson noise).
    #[arg(long, default_value_t = 1e4)]
    pub photons: f64,
    /// Detector gain and offset of the X-rays (intensity = gain * counts + offset).
    #[arg(long, default_value_t = 0.8)]
    pub gain: f64,
    #[arg(long, default_value_t = 40.0)]
    pub offset: f64,
    /// Steps of each landscape profile over +-10 mm / +-10 deg (0: no landscapes).
    #[arg(long, default_value_t = 81)]
    pub landscape_steps: usize,
    /// Steps of each 2-D landscape slice over +-10 mm / deg in each of its two parameters (0:
    /// none); the slices go through the first --landscape-poses targets.
    #[arg(long, default_value_t = 15)]
    pub landscape_2d_steps: usize,
    /// Targets the 2-D landscape slices go through.
    #[arg(long, default_value_t = 3)]
    pub landscape_poses: usize,
    /// The 2-D slices, one line per grid point.
    #[arg(long, default_value = "docs/results/registration-landscapes-2d.csv")]
    pub landscapes_2d_csv: PathBuf,
    /// Bootstrap resamples of each paired comparison's interval.
    #[arg(long, default_value_t = 2000)]
    pub bootstrap: usize,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Ray-march step of the bakes, voxels.
    #[arg(long, default_value_t = STEP_DEFAULT_VOX)]
    pub step: f32,
    /// Where the light fields are rendered (and their DRRs scored): `auto` (the native CPU
    /// renderer when the adapter is a CPU, e.g. lavapipe), `gpu` or `cpu`. The ray-march
    /// methods always run on the adapter.
    #[arg(long, default_value = "auto", value_parser = |s: &str| s.parse::<DeviceChoice>())]
    #[serde(serialize_with = "as_words")]
    pub lf_device: DeviceChoice,
    /// Where the fields are baked (kept and reused by a rerun of the same settings).
    #[arg(long, default_value = "target/registration")]
    pub work_dir: PathBuf,
    /// Markdown report.
    #[arg(long, default_value = "docs/results/registration.md")]
    pub out: PathBuf,
    /// One row per registration.
    #[arg(long, default_value = "docs/results/registration.csv")]
    pub csv: PathBuf,
    /// The landscape profiles (for tools/plot_registration.py).
    #[arg(long, default_value = "docs/results/registration-landscapes.csv")]
    pub landscapes_csv: PathBuf,
}

pub fn run(a: ExperimentArgs) -> Result<()> {
    let ctx = crate::cli::gpu()?;
    match a.which {
        Experiment::ViewDependence(v) => {
            view_dependence::run(&ctx, &config(&v)?, &hooks())?;
        }
        Experiment::Registration(r) => {
            registration::run(&ctx, &config(&r)?, &hooks())?;
        }
    }
    Ok(())
}

/// Progress lines on stderr, bakes with a progress bar, Ctrl-C as the process's default.
fn hooks() -> Hooks {
    Hooks {
        log: Arc::new(|line| eprintln!("{line}")),
        progress: crate::cli::progress_bar(),
        ..Hooks::default()
    }
}

/// The library's options of an experiment from its flags (the same names; the library checks
/// them), the report's first line naming this command line.
fn config<C: serde::de::DeserializeOwned>(flags: &impl serde::Serialize) -> Result<C> {
    let mut options = serde_json::to_value(flags)?;
    options["written_by"] = super::written_by().into();
    Ok(serde_json::from_value(options)?)
}

/// A flag's value as the words it was given in.
fn as_words<S: serde::Serializer>(v: &DeviceChoice, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        a: ExperimentArgs,
    }

    /// The flags' defaults are the library's: a run with no options is the same from every
    /// front end.
    #[test]
    fn the_flags_default_to_the_librarys_options() {
        let parse = |which: &str| {
            Cli::try_parse_from(["x", which, "--ct", "ct.nii"])
                .unwrap()
                .a
        };
        // Each experiment's options from its flags, against its `Config::default()`.
        macro_rules! check_defaults {
            ($which:literal, $variant:ident, $module:ident) => {{
                let Experiment::$variant(flags) = parse($which).which else {
                    panic!($which)
                };
                let got: $module::Config = config(&flags).unwrap();
                let (ct, written_by) = ("ct.nii".into(), got.written_by.clone());
                let want = $module::Config {
                    ct,
                    written_by,
                    ..Default::default()
                };
                assert_eq!(got, want, $which);
            }};
        }
        check_defaults!("registration", Registration, registration);
        check_defaults!("view-dependence", ViewDependence, view_dependence);
    }
}
