//! `lfdrr render`: DRRs of a CT at one pose or a list of poses, exact or ray-marched.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;

use super::{GeometryArgs, LabelArgs, Method, OutputQuantity, QuantityArgs, SamplingArg, TexelArg};
use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::session::DeviceChoice;
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};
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
    /// With --lf: what to do with a pose outside the field's projection space: `none` (an
    /// error naming the violated bound) or `raymarch` (ray-march it through --ct).
    #[arg(long, default_value = "none", value_parser = ["none", "raymarch"])]
    fallback: String,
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
    labels: LabelArgs,
    /// Volume texture sampling of the ray-march.
    #[arg(long, value_enum, default_value = "auto")]
    sampling: SamplingArg,
    /// Volume texel format of the ray-march.
    #[arg(long, value_enum, default_value = "r32float")]
    texels: TexelArg,
    /// Output: .exr (float32 `Y`), .npy (float32 rows x cols; a stack n x rows x cols for --poses),
    /// .png (16-bit windowed preview) or .dcm (DICOM RT Image, with the beam's geometry and, from
    /// a DICOM CT, its study and frame of reference). Several poses to .exr/.png/.dcm write
    /// NAME_0000.EXT, ...
    #[arg(long)]
    out: PathBuf,
}

/// Ray-march options.
#[derive(Clone, Copy, Debug)]
pub struct MarchOptions {
    pub step: f32,
    pub sampling: SamplingArg,
    pub texels: TexelArg,
}

/// Renders `poses` of `vol` with `method`, returning WEPL images (mm) concatenated.
pub fn render_wepl(
    vol: &Volume,
    geo: &BeamGeometry,
    poses: &[Pose],
    method: Method,
    march: MarchOptions,
) -> Result<Vec<f32>> {
    let fans: Vec<_> = poses.iter().map(|p| geo.ray_fan(p)).collect();
    match method {
        Method::Exact => {
            let r = ExactRenderer::new(vol);
            Ok(fans.iter().flat_map(|f| r.render(f)).collect())
        }
        Method::Raymarch => {
            let ctx = super::gpu()?;
            tracing::info!("adapter: {}", ctx.adapter_line());
            let format = match march.texels {
                TexelArg::R32float => TexelFormat::R32Float,
                TexelArg::R16float => TexelFormat::R16Float,
            };
            let sampling = match march.sampling {
                SamplingArg::Auto => GpuRaymarcher::preferred_sampling(&ctx.device, format),
                SamplingArg::Hardware => Sampling::Hardware,
                SamplingArg::Manual => Sampling::Manual,
            };
            let rm = GpuRaymarcher::new(&ctx.device, sampling)?;
            let gv = GpuVolume::upload(&ctx.device, &ctx.queue, vol, format)?;
            let params: Vec<_> = fans
                .iter()
                .map(|f| FanParams::new(&gv.voxel_from_world, f))
                .collect();
            Ok(rm.render(
                &ctx.device,
                &ctx.queue,
                &gv,
                &params,
                [geo.detector.cols, geo.detector.rows],
                march.step,
            )?)
        }
    }
}

pub fn run(a: RenderArgs) -> Result<()> {
    // Check the output format, the plan and its CT before any work.
    let format = lfdrr::output::ImageFormat::from_path(&a.out)?;
    let poses = super::poses_from(&a.pose, &a.poses)?;
    let beam = a.geometry.plan_beam()?;
    // The CT's DICOM identity: for the plan's checks and an RT Image's references.
    let ct_refs = if beam.is_some() || format == lfdrr::output::ImageFormat::Dicom {
        a.geometry.check_plan_ct(beam.as_ref(), a.ct.as_deref())?
    } else {
        None
    };
    if a.light_field.is_none() && a.device != DeviceChoice::Auto {
        anyhow::bail!("--device chooses the light-field renderer: it needs --lf");
    }
    let path_length = a.quantity.quantity == OutputQuantity::PathLength;
    anyhow::ensure!(
        a.ct.is_some() || (!path_length && a.labels.is_empty()),
        "--labels and --quantity path-length restrict the CT: give --ct (a light field of labels \
         is baked with lfdrr bake --labels ... [--path-length], then rendered as any field)"
    );
    let vol = match &a.ct {
        Some(ct) => {
            let t = Instant::now();
            let vol = a.labels.apply(lfdrr::volume::load(ct)?, path_length)?;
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
    let t = Instant::now();
    let (mut images, geo, what) = match &a.light_field {
        Some(field) => {
            let (images, geo) = super::field::render_field(
                field,
                vol.as_ref(),
                &a.geometry,
                &poses,
                a.fallback == "raymarch",
                a.step,
                a.device,
            )?;
            (images, geo, "light field".to_string())
        }
        None => {
            let Some(vol) = vol.as_ref() else {
                anyhow::bail!("give --ct (a CT to render) or --lf (a baked light field)");
            };
            let geo = a.geometry.build(vol.center_mm())?;
            let images = render_wepl(
                vol,
                &geo,
                &poses,
                a.method,
                MarchOptions {
                    step: a.step,
                    sampling: a.sampling,
                    texels: a.texels,
                },
            )?;
            (images, geo, format!("{:?}", a.method).to_lowercase())
        }
    };
    tracing::info!(
        "rendered {} DRR(s) ({what}) in {:.3} s",
        poses.len(),
        t.elapsed().as_secs_f64()
    );
    a.quantity.quantity.apply(&mut images, a.quantity.mu_water);
    let (cols, rows) = (geo.detector.cols as usize, geo.detector.rows as usize);
    let written = if format == lfdrr::output::ImageFormat::Dicom {
        let paths = if poses.len() == 1 {
            vec![a.out.clone()]
        } else {
            lfdrr::output::stack_paths(&a.out, poses.len())
        };
        let quantity = a.quantity.quantity.name();
        for ((p, img), pose) in paths.iter().zip(images.chunks(cols * rows)).zip(&poses) {
            let info = lfdrr::clinical::rtimage::RtImageInfo {
                geo: &geo,
                pose: *pose,
                quantity,
                beam: beam.as_ref(),
                ct: ct_refs.as_ref(),
                method: &what,
            };
            lfdrr::clinical::rtimage::write_rt_image(p, img, &info)?;
        }
        paths
    } else if poses.len() == 1 {
        lfdrr::output::write_image(&a.out, &images, cols, rows)?;
        vec![a.out.clone()]
    } else {
        lfdrr::output::write_stack(&a.out, &images, poses.len(), cols, rows)?
    };
    for w in &written {
        println!("{}", w.display());
    }
    Ok(())
}
