//! `lfdrr demo`: the main job on data lfdrr makes itself. Voxelizes the built-in thorax phantom,
//! renders DRRs exactly and by GPU ray-march, compares both with the phantom's analytic line
//! integrals, then plans, bakes and renders a 2PP light field of it and compares that with the
//! ray-march; writes the images (EXR + PNG), the phantom (MetaImage) and the field (Zarr).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use super::render::{render_wepl, MarchOptions};
use super::{GeometryArgs, Method, SamplingArg, TexelArg};
use lfdrr::geometry::Pose;
use lfdrr::lightfield::bake::{bake_2pp, BakeOptions, GpuBaker2pp};
use lfdrr::lightfield::field::Frame;
use lfdrr::lightfield::layout_2pp::Slab2ppLayout;
use lfdrr::lightfield::session::FieldSession;
use lfdrr::lightfield::space::ProjectionSpace;
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::compare;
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
    let dims = [
        (320.0 / a.voxel).round() as usize,
        (224.0 / a.voxel).round() as usize,
        (256.0 / a.voxel).round() as usize,
    ];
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

    let geo = a.geometry.build(vol.center_mm())?;
    let pose: Pose = a.pose.parse().map_err(|e| anyhow::anyhow!("--pose {e}"))?;
    let poses = [Pose::IDENTITY, pose];
    let (cols, rows) = (geo.detector.cols as usize, geo.detector.rows as usize);

    // Analytic truth: the phantom frame is the CT frame (axis-aligned, centred at 0).
    let analytic: Vec<f32> = poses
        .iter()
        .flat_map(|p| {
            let fan = geo.ray_fan(p);
            let mut img = vec![0.0f32; fan.len()];
            for (i, v) in img.iter_mut().enumerate() {
                let (r, c) = ((i / cols) as f64, (i % cols) as f64);
                let pix = fan.pixel_mm(r, c);
                *v = phantom.line_integral_mm(fan.source_mm, pix - fan.source_mm) as f32;
            }
            img
        })
        .collect();

    let march = MarchOptions {
        step: a.step,
        sampling: SamplingArg::Auto,
        texels: TexelArg::R32float,
    };
    println!(
        "\n{:<10} {:>8} {:>10} {:>12} {:>12} {:>10}",
        "method", "pose", "ms", "CC", "rel L2", "max |d| mm"
    );
    let mut results = Vec::new();
    for method in [Method::Exact, Method::Raymarch] {
        let t = Instant::now();
        let images = render_wepl(&vol, &geo, &poses, method, march)?;
        let ms = t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64;
        for (i, (img, truth)) in images
            .chunks(cols * rows)
            .zip(analytic.chunks(cols * rows))
            .enumerate()
        {
            let ag = compare(img, truth);
            println!(
                "{:<10} {:>8} {:>10.1} {:>12.6} {:>12.2e} {:>10.3}",
                format!("{method:?}").to_lowercase(),
                i,
                ms,
                ag.cc,
                ag.rel_l2,
                ag.max_abs
            );
            let name = format!("drr_{}_{i}", format!("{method:?}").to_lowercase());
            for ext in ["exr", "png"] {
                let p = a.out_dir.join(format!("{name}.{ext}"));
                lfdrr::output::write_image(&p, img, cols, rows)?;
            }
        }
        results.push(images);
    }
    let ag = compare(&results[1], &results[0]);
    println!(
        "\nraymarch (h = {}) vs exact: CC {:.6}, rel L2 {:.2e}, max |d| {:.3} mm (WEPL)",
        a.step, ag.cc, ag.rel_l2, ag.max_abs
    );

    // The light field: plan, bake, render the same poses from it.
    let space = ProjectionSpace::REFERENCE;
    let frame = Frame::of(&geo);
    let budget = super::field::parse_bytes(&a.budget)?;
    let config = super::field::plan_config(&space, &vol, &frame, budget, 2)?;
    let layout = Slab2ppLayout::new(&space, config)?;
    let ctx = super::gpu()?;
    let sampling = GpuRaymarcher::preferred_sampling(&ctx.device, TexelFormat::R32Float);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float)?;
    let baker = GpuBaker2pp::new(&ctx.device, sampling)?;
    let field_path = a.out_dir.join("phantom-2pp.zarr");
    let opts = BakeOptions {
        sample_type: SampleType::F16,
        step_vox: a.step,
        overwrite: true,
        progress: true,
        ..Default::default()
    };
    let rep = bake_2pp(
        &ctx.device,
        &ctx.queue,
        &baker,
        &gv,
        &vol,
        &layout,
        &frame,
        &field_path,
        &opts,
    )?;
    println!(
        "\nbaked a 2PP light field (reference space, {} MiB f16 budget): {} samples in {:.1} s -> {}",
        budget >> 20,
        rep.samples,
        rep.seconds,
        field_path.display()
    );
    let session = FieldSession::open(&ctx.device, &ctx.queue, &field_path, Some(&vol))?;
    session.render(&ctx.device, &ctx.queue, &geo, &poses[..1], false, a.step)?; // warm-up
    let t = Instant::now();
    let (lf, _) = session.render(&ctx.device, &ctx.queue, &geo, &poses, false, a.step)?;
    let lf_ms = t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64;
    let rm = GpuRaymarcher::new(&ctx.device, sampling)?;
    let params: Vec<_> = poses
        .iter()
        .map(|p| lfdrr::render::raymarch::FanParams::new(&gv.voxel_from_world, &geo.ray_fan(p)))
        .collect();
    rm.render(
        &ctx.device,
        &ctx.queue,
        &gv,
        &params[..1],
        geo.detector.cols,
        geo.detector.rows,
        a.step,
    )?;
    let t = Instant::now();
    let marched = rm.render(
        &ctx.device,
        &ctx.queue,
        &gv,
        &params,
        geo.detector.cols,
        geo.detector.rows,
        a.step,
    )?;
    let rm_ms = t.elapsed().as_secs_f64() * 1e3 / poses.len() as f64;
    for (i, (img, truth)) in lf
        .chunks(cols * rows)
        .zip(marched.chunks(cols * rows))
        .enumerate()
    {
        let ag = compare(img, truth);
        println!(
            "2PP pose {i}: {lf_ms:.1} ms/DRR vs ray-march {rm_ms:.1} ms/DRR ({:.0}x); vs ray-march CC {:.6}, rel L2 {:.2e}",
            rm_ms / lf_ms,
            ag.cc,
            ag.rel_l2
        );
        for ext in ["exr", "png"] {
            lfdrr::output::write_image(
                &a.out_dir.join(format!("drr_lightfield_{i}.{ext}")),
                img,
                cols,
                rows,
            )?;
        }
    }
    println!(
        "(ms include device creation and volume upload for the ray-march; `lfdrr bench` times \
         steady-state renders)\nimages (WEPL, mm): {}/drr_*.exr and 16-bit previews drr_*.png",
        a.out_dir.display()
    );
    Ok(())
}
