//! `lfdrr demo`: the main job on data lfdrr makes itself. Voxelizes the built-in thorax phantom,
//! plans and bakes a 2PP light field of it, renders the same DRRs with every projector (exact
//! CPU Siddon, GPU ray-march, the light field), compares each with the phantom's analytic line
//! integrals and the light field with the ray-march that baked it; writes the images (EXR +
//! PNG), the phantom (MetaImage) and the field (Zarr).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use super::GeometryArgs;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::Frame;
use lfdrr::geometry::Pose;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::layout::Slab2ppLayout;
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::compare;
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::projector::Projector;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::volume::phantom::Phantom;

#[derive(Args)]
pub struct DemoArgs {
    /// Folder for the phantom and the DRRs (created).
    #[arg(long, default_value = "lfdrr-demo")]
    out_dir: PathBuf,
    /// Phantom voxel size, mm (isotropic); the phantom spans 320 x 224 x 256 mm.
    #[arg(long, default_value_t = 2.0)]
    voxel: f64,
    /// Ray-march step, voxels.
    #[arg(long, default_value_t = lfdrr::render::raymarch::STEP_DEFAULT_VOX)]
    step: f32,
    /// Sample budget of the demo's light field (f16 samples).
    #[arg(long, default_value = "16MiB")]
    budget: String,
    /// Patient pose rx,ry,rz,tx,ty,tz (degrees, mm) of the second DRR pair (inside the
    /// reference projection space: |t| <= 20 mm, rotation <= 10 deg).
    #[arg(long, default_value = "5,-3,2,10,-5,8", allow_hyphen_values = true)]
    pose: String,
    #[command(flatten)]
    geometry: GeometryArgs,
}

pub fn run(a: DemoArgs) -> Result<()> {
    anyhow::ensure!(
        a.voxel.is_finite() && a.voxel >= 0.5,
        "--voxel {} mm: must be >= 0.5",
        a.voxel
    );
    std::fs::create_dir_all(&a.out_dir)
        .with_context(|| format!("creating {}", a.out_dir.display()))?;
    let phantom = Phantom::thorax();
    let vol = phantom_ct(&a, &phantom)?;

    let geo = a.geometry.build(vol.center_mm())?;
    let pose: Pose = a.pose.parse().map_err(|e| anyhow::anyhow!("--pose {e}"))?;
    let poses = [Pose::IDENTITY, pose];
    let (cols, rows) = (geo.detector.cols as usize, geo.detector.rows as usize);

    let analytic = analytic(&phantom, &geo, &poses);

    // The light field: plan and bake it on the GPU.
    let ctx = super::gpu()?;
    let (dev, q) = (&ctx.device, &ctx.queue);
    println!("adapter: {}", ctx.adapter_line());
    let space = ProjectionSpace::REFERENCE;
    let frame = Frame::of(&geo);
    let budget = super::field::parse_bytes(&a.budget)?;
    let param = lfdrr::lightfield::parameterization::Parameterization::TwoPlane;
    let layout = match super::field::plan_layout(param, &space, &vol, &frame, budget, 2)? {
        lfdrr::lightfield::parameterization::PlannedLayout::TwoPlane(l) => l,
        _ => unreachable!("the 2PP planner plans a 2PP layout"),
    };
    let sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float)?;
    let field_path = a.out_dir.join("phantom-2pp.zarr");
    let ct = BakeCt::new(&vol, &gv, &frame);
    bake_field(&a, &ctx, sampling, &ct, &layout, &field_path, budget)?;

    // Every projector renders the same poses (after one warm-up render), judged against the
    // phantom's analytic line integrals.
    let exact = ExactRenderer::new(&vol);
    let march = GpuRaymarcher::new(dev, sampling)?;
    let raymarch = super::raymarch(&ctx, &march, &gv, a.step);
    // No fallback here: the CT is already on the device for the ray-march row.
    // Rendered where `lfdrr render --lf` renders it by default (the CPU renderer on a CPU adapter).
    let (renderers, auto) = (Renderers::default(), DeviceChoice::Auto);
    let session = FieldSession::open(dev, q, &field_path, None, &renderers, auto)?;
    let lightfield = session.projector(dev, q);
    let projectors: [(&str, &dyn Projector); 3] = [
        ("exact", &exact),
        ("raymarch", &raymarch),
        ("lightfield", &lightfield),
    ];
    println!(
        "\n{:<10} {:>4} {:>10} {:>12} {:>12} {:>10}   (vs the analytic line integrals)",
        "method", "pose", "ms/DRR", "CC", "rel L2", "max |d| mm"
    );
    let mut results = Vec::new();
    for (tag, p) in projectors {
        p.project(&geo, &poses[..1])?;
        let t = Instant::now();
        let images = p.project(&geo, &poses)?;
        let ms = t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64;
        for (i, (img, truth)) in images
            .chunks(cols * rows)
            .zip(analytic.chunks(cols * rows))
            .enumerate()
        {
            let ag = compare(img, truth);
            println!(
                "{tag:<10} {i:>4} {ms:>10.1} {:>12.6} {:>12.2e} {:>10.3}",
                ag.cc, ag.rel_l2, ag.max_abs
            );
            for ext in ["exr", "png"] {
                let path = a.out_dir.join(format!("drr_{tag}_{i}.{ext}"));
                lfdrr::output::write_image(&path, img, cols, rows)?;
            }
        }
        results.push((p.name(), ms, images));
    }
    summarize(&a, &results, poses.len())
}

/// The phantom voxelized at `--voxel` and written as `phantom.mha`.
fn phantom_ct(a: &DemoArgs, phantom: &Phantom) -> Result<lfdrr::volume::Volume> {
    let dims = [320.0, 224.0, 256.0].map(|mm: f64| (mm / a.voxel).round() as usize);
    let t = Instant::now();
    let vol = phantom.voxelize(dims, [a.voxel; 3], 2)?;
    println!(
        "phantom: {:?} voxels of {} mm, voxelized in {:.2} s",
        dims,
        a.voxel,
        t.elapsed().as_secs_f64()
    );
    let ct_path = a.out_dir.join("phantom.mha");
    lfdrr::volume::metaimage::write_mha(&ct_path, &vol)?;
    println!("wrote {}", ct_path.display());
    Ok(vol)
}

/// The analytic truth of each pose's DRR: the phantom frame is the CT frame (axis-aligned,
/// centred at 0).
fn analytic(phantom: &Phantom, geo: &lfdrr::geometry::BeamGeometry, poses: &[Pose]) -> Vec<f32> {
    let cols = geo.detector.cols as usize;
    let mut analytic: Vec<f32> = Vec::new();
    for p in poses {
        let fan = geo.ray_fan(p);
        analytic.extend((0..fan.len()).map(|i| {
            let pix = fan.pixel_mm((i / cols) as f64, (i % cols) as f64);
            phantom.line_integral_mm(fan.source_mm, pix - fan.source_mm) as f32
        }));
    }
    analytic
}

/// Bakes the demo's 2PP field (f16, overwriting) and says so.
fn bake_field(
    a: &DemoArgs,
    ctx: &lfdrr::gpu::GpuContext,
    sampling: lfdrr::gpu::shaders::Sampling,
    ct: &BakeCt,
    layout: &Slab2ppLayout,
    field_path: &std::path::Path,
    budget: u64,
) -> Result<()> {
    let (dev, q) = (&ctx.device, &ctx.queue);
    let baker = GpuBaker::<Slab2ppLayout>::new(dev, sampling)?;
    let opts = BakeOptions {
        sample_type: SampleType::F16,
        step_vox: a.step,
        mode: lfdrr::lightfield::store::StoreMode::Overwrite,
        progress: super::progress_bar(),
        ..Default::default()
    };
    let rep = bake(dev, q, &baker, ct, layout, field_path, &opts)?;
    println!(
        "baked a 2PP light field (reference space, {} MiB f16 budget): {} samples in {:.1} s -> {}",
        budget >> 20,
        rep.samples,
        rep.seconds,
        field_path.display()
    );
    Ok(())
}

/// The ray-march against the exact renderer and the field against the ray-march that baked
/// it, and where the images are.
fn summarize(a: &DemoArgs, results: &[(String, f64, Vec<f32>)], n_poses: usize) -> Result<()> {
    let [(_, _, ex), (rm_name, rm_ms, rm), (lf_name, lf_ms, lf)] = results else {
        unreachable!("three projectors")
    };
    let ag = compare(rm, ex);
    println!(
        "\n{rm_name} vs exact: CC {:.6}, rel L2 {:.2e}, max |d| {:.3} mm (WEPL)",
        ag.cc, ag.rel_l2, ag.max_abs
    );
    let ag = compare(lf, rm);
    println!(
        "{lf_name} vs the ray-march that baked it: CC {:.6}, rel L2 {:.2e}, max |d| {:.3} mm; \
         {lf_ms:.1} ms/DRR vs {rm_ms:.1} ms/DRR ({:.0}x)",
        ag.cc,
        ag.rel_l2,
        ag.max_abs,
        rm_ms / lf_ms
    );
    println!(
        "(steady-state renders of {} poses; `lfdrr bench` times many poses)\nimages (WEPL, mm): \
         {}/drr_*.exr and 16-bit previews drr_*.png",
        n_poses,
        a.out_dir.display()
    );
    Ok(())
}
