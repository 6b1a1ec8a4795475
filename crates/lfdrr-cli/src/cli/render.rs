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
        Some(ct) => {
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
            Some(vol)
        }
        None => None,
    };
    let (source, geo, what) = match &a.light_field {
        Some(field) => {
            let f = FieldRender::open(field, vol.as_ref(), &request, a.step, a.device)?;
            let geo = f.geo;
            (Source::Field(Box::new(f)), geo, "light field".to_string())
        }
        None => {
            let Some(vol) = vol.as_ref() else {
                anyhow::bail!("give --ct (a CT to render) or --lf (a baked light field)");
            };
            let geo = request.for_volume(vol, &Limits::default())?.geo;
            let parts = DensityPart::for_beam(&beam);
            let source = match a.method {
                Method::Exact => Source::Exact(PartProjectors {
                    parts: parts
                        .iter()
                        .map(|&p| ExactRenderer::of_part(vol, p))
                        .collect(),
                }),
                Method::Raymarch => Source::March(Box::new(March::new(vol, &parts, &a)?)),
            };
            let method = format!("{:?}", a.method).to_lowercase();
            let what = match beam.two_materials() {
                true => format!("{method}, {}", beam.describe()),
                false => method,
            };
            (source, geo, what)
        }
    };
    let map = match (&source, &vol) {
        (Source::Field(f), _) => f.beam_map(&beam),
        (_, Some(vol)) => std::sync::Arc::new(lfdrr::render::materials::beam_map(&beam, vol)),
        (_, None) => std::sync::Arc::new(beam.map_over([1.0; 2])),
    };
    let (cols, rows) = (geo.detector.cols as usize, geo.detector.rows as usize);
    // Non-DICOM output is written by a thread while later batches render; DICOM RT Images
    // (which carry each pose) are written here after each batch.
    let mut stack = if format == lfdrr::output::ImageFormat::Dicom {
        None
    } else {
        Some(lfdrr::output::StackWriter::create(
            &a.out,
            poses.len(),
            cols,
            rows,
        )?)
    };
    let dicom_paths = if poses.len() == 1 {
        vec![a.out.clone()]
    } else {
        lfdrr::output::stack_paths(&a.out, poses.len())
    };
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
                let quantity = a.quantity.quantity.name();
                let paths = &dicom_paths[k * batch..];
                for ((p, img), pose) in paths.iter().zip(images.chunks(cols * rows)).zip(chunk) {
                    let info = lfdrr::clinical::rtimage::RtImageInfo {
                        geo: &geo,
                        pose: *pose,
                        quantity,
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
