//! `lfdrr register`: the patient pose at which DRRs match one or two X-rays (light-field DRRs by
//! default; the ray-march or the exact renderer for comparison), written to `result.json`,
//! with an optional checkerboard overlay of DRR and X-ray.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use super::GeometryArgs;
use lfdrr::geometry::Pose;
use lfdrr::gpu::GpuContext;
use lfdrr::lightfield::field::CommonMeta;
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::register::request::{
    FieldRef, Method, NamedImage, RegisterRequest, Resources, XrayInput,
};
use lfdrr::register::similarity::Measure;
use lfdrr::register::xray;
use lfdrr::register::LevelReport;
use lfdrr::render::raymarch::STEP_DEFAULT_VOX;
use lfdrr::request::{Fallback, Limits};
use lfdrr::volume::Volume;

#[derive(Args)]
pub struct RegisterArgs {
    /// A baked light field (Zarr store from `lfdrr bake`), one per --xray in the same order:
    /// each view's geometry is its field's frame (gantry, isocenter, source distance).
    #[arg(long = "light-field", visible_alias = "lf")]
    light_field: Vec<PathBuf>,
    /// The X-ray to register: .npy, .exr, grey .png (8/16-bit), row 0 at the top, or DICOM
    /// (RT Image, DX, CR: the pitch, SID and receptor offset of its tags replace the detector
    /// flags). Give it twice for two views (e.g. an orthogonal kV pair).
    #[arg(long, required = true)]
    xray: Vec<PathBuf>,
    /// What the X-ray's pixels hold: a line integral (any gain and offset) or an intensity,
    /// converted by -ln(I / I0).
    #[arg(long, default_value = "line-integral", value_parser = ["line-integral", "intensity"])]
    xray_quantity: String,
    /// I0 of an intensity X-ray [default: estimated from the background, the 99.5th percentile].
    #[arg(long)]
    i0: Option<f64>,
    /// Region of interest, one per --xray: an image of the X-ray's shape, nonzero = used.
    #[arg(long)]
    mask: Vec<PathBuf>,
    /// CT (.nii, .nii.gz, .mha, .mhd or a DICOM directory): needed by --method raymarch|exact
    /// and by --fallback raymarch; with --lf, checked against the fields.
    #[arg(long)]
    ct: Option<PathBuf>,
    #[command(flatten)]
    hu_table: super::HuTableArgs,
    /// The beam the DRRs simulate (the X-ray's): the water-equivalent model by default.
    #[command(flatten)]
    beam: super::BeamArgs,
    /// With --lf: a pose outside a field's projection space is `clamp`ed onto it, or
    /// ray-marched through --ct (`raymarch`).
    #[arg(long, default_value = "clamp", value_parser = |s: &str| s.parse().and_then(lfdrr::request::registration_fallback))]
    fallback: Fallback,
    /// lightfield (from the baked --lf, 16 taps per pixel), raymarch (GPU trilinear ray-march
    /// of --ct at step --step, in the fields' geometry when --lf is given) or exact (CPU f64
    /// Siddon of --ct: slow, for reference) [default: lightfield with --lf, raymarch without].
    #[arg(long, value_parser = |s: &str| s.parse::<Method>())]
    method: Option<Method>,
    /// With --lf: where the light fields are rendered and scored: `auto` (the native CPU
    /// renderer and the CPU similarity when the GPU adapter is itself a CPU, e.g. lavapipe; the
    /// GPU renderer and the GPU similarity otherwise; `lfdrr info` says which), `gpu` or
    /// `cpu`. The ray-march fallback always runs on the adapter.
    #[arg(long, default_value = "auto", value_parser = |s: &str| s.parse::<DeviceChoice>())]
    device: DeviceChoice,
    /// Ray-march step, voxels (--method raymarch and the fallback).
    #[arg(long, default_value_t = STEP_DEFAULT_VOX)]
    step: f32,
    /// Starting pose rx,ry,rz,tx,ty,tz (degrees about the beam axes, mm), as `render --pose`.
    #[arg(long, allow_hyphen_values = true, default_value = "0,0,0,0,0,0")]
    init: String,
    /// Similarity measure: ncc (normalised cross correlation) or gc (gradient correlation).
    #[arg(long, default_value = "ncc")]
    similarity: String,
    /// Detector downsampling per level, coarse first, e.g. 4,2,1 [default: 4,2,1 where the
    /// image keeps at least 32 pixels a side].
    #[arg(long)]
    levels: Option<String>,
    /// Nelder-Mead iterations of each run at most (a level restarts up to 6 times).
    #[arg(long, default_value_t = 400)]
    max_iters: u64,
    /// DRRs the solver may render in all (views and levels); the result says `budget_spent`
    /// when it stopped on it [default: no bound].
    #[arg(long)]
    max_drrs: Option<u64>,
    /// A level converges when the standard deviation of the simplex's costs (1 - similarity)
    /// falls below this.
    #[arg(long, default_value_t = 1e-7)]
    tolerance: f64,
    /// Initial simplex at the coarsest level: DEG,MM (halved at each finer level).
    #[arg(long, default_value = "2,2")]
    initial_step: String,
    /// Without --lf: the gantry angle of the second view, degrees (the first is --gantry).
    #[arg(long, allow_hyphen_values = true)]
    gantry2: Option<f64>,
    #[command(flatten)]
    geometry: GeometryArgs,
    /// The result (JSON): pose, similarity, converged, iterations, drrs, seconds, per view and
    /// per level.
    #[arg(long)]
    out: PathBuf,
    /// A checkerboard overlay of DRR and X-ray at the result (grey PNG, views side by side).
    #[arg(long)]
    overlay: Option<PathBuf>,
}

fn parse_levels(s: &str) -> Result<Vec<u32>> {
    s.split(',')
        .map(|p| {
            p.trim()
                .parse::<u32>()
                .ok()
                .filter(|&f| f >= 1)
                .with_context(|| format!("--levels `{s}`: `{p}` is not a whole number >= 1"))
        })
        .collect()
}

/// The flags as the library's registration request (the X-rays, masks and CT read).
fn request<'a>(
    a: &RegisterArgs,
    metas: &'a [CommonMeta],
    ct: Option<&'a Volume>,
) -> Result<RegisterRequest<'a>> {
    let step = super::list(&a.initial_step, str::parse::<f64>)
        .ok()
        .filter(|v: &Vec<f64>| v.len() == 2)
        .with_context(|| format!("--initial-step `{}`: expected DEG,MM", a.initial_step))?;
    let masks = a
        .mask
        .iter()
        .map(|p| {
            Ok(Some(NamedImage {
                name: format!("--mask {}", p.display()),
                image: xray::read_image(p)?,
            }))
        })
        .collect::<Result<_>>()?;
    let mut request = RegisterRequest {
        xrays: a
            .xray
            .iter()
            .map(|p| XrayInput::read(p))
            .collect::<lfdrr::Result<_>>()?,
        masks,
        fields: metas
            .iter()
            .map(|meta| FieldRef {
                meta,
                has_ct: ct.is_some(),
            })
            .collect(),
        ct,
        method: a.method,
        geometry: vec![a.geometry.spec()?],
        gantry2_deg: a.gantry2,
        quantity: lfdrr::request::xray_quantity(Some(&a.xray_quantity), a.i0)?,
        init: a.init.parse().map_err(|e| anyhow::anyhow!("--init {e}"))?,
        measure: a.similarity.parse()?,
        levels: a.levels.as_deref().map(parse_levels).transpose()?,
        max_iters: a.max_iters,
        tolerance: a.tolerance,
        initial_step: [step[0], step[1]],
        max_drrs: a.max_drrs,
        fallback: a.fallback,
        step_vox: a.step,
        ..RegisterRequest::default()
    };
    a.beam.apply_register(&mut request)?;
    Ok(request)
}

/// Checks the output paths and the flags only the CLI has.
fn check_flags(a: &RegisterArgs) -> Result<()> {
    anyhow::ensure!(
        a.out.extension().is_some_and(|e| e == "json"),
        "--out {}: the result is JSON (.json)",
        a.out.display()
    );
    if let Some(o) = &a.overlay {
        anyhow::ensure!(
            o.extension().is_some_and(|e| e == "png"),
            "--overlay {}: the overlay is a PNG (.png)",
            o.display()
        );
    }
    anyhow::ensure!(
        a.light_field.is_empty() || a.light_field.len() == a.xray.len(),
        "{} --lf for {} --xray: one light field per view",
        a.light_field.len(),
        a.xray.len()
    );
    let method = a.method.unwrap_or(if a.light_field.is_empty() {
        Method::Raymarch
    } else {
        Method::Lightfield
    });
    anyhow::ensure!(
        method == Method::Lightfield || a.device == DeviceChoice::Auto,
        "--device chooses the light-field renderer: it needs --method lightfield"
    );
    Ok(())
}

/// The field sessions of a light-field registration (rendered where --device says).
fn sessions(a: &RegisterArgs, ctx: &GpuContext, ct: Option<&Volume>) -> Result<Vec<FieldSession>> {
    a.light_field
        .iter()
        .map(|f| {
            let mut s = FieldSession::open(
                &ctx.device,
                &ctx.queue,
                f,
                ct,
                &Renderers::default(),
                a.device,
            )?;
            tracing::info!(
                "{}: rendered by the {}",
                f.display(),
                s.render_device().describe()
            );
            s.fallback_step_vox = a.step;
            Ok(s)
        })
        .collect()
}

pub fn run(a: RegisterArgs) -> Result<()> {
    let t0 = Instant::now();
    // A plan's beam (its geometry is read where the geometry is built) must be of this CT.
    let beam = a.geometry.plan_beam()?;
    a.geometry.check_plan_ct(beam.as_ref(), a.ct.as_deref())?;
    check_flags(&a)?;
    lfdrr::request::check_view_count(a.xray.len())?;
    let ct: Option<Volume> = (a.ct.as_deref())
        .map(|p| a.beam.split(a.hu_table.load(p)?))
        .transpose()?;
    let metas = a
        .light_field
        .iter()
        .map(|f| lfdrr::lightfield::field::read_common_meta(f))
        .collect::<lfdrr::Result<Vec<_>>>()?;
    let checked = request(&a, &metas, ct.as_ref())?.check(&Limits::default())?;
    let ctx = checked.needs_gpu().then(super::gpu).transpose()?;
    if let Some(c) = &ctx {
        tracing::info!("adapter: {}", c.adapter_line());
    }
    let sessions = match (&ctx, checked.method) {
        (Some(c), Method::Lightfield) => sessions(&a, c, ct.as_ref())?,
        _ => Vec::new(),
    };
    let session_refs: Vec<&FieldSession> = sessions.iter().collect();
    let on = Resources {
        gpu: ctx.as_ref().map(|c| (&c.device, &c.queue)),
        similarity: None,
        sessions: &session_refs,
        ct: ct.as_ref(),
        raymarch: None,
        ..Resources::default()
    };
    let measure = checked.options.measure;
    let n_levels = checked.options.levels.len();
    let mut li = 0;
    let result = checked.run(on, &mut |r| {
        li += 1;
        eprintln!(
            "level {li}/{n_levels} ({}x{}): {}",
            r.cols,
            r.rows,
            level_line(measure, r)
        );
    })?;
    let json = serde_json::to_string_pretty(&result)? + "\n";
    lfdrr::output::write_atomic(&a.out, json.as_bytes())?;
    if let Some(o) = &a.overlay {
        let img = checked.overlay(on, &Pose::from_array(result.outcome.pose))?;
        let png = lfdrr::output::png_bytes(
            &img.pixels,
            img.cols as usize,
            img.rows as usize,
            Some((0.0, 1.0)),
        );
        lfdrr::output::write_atomic(o, &png)?;
    }
    let outcome = &result.outcome;
    let p = outcome.pose;
    println!(
        "pose {},{},{},{},{},{} ({} {:.6}, {} iterations, {} DRRs, {:.2} s) -> {}",
        p[0],
        p[1],
        p[2],
        p[3],
        p[4],
        p[5],
        measure.name(),
        outcome.similarity,
        outcome.iterations,
        outcome.drrs,
        t0.elapsed().as_secs_f64(),
        a.out.display()
    );
    anyhow::ensure!(
        !outcome.budget_spent,
        "the registration stopped on its DRR budget (result written with \"budget_spent\": \
         true: raise --max-drrs, or start closer)"
    );
    anyhow::ensure!(
        outcome.converged,
        "the registration did not converge (result written with \"converged\": false: raise \
         --max-iters or --tolerance, or start closer)"
    );
    Ok(())
}

/// A level's line on stderr after its size: similarity, iterations, DRRs, time, clamps.
fn level_line(measure: Measure, r: &LevelReport) -> String {
    format!(
        "{} {:.6} after {} iterations, {} DRRs, {:.2} s{}{}",
        measure.name(),
        r.similarity,
        r.iterations,
        r.drrs,
        r.seconds,
        if r.converged { "" } else { " (not converged)" },
        if r.clamped > 0 {
            format!(", {} poses clamped onto the projection space", r.clamped)
        } else {
            String::new()
        }
    )
}
