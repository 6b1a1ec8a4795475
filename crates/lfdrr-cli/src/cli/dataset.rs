//! `lfdrr dataset`: DRRs of many CTs at many poses into one Zarr v3 store on one machine, the
//! store `lfdrr.distributed.dataset` writes from a Dask cluster (docs/scale.md).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use super::field::FieldRender;
use super::{GeometryArgs, OutputQuantity, QuantityArgs};
use lfdrr::dataset::{DatasetShape, DatasetStore};
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{Frame, Pose};
use lfdrr::lightfield::bake::{BakeCt, BakeOptions, BakeStep};
use lfdrr::lightfield::parameterization::{Parameterization, PlannedLayout};
use lfdrr::lightfield::plan::ct_z_range_beam;
use lfdrr::lightfield::session::DeviceChoice;
use lfdrr::lightfield::store::{SampleType, StoreMode};
use lfdrr::render::materials::{to_quantity, PartProjectors};
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume};
use lfdrr::request::{Limits, RenderRequest};
use lfdrr::volume::Volume;

/// From this many poses per CT, `--method auto` bakes a light field (docs/scale.md: the bake
/// pays off from a few tens of DRRs per CT on the machines measured there).
const AUTO_FIELD_POSES: usize = 200;

#[derive(Args)]
pub struct DatasetArgs {
    /// A CT (repeatable): .nii, .nii.gz, .mha, .mhd, or a DICOM series directory.
    #[arg(long, required = true)]
    ct: Vec<PathBuf>,
    /// The poses, one `rx,ry,rz,tx,ty,tz` per line (degrees, mm; `#` comments), rendered for
    /// every CT.
    #[arg(long)]
    poses: PathBuf,
    /// `lightfield` (each CT's field baked into --fields, or reused when one of these settings
    /// is there), `raymarch` (the GPU ray-march of every DRR), or `auto` (the light field from
    /// 200 poses per CT).
    #[arg(long, default_value = "lightfield", value_parser = ["lightfield", "raymarch", "auto"])]
    method: String,
    /// Where the light fields go, one per CT named by its content hash [default: OUT.fields].
    #[arg(long)]
    fields: Option<PathBuf>,
    /// The fields' projection space: `reference`, `quality-test` or a TOML file.
    #[arg(long, default_value = "reference")]
    space: String,
    /// Memory budget of each field's samples (2PP, f16, planned as `lfdrr bake` plans).
    #[arg(long, default_value = "128MiB")]
    budget: String,
    /// Poses per chunk of the store (one chunk is one write).
    #[arg(long, default_value_t = 32)]
    chunk_poses: usize,
    /// Ray-march step, voxels.
    #[arg(long, default_value_t = lfdrr::render::raymarch::STEP_DEFAULT_VOX)]
    step: f32,
    #[command(flatten)]
    geometry: GeometryArgs,
    #[command(flatten)]
    quantity: QuantityArgs,
    /// The dataset store (a Zarr v3 directory). Run again with the same arguments, a killed
    /// run renders only the chunks it had not written.
    #[arg(long)]
    out: PathBuf,
}

/// One CT's DRRs, chunk by chunk, from its field or its ray-march.
enum Source {
    Field(Box<FieldRender>),
    March(Box<March>),
}

/// A CT uploaded for the GPU ray-march.
struct March {
    ctx: lfdrr::gpu::GpuContext,
    march: GpuRaymarcher,
    volume: GpuVolume,
    step: f32,
}

pub fn run(a: DatasetArgs) -> Result<()> {
    let poses = super::poses_from(&None, &Some(a.poses.clone()))?;
    let OutputQuantity::Physics(quantity) = a.quantity.quantity else {
        anyhow::bail!("--quantity path-length needs --labels: a dataset is of line integrals, WEPL or intensity");
    };
    let request = RenderRequest {
        geometry: a.geometry.spec()?,
        poses: poses.iter().map(Pose::to_array).collect(),
        quantity,
        mu_water: a.quantity.mu_water,
        ..RenderRequest::default()
    };
    request.validate(&Limits::default())?;
    anyhow::ensure!(a.chunk_poses >= 1, "--chunk-poses must be at least 1");
    let budget = super::field::parse_bytes(&a.budget).context("--budget")?;
    let space = ProjectionSpace::load(&a.space)?;
    let fields_dir = a.fields.clone().unwrap_or_else(|| {
        let mut s = a.out.clone().into_os_string();
        s.push(".fields");
        PathBuf::from(s)
    });
    let lightfield = match a.method.as_str() {
        "auto" => poses.len() >= AUTO_FIELD_POSES,
        m => m == "lightfield",
    };

    // Every CT read (and its identity known) before the store is made.
    let t = Instant::now();
    let volumes: Vec<Volume> = (a.ct.iter())
        .map(|p| Ok(lfdrr::volume::load(p)?))
        .collect::<Result<_>>()?;
    tracing::info!(
        "read {} CT(s) in {:.1} s",
        volumes.len(),
        t.elapsed().as_secs_f64()
    );
    let field_paths: Vec<Option<PathBuf>> = (volumes.iter())
        .map(|v| lightfield.then(|| fields_dir.join(format!("{}.zarr", v.content_hash()))))
        .collect();
    let attributes = attributes(&a, &request, &volumes, &field_paths)?;

    // The detector is the request's for every CT (a field's geometry differs in its frame).
    let detector = request.for_volume(&volumes[0], &Limits::default())?.geo;
    let (store, done) = open_store(&a, &attributes, &poses, &volumes, &detector)?;
    let mut rendered = 0usize;
    let t = Instant::now();
    for (c, (vol, field)) in volumes.iter().zip(&field_paths).enumerate() {
        if done[c].iter().all(|d| *d) {
            continue;
        }
        let source = match field {
            Some(f) => {
                bake_field(vol, f, &space, budget)?;
                let f = FieldRender::open(f, Some(vol), &request, a.step, DeviceChoice::Auto)?;
                Source::Field(Box::new(f))
            }
            None => Source::march(vol, a.step)?,
        };
        let geo = match &source {
            Source::Field(f) => f.geo,
            Source::March(_) => request.for_volume(vol, &Limits::default())?.geo,
        };
        let map = match &source {
            Source::Field(f) => f.beam_map(&request.beam()?),
            Source::March(_) => {
                std::sync::Arc::new(lfdrr::render::materials::beam_map(&request.beam()?, vol))
            }
        };
        for k in 0..store.n_chunks() {
            if done[c][k as usize] {
                continue;
            }
            let chunk = &poses[store.chunk_poses(k)];
            let lengths = source.path_lengths(&geo, chunk)?;
            store.write_chunk(c as u64, k, &to_quantity(&map, quantity, lengths)?)?;
            rendered += chunk.len();
        }
        tracing::info!(
            "CT {} of {}: {} done",
            c + 1,
            volumes.len(),
            a.ct[c].display()
        );
    }
    let secs = t.elapsed().as_secs_f64();
    println!(
        "{rendered} DRR(s) rendered in {secs:.1} s ({:.1} per second, bakes included); wrote {}",
        rendered as f64 / secs.max(1e-9),
        a.out.display()
    );
    Ok(())
}

impl Source {
    fn march(vol: &Volume, step: f32) -> Result<Source> {
        let ctx = super::gpu()?;
        tracing::info!("adapter: {}", ctx.adapter_line());
        let format = lfdrr::render::raymarch::RAYMARCH_TEXELS;
        let march = GpuRaymarcher::new(
            &ctx.device,
            GpuRaymarcher::preferred_sampling(&ctx.device, format),
        )?;
        let volume = GpuVolume::upload(&ctx.device, &ctx.queue, vol, format)?;
        Ok(Source::March(Box::new(March {
            ctx,
            march,
            volume,
            step,
        })))
    }

    fn path_lengths(
        &self,
        geo: &lfdrr::geometry::BeamGeometry,
        poses: &[Pose],
    ) -> Result<Vec<Vec<f32>>> {
        Ok(match self {
            Source::Field(f) => f.path_lengths(poses, false)?,
            Source::March(m) => PartProjectors {
                parts: vec![super::raymarch(&m.ctx, &m.march, &m.volume, m.step)],
            }
            .path_lengths(geo, poses)?,
        })
    }
}

/// Bakes `vol`'s field into `path` as `lfdrr bake` would with these options and its defaults
/// (2PP, f16, auto step), or keeps the one there of the same settings.
fn bake_field(vol: &Volume, path: &Path, space: &ProjectionSpace, budget: u64) -> Result<()> {
    let frame = Frame {
        gantry_deg: 0.0,
        isocenter_mm: vol.center_mm().to_array(),
    };
    let sample_type = SampleType::F16;
    let z_range = ct_z_range_beam(vol, &frame.ct_from_beam());
    let plan = PlannedLayout::plan(
        Parameterization::TwoPlane,
        space,
        z_range,
        budget,
        sample_type.bytes() as u64,
    )?;
    let ctx = super::gpu()?;
    let gv = GpuVolume::upload(
        &ctx.device,
        &ctx.queue,
        vol,
        lfdrr::lightfield::bake::BAKE_TEXELS,
    )?;
    let opts = BakeOptions {
        sample_type,
        step_vox: plan.layout.step_vox(BakeStep::Auto, vol, &frame),
        mode: StoreMode::Resume,
        progress: super::progress_bar(),
        ..BakeOptions::default()
    };
    let sampling = GpuRaymarcher::preferred_sampling(&ctx.device, gv.format);
    let ct = BakeCt::new(vol, &gv, &frame);
    let rep = plan
        .layout
        .bake(&ctx.device, &ctx.queue, sampling, &ct, path, &opts)?;
    tracing::info!(
        "{} {}",
        if rep.kept { "kept" } else { "baked" },
        path.display()
    );
    Ok(())
}

/// What the store records: the settings a rerun must repeat, and each CT's identity.
fn attributes(
    a: &DatasetArgs,
    request: &RenderRequest,
    volumes: &[Volume],
    fields: &[Option<PathBuf>],
) -> Result<serde_json::Value> {
    let cts: Vec<serde_json::Value> = (a.ct.iter().zip(volumes).zip(fields))
        .map(|((p, v), f)| {
            serde_json::json!({
                "path": p.display().to_string(),
                "content_hash": v.content_hash(),
                "shape": v.dims,
                "method": if f.is_some() { "lightfield" } else { "raymarch" },
                "field": f.as_ref().map(|f| f.display().to_string()),
            })
        })
        .collect();
    Ok(serde_json::json!({
        "geometry": serde_json::to_value(&request.geometry)?,
        "quantity": request.quantity.name(),
        "mu_water": request.mu_water,
        "beam": {},
        "step_vox": a.step,
        "chunk_poses": a.chunk_poses,
        "bake_options": {"budget": a.budget, "space": a.space},
        "cts": cts,
    }))
}

fn open_store(
    a: &DatasetArgs,
    attributes: &serde_json::Value,
    poses: &[Pose],
    volumes: &[Volume],
    geo: &lfdrr::geometry::BeamGeometry,
) -> Result<(DatasetStore, Vec<Vec<bool>>)> {
    let table: Vec<[f64; 6]> = poses.iter().map(Pose::to_array).collect();
    let tables = vec![table; volumes.len()];
    let shape = DatasetShape {
        poses: &tables,
        rows: geo.detector.rows as u64,
        cols: geo.detector.cols as u64,
        chunk_poses: a.chunk_poses as u64,
    };
    let (store, done) = DatasetStore::create_or_open(&a.out, attributes, &shape)?;
    let left: usize = done.iter().flatten().filter(|d| !**d).count();
    if left < done.iter().flatten().count() {
        tracing::info!(
            "{}: resuming, {left} of {} chunks left",
            a.out.display(),
            done.iter().flatten().count()
        );
    }
    Ok((store, done))
}
