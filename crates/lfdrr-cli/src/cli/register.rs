//! `lfdrr register`: the patient pose at which DRRs match one or two X-rays (light-field DRRs by
//! default; the ray-march or the exact renderer for comparison), written to `result.json`,
//! with an optional checkerboard overlay of DRR and X-ray.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};

use super::GeometryArgs;
use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::gpu::GpuContext;
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::register::similarity::{GpuSimilarity, Measure};
use lfdrr::register::xray::{self, Image, XrayQuantity, XrayTags};
use lfdrr::register::{self as reg, Gpu, Options, Outcome, View};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::projector::Projector;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, STEP_DEFAULT_VOX};
use lfdrr::request::Fallback;
use lfdrr::volume::Volume;

/// How the DRRs of a registration are rendered.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum RegisterMethod {
    /// From the baked light fields (--lf), 16 taps per pixel.
    Lightfield,
    /// GPU trilinear ray-march of --ct at step --step (in the fields' geometry when --lf is given).
    Raymarch,
    /// CPU f64 Siddon of --ct (slow: for reference).
    Exact,
}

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
    /// With --lf: a pose outside a field's projection space is `clamp`ed onto it, or
    /// ray-marched through --ct (`raymarch`).
    #[arg(long, default_value = "clamp", value_parser = |s: &str| s.parse().and_then(lfdrr::request::registration_fallback))]
    fallback: Fallback,
    #[arg(long, value_enum, default_value = "lightfield")]
    method: RegisterMethod,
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
    /// Nelder-Mead iterations per level at most.
    #[arg(long, default_value_t = 400)]
    max_iters: u64,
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

fn read_xray(path: &Path, quantity: XrayQuantity) -> Result<(Image, XrayTags, Option<f64>)> {
    let x = xray::read_xray(path)?;
    let mut img = x.image;
    let i0 = xray::to_line_integral(&mut img, quantity, &path.display().to_string())?;
    Ok((img, x.tags, i0))
}

pub fn run(a: RegisterArgs) -> Result<()> {
    let t0 = Instant::now();
    // A plan's beam (its geometry is read where the geometry is built) must be of this CT.
    let beam = a.geometry.plan_beam()?;
    a.geometry.check_plan_ct(beam.as_ref(), a.ct.as_deref())?;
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
    lfdrr::request::check_view_count(a.xray.len())?;
    anyhow::ensure!(
        a.mask.is_empty() || a.mask.len() == a.xray.len(),
        "--mask given {} times for {} X-rays: none, or one per --xray",
        a.mask.len(),
        a.xray.len()
    );
    anyhow::ensure!(
        a.method == RegisterMethod::Lightfield || a.device == DeviceChoice::Auto,
        "--device chooses the light-field renderer: it needs --method lightfield"
    );
    let measure: Measure = a.similarity.parse()?;
    let init: Pose = a.init.parse().map_err(|e| anyhow::anyhow!("--init {e}"))?;
    let quantity = lfdrr::request::xray_quantity(Some(&a.xray_quantity), a.i0)?;
    let step = super::list(&a.initial_step, str::parse::<f64>)
        .ok()
        .filter(|v: &Vec<f64>| v.len() == 2)
        .with_context(|| format!("--initial-step `{}`: expected DEG,MM", a.initial_step))?;
    let mut xrays = Vec::new();
    let mut i0s = Vec::new();
    let mut xray_tags = Vec::new();
    for p in &a.xray {
        let (img, tags, i0) = read_xray(p, quantity)?;
        xrays.push(img);
        xray_tags.push(tags);
        i0s.push(i0);
    }
    let mut masks = Vec::new();
    for (p, x) in a.mask.iter().zip(&xrays) {
        let m = xray::read_image(p)?;
        anyhow::ensure!(
            (m.cols, m.rows) == (x.cols, x.rows),
            "--mask {}: {}x{} pixels for a {}x{} X-ray",
            p.display(),
            m.cols,
            m.rows,
            x.cols,
            x.rows
        );
        masks.push(Some(xray::mask_of(&m)));
    }
    masks.resize(xrays.len(), None);

    let with_fields = !a.light_field.is_empty();
    if with_fields {
        anyhow::ensure!(
            a.light_field.len() == a.xray.len(),
            "{} --lf for {} --xray: one light field per view",
            a.light_field.len(),
            a.xray.len()
        );
        anyhow::ensure!(a.gantry2.is_none(), "--gantry2 is for views without --lf");
    } else {
        anyhow::ensure!(
            a.method != RegisterMethod::Lightfield,
            "--method lightfield needs --lf (one baked light field per --xray)"
        );
        anyhow::ensure!(
            a.xray.len() == 1 || a.gantry2.is_some(),
            "two X-rays without --lf: give the second view's --gantry2"
        );
    }
    let needs_ct = a.method != RegisterMethod::Lightfield || a.fallback == Fallback::Raymarch;
    let ct: Option<Volume> = match &a.ct {
        Some(p) => Some(lfdrr::volume::load(p)?),
        None if needs_ct => anyhow::bail!(
            "{} needs --ct",
            if a.method != RegisterMethod::Lightfield {
                "--method raymarch|exact"
            } else {
                "--fallback raymarch"
            }
        ),
        None => None,
    };

    // Geometry of each view.
    let mut geos: Vec<BeamGeometry> = Vec::new();
    if with_fields {
        for f in &a.light_field {
            let meta = lfdrr::lightfield::field::read_common_meta(f)?;
            geos.push(a.geometry.for_field(&meta)?);
        }
    } else {
        let vol = ct.as_ref().expect("checked above");
        let g = a.geometry.build(vol.center_mm())?;
        geos.push(g);
        if let Some(g2) = a.gantry2 {
            geos.push(BeamGeometry {
                gantry_deg: g2,
                ..g
            });
        }
    }

    for (i, g) in geos.iter_mut().enumerate() {
        xray::apply_tags(
            g,
            &xray_tags[i],
            &xrays[i],
            &a.xray[i].display().to_string(),
            with_fields,
        )?;
    }

    let ctx: Option<GpuContext> = if a.method == RegisterMethod::Exact && !with_fields {
        None
    } else {
        let ctx = super::gpu()?;
        tracing::info!("adapter: {}", ctx.adapter_line());
        Some(ctx)
    };
    let sessions: Vec<FieldSession> = match (&ctx, a.method) {
        (Some(c), RegisterMethod::Lightfield) => a
            .light_field
            .iter()
            .map(|f| {
                let mut s = FieldSession::open(
                    &c.device,
                    &c.queue,
                    f,
                    ct.as_ref(),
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
            .collect::<Result<_>>()?,
        _ => Vec::new(),
    };
    let march = match (&ctx, &ct, a.method) {
        (Some(c), Some(vol), RegisterMethod::Raymarch) => {
            let format = lfdrr::render::raymarch::RAYMARCH_TEXELS;
            let rm = GpuRaymarcher::new(
                &c.device,
                GpuRaymarcher::preferred_sampling(&c.device, format),
            )?;
            let gv = GpuVolume::upload(&c.device, &c.queue, vol, format)?;
            Some((rm, gv))
        }
        _ => None,
    };
    let mut projectors: Vec<Box<dyn Projector + '_>> = Vec::new();
    for i in 0..xrays.len() {
        let session = sessions.get(i);
        let p: Box<dyn Projector> = match a.method {
            RegisterMethod::Lightfield => {
                let c = ctx.as_ref().expect("a GPU for light fields");
                let session = session.expect("a session per view");
                if a.fallback == Fallback::Raymarch {
                    Box::new(session.projector_with_fallback(&c.device, &c.queue)?)
                } else {
                    Box::new(session.projector(&c.device, &c.queue))
                }
            }
            RegisterMethod::Raymarch => {
                let c = ctx.as_ref().expect("a GPU for the ray-march");
                let (march, volume) = march.as_ref().expect("uploaded above");
                Box::new(super::raymarch(c, march, volume, a.step))
            }
            RegisterMethod::Exact => {
                Box::new(ExactRenderer::new(ct.as_ref().expect("checked above")))
            }
        };
        projectors.push(p);
    }
    let views = xrays
        .into_iter()
        .zip(masks)
        .enumerate()
        .map(|(i, (img, mask))| {
            let name = a.xray[i].display().to_string();
            View::new(name, projectors[i].as_ref(), geos[i], img, mask, &geos[0])
        })
        .collect::<lfdrr::Result<Vec<_>>>()?;
    let d = geos[0].detector;
    let mut opts = Options::for_detector(measure, d.cols, d.rows);
    if let Some(l) = &a.levels {
        opts.levels = parse_levels(l)?;
    }
    opts.max_iters = a.max_iters;
    opts.sd_tolerance = a.tolerance;
    opts.initial_step = [step[0], step[1]];
    let similarity = ctx
        .as_ref()
        .map(|c| GpuSimilarity::new(&c.device))
        .transpose()?;
    let gpu = ctx.as_ref().zip(similarity.as_ref()).map(|(c, s)| Gpu {
        device: &c.device,
        queue: &c.queue,
        similarity: s,
    });
    let n_levels = opts.levels.len();
    let mut li = 0;
    let outcome = reg::register(gpu, &views, init, &opts, &mut |r| {
        li += 1;
        eprintln!(
            "level {li}/{n_levels} ({}x{}): {} {:.6} after {} iterations, {} DRRs, {:.2} s{}{}",
            r.cols,
            r.rows,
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
        );
    })?;
    let file = reg::ResultFile {
        outcome: &outcome,
        method: format!("{:?}", a.method).to_lowercase(),
        init: init.to_array(),
        adapter: ctx.as_ref().map(|c| c.adapter_line()),
        i0: i0s,
    };
    let json = serde_json::to_string_pretty(&file)? + "\n";
    lfdrr::output::write_atomic(&a.out, json.as_bytes())?;
    if let Some(o) = &a.overlay {
        write_overlay(o, &views, &outcome)?;
    }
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
        outcome.converged,
        "the registration did not converge (result written with \"converged\": false: raise \
         --max-iters or --tolerance, or start closer)"
    );
    Ok(())
}

/// Renders each view at the result and writes the checkerboards side by side (same rows) or
/// one under the other.
fn write_overlay(path: &Path, views: &[View], outcome: &Outcome) -> Result<()> {
    let pose = Pose::from_array(outcome.pose);
    let mut tiles = Vec::new();
    for v in views {
        let p = reg::pose_in_view(&pose, &v.view_from_reference);
        let drr = v.projector.project(&v.geometry, &[p])?;
        let d = v.geometry.detector;
        tiles.push((
            lfdrr::register::overlay::checkerboard(
                &drr,
                &v.xray.pixels,
                d.cols as usize,
                d.rows as usize,
            ),
            d.cols as usize,
            d.rows as usize,
        ));
    }
    let rows = tiles.iter().map(|t| t.2).max().unwrap_or(0);
    let cols: usize = tiles.iter().map(|t| t.1).sum();
    let mut out = vec![0.0f32; rows * cols];
    let mut x0 = 0;
    for (img, c, r) in &tiles {
        for row in 0..*r {
            out[row * cols + x0..row * cols + x0 + c].copy_from_slice(&img[row * c..(row + 1) * c]);
        }
        x0 += c;
    }
    let png = lfdrr::output::png_bytes(&out, cols, rows, Some((0.0, 1.0)));
    lfdrr::output::write_atomic(path, &png)?;
    Ok(())
}
