//! `lfdrr render`: DRRs of a CT at one pose or a list of poses, exact or ray-marched.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;

use super::field::FieldRender;
use super::{GeometryArgs, LabelArgs, Method, OutputQuantity, QuantityArgs, SamplingArg, TexelArg};
use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::session::DeviceChoice;
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::materials::{to_quantity, PartProjectors};
use lfdrr::render::projector::Raymarch;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume};
use lfdrr::render::DensityPart;
use lfdrr::request::{Fallback, Limits, RenderRequest};
use lfdrr::volume::Volume;

#[derive(Args)]
pub struct RenderArgs {
    /// CT: .nii, .nii.gz, .mha, .mhd, or a directory holding one DICOM CT series. With --lf,
    /// optional: the field is then checked against it and it serves --fallback raymarch.
    #[arg(long)]
    ct: Option<PathBuf>,
    /// A baked light field (Zarr store from `lfdrr bake`): render from it (16 taps per pixel).
    #[arg(long = "light-field", visible_alias = "lf")]
    light_field: Option<PathBuf>,
    /// With --lf: what to do with a pose outside the field's projection space: `refuse` (or
    /// `none`: an error naming the violated bound) or `raymarch` (ray-march it through --ct).
    #[arg(long, default_value = "refuse", value_parser = |s: &str| s.parse::<Fallback>())]
    fallback: Fallback,
    /// With --lf: where the light field is rendered: `auto` (the CPU renderer when the GPU
    /// adapter is itself a CPU, e.g. lavapipe; the GPU otherwise; `lfdrr info` says which),
    /// `gpu` (the WGSL renderer on the adapter) or `cpu` (the native CPU renderer, bitwise the
    /// GPU renderer's CPU twin). The ray-march fallback always runs on the adapter.
    #[arg(long, default_value = "auto", value_parser = |s: &str| s.parse::<DeviceChoice>())]
    device: DeviceChoice,
    /// exact (CPU f64 Siddon, the reference) or raymarch (GPU trilinear).
    #[arg(long, value_enum, default_value = "raymarch")]
    method: Method,
    /// Ray-march step, voxels (maximum; steps are shortened to fit the clipped line exactly).
    #[arg(long, default_value_t = lfdrr::render::raymarch::STEP_DEFAULT_VOX)]
    step: f32,
    /// Patient pose rx,ry,rz,tx,ty,tz: degrees about the beam axes (x, then y, then z) and mm.
    #[arg(long, allow_hyphen_values = true)]
    pose: Option<String>,
    /// File of poses, one rx,ry,rz,tx,ty,tz per line (# comments); the volume is uploaded once.
    #[arg(long)]
    poses: Option<PathBuf>,
    #[command(flatten)]
    geometry: GeometryArgs,
    #[command(flatten)]
    quantity: QuantityArgs,
    #[command(flatten)]
    beam: super::BeamArgs,
    #[command(flatten)]
    labels: LabelArgs,
    #[command(flatten)]
    hu_table: super::HuTableArgs,
    /// Volume texture sampling of the ray-march.
    #[arg(long, value_enum, default_value = "auto")]
    sampling: SamplingArg,
    /// Volume texel format of the ray-march [default: r16float
    /// (`raymarch::RAYMARCH_TEXELS`): the error of r32float at less time; docs/performance.md].
    #[arg(long, value_enum)]
    texels: Option<TexelArg>,
    /// Images rendered per batch: each batch is written (by a thread, and flushed to disk)
    /// while the next renders [default: about 8 MiB of images, e.g. 8 DRRs of 512²].
    #[arg(long)]
    batch: Option<usize>,
    /// Output: .exr (float32 `Y`), .npy (float32 rows x cols; a stack n x rows x cols for --poses),
    /// .png (16-bit windowed preview) or .dcm (DICOM RT Image, with the beam's geometry and, from
    /// a DICOM CT, its study and frame of reference). Several poses to .exr/.png/.dcm write
    /// NAME_0000.EXT, ...
    #[arg(long)]
    out: PathBuf,
}

/// A CT's ray-march, set up once (pipelines built, volume uploaded: one texture per density
/// part the beam needs) for every batch of poses.
struct March {
    ctx: lfdrr::gpu::GpuContext,
    march: GpuRaymarcher,
    volumes: Vec<GpuVolume>,
    step_vox: f32,
}

impl March {
    /// The ray-march `a` asks for (`--step`, `--sampling`, `--texels`).
    fn new(vol: &Volume, parts: &[DensityPart], a: &RenderArgs) -> Result<Self> {
        let ctx = super::gpu()?;
        tracing::info!("adapter: {}", ctx.adapter_line());
        let format = TexelArg::or_default(a.texels, lfdrr::render::raymarch::RAYMARCH_TEXELS);
        let sampling = match a.sampling {
            SamplingArg::Auto => GpuRaymarcher::preferred_sampling(&ctx.device, format),
            SamplingArg::Hardware => Sampling::Hardware,
            SamplingArg::Manual => Sampling::Manual,
        };
        let march = GpuRaymarcher::new(&ctx.device, sampling)?;
        let volumes = parts
            .iter()
            .map(|&p| GpuVolume::upload_part(&ctx.device, &ctx.queue, vol, p, format, true))
            .collect::<lfdrr::Result<_>>()?;
        Ok(March {
            ctx,
            march,
            volumes,
            step_vox: a.step,
        })
    }

    fn projectors(&self) -> PartProjectors<Raymarch<'_>> {
        PartProjectors {
            parts: (self.volumes.iter())
                .map(|v| super::raymarch(&self.ctx, &self.march, v, self.step_vox))
                .collect(),
        }
    }
}

/// What `lfdrr render` renders with, built once.
enum Source {
    Field(Box<FieldRender>),
    Exact(PartProjectors<ExactRenderer>),
    March(Box<March>),
}

impl Source {
    /// The path-length images of `poses`, concatenated: the WEPL (mm), or the water and bone
    /// path lengths (mm·g/cm³) for a beam through two materials.
    fn render(&self, geo: &BeamGeometry, poses: &[Pose], two: bool) -> Result<Vec<Vec<f32>>> {
        Ok(match self {
            Source::Field(f) => f.path_lengths(poses, two)?,
            Source::Exact(r) => r.path_lengths(geo, poses)?,
            Source::March(m) => m.projectors().path_lengths(geo, poses)?,
        })
    }
}

/// Images per batch: rendering goes on while the writer thread writes the previous batch (and
/// the disk flushes it), so that a long list of poses costs little more than its rendering.
/// About 8 MiB of f32 per batch (8 DRRs of 512²), at least one image.
fn batch_len(pixels: usize) -> usize {
    ((8usize << 20) / (4 * pixels.max(1))).max(1)
}

/// The library's render request of the flags and `poses`, validated.
fn request_of(a: &RenderArgs, poses: &[Pose]) -> Result<RenderRequest> {
    let mut request = RenderRequest {
        geometry: a.geometry.spec()?,
        poses: poses.iter().map(Pose::to_array).collect(),
        quantity: match a.quantity.quantity {
            OutputQuantity::Physics(q) => q,
            OutputQuantity::PathLength => lfdrr::physics::Quantity::Wepl,
        },
        mu_water: a.quantity.mu_water,
        fallback: a.fallback,
        ..RenderRequest::default()
    };
    a.beam.apply(&mut request)?;
    request.validate(&Limits::default())?;
    Ok(request)
}

/// The CT of `--ct` as the flags read it (HU table, labels, bone fraction).
fn load_ct(a: &RenderArgs, ct: &std::path::Path, path_length: bool) -> Result<Volume> {
    let t = Instant::now();
    let vol = a
        .beam
        .split(a.labels.apply(a.hu_table.load(ct)?, path_length)?)?;
    tracing::info!(
        "loaded {} ({:?} voxels, {:?} mm) in {:.2} s",
        ct.display(),
        vol.dims,
        vol.spacing_mm,
        t.elapsed().as_secs_f64()
    );
    Ok(vol)
}

/// What renders (the field, or the CT by the exact renderer or the ray-march), its geometry
/// and its name for the log and the RT Images.
fn source_of(
    a: &RenderArgs,
    vol: Option<&Volume>,
    request: &RenderRequest,
    beam: &lfdrr::physics::Beam,
) -> Result<(Source, BeamGeometry, String)> {
    if let Some(field) = &a.light_field {
        let f = FieldRender::open(field, vol, request, a.step, a.device)?;
        let geo = f.geo;
        return Ok((Source::Field(Box::new(f)), geo, "light field".to_string()));
    }
    let Some(vol) = vol else {
        anyhow::bail!("give --ct (a CT to render) or --lf (a baked light field)");
    };
    let geo = request.for_volume(vol, &Limits::default())?.geo;
    let parts = DensityPart::for_beam(beam);
    let source = match a.method {
        Method::Exact => Source::Exact(PartProjectors {
            parts: parts
                .iter()
                .map(|&p| ExactRenderer::of_part(vol, p))
                .collect(),
        }),
        Method::Raymarch => Source::March(Box::new(March::new(vol, &parts, a)?)),
    };
    let method = format!("{:?}", a.method).to_lowercase();
    let what = match beam.two_materials() {
        true => format!("{method}, {}", beam.describe()),
        false => method,
    };
    Ok((source, geo, what))
}

/// Where `n` images go: non-DICOM output by a thread that writes while later batches render
/// (the stack writer), DICOM RT Images (which carry each pose) one file per image, written
/// after each batch (their paths).
fn outputs(
    out: &std::path::Path,
    format: lfdrr::output::ImageFormat,
    n: usize,
    [cols, rows]: [usize; 2],
) -> Result<(Option<lfdrr::output::StackWriter>, Vec<std::path::PathBuf>)> {
    let stack = if format == lfdrr::output::ImageFormat::Dicom {
        None
    } else {
        Some(lfdrr::output::StackWriter::create(out, n, cols, rows)?)
    };
    let dicom_paths = if n == 1 {
        vec![out.to_path_buf()]
    } else {
        lfdrr::output::stack_paths(out, n)
    };
    Ok((stack, dicom_paths))
}

pub fn run(a: RenderArgs) -> Result<()> {
    // Check the output format, the plan and its CT before any work.
    let format = lfdrr::output::ImageFormat::from_path(&a.out)?;
    let poses = super::poses_from(&a.pose, &a.poses)?;
    anyhow::ensure!(a.batch != Some(0), "--batch must be at least 1");
    let path_length = a.quantity.quantity == OutputQuantity::PathLength;
    anyhow::ensure!(
        !(path_length && a.beam.two_materials()),
        "--quantity path-length measures the --label structures, not a beam: drop --energy and \
         --spectrum"
    );
    let request = request_of(&a, &poses)?;
    let beam = request.beam()?;
    let plan_beam = a.geometry.plan_beam()?;
    // The CT's DICOM identity: for the plan's checks and an RT Image's references.
    let ct_refs = if plan_beam.is_some() || format == lfdrr::output::ImageFormat::Dicom {
        a.geometry
            .check_plan_ct(plan_beam.as_ref(), a.ct.as_deref())?
    } else {
        None
    };
    if a.light_field.is_none() && a.device != DeviceChoice::Auto {
        anyhow::bail!("--device chooses the light-field renderer: it needs --lf");
    }
    anyhow::ensure!(
        a.ct.is_some() || (!path_length && a.labels.is_empty()),
        "--labels and --quantity path-length restrict the CT: give --ct (a light field of labels \
         is baked with lfdrr bake --labels ... [--path-length], then rendered as any field)"
    );
    let vol = match &a.ct {
        Some(ct) => Some(load_ct(&a, ct, path_length)?),
        None => None,
    };
    let (source, geo, what) = source_of(&a, vol.as_ref(), &request, &beam)?;
    let map = match (&source, &vol) {
        (Source::Field(f), _) => f.beam_map(&beam),
        (_, Some(vol)) => std::sync::Arc::new(lfdrr::render::materials::beam_map(&beam, vol)),
        (_, None) => std::sync::Arc::new(beam.map_over([1.0; 2])),
    };
    let (cols, rows) = (geo.detector.cols as usize, geo.detector.rows as usize);
    let (mut stack, dicom_paths) = outputs(&a.out, format, poses.len(), [cols, rows])?;
    let (mut t_render, mut t_write) = (0.0, 0.0);
    let batch = a.batch.unwrap_or_else(|| batch_len(cols * rows));
    for (k, chunk) in poses.chunks(batch).enumerate() {
        let t = Instant::now();
        let lengths = source.render(&geo, chunk, beam.two_materials())?;
        let images = match a.quantity.quantity {
            OutputQuantity::Physics(q) => to_quantity(&map, q, lengths)?,
            OutputQuantity::PathLength => lengths.into_iter().next().unwrap_or_default(),
        };
        t_render += t.elapsed().as_secs_f64();
        let t = Instant::now();
        match stack.as_mut() {
            Some(w) => w.push(images)?,
            None => {
                let paths = &dicom_paths[k * batch..];
                for ((p, img), pose) in paths.iter().zip(images.chunks(cols * rows)).zip(chunk) {
                    let info = lfdrr::clinical::rtimage::RtImageInfo {
                        geo: &geo,
                        pose: *pose,
                        quantity: a.quantity.quantity.name(),
                        beam: plan_beam.as_ref(),
                        ct: ct_refs.as_ref(),
                        method: &what,
                    };
                    lfdrr::clinical::rtimage::write_rt_image(p, img, &info)?;
                }
            }
        }
        t_write += t.elapsed().as_secs_f64();
    }
    let t = Instant::now();
    let written = match stack {
        Some(w) => w.finish()?,
        None => dicom_paths,
    };
    t_write += t.elapsed().as_secs_f64();
    tracing::info!(
        "rendered {} DRR(s) ({what}) in {t_render:.3} s; waited {t_write:.3} s for the output",
        poses.len()
    );
    for w in &written {
        println!("{}", w.display());
    }
    Ok(())
}
