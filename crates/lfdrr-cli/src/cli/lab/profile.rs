//! `lfdrr profile`: where each stage's time goes on this machine's adapter. For the ray-march,
//! the baker and the light-field renderers, every dispatch's host setup, submission, GPU time
//! (timestamp queries, where the adapter has them) and wait for the readback
//! (`lfdrr::gpu::profile`), against the call's wall time (the rest is host work around the
//! dispatches: fans, uploads, copies); the CPU renderer's wall time; the output's quantity and
//! encoding; and the adapter's floor: an empty dispatch with a 1 MiB readback, and a kernel
//! that reads a field's bytes once. Writes a Markdown table, machine and adapter named.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use clap::Args;

use crate::cli::GeometryArgs;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::{BeamGeometry, Frame, Pose};
use lfdrr::gpu::profile::{self, DispatchTiming, Floor};
use lfdrr::lightfield::bake::{self, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::layout::{Layout, Slab2ppLayout};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::physics::Quantity;
use lfdrr::render::projector::Projector;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};

#[derive(Args)]
pub struct ProfileArgs {
    /// CT to profile on (e.g. ../shared/data/chest_ct.nii.gz).
    #[arg(long)]
    ct: PathBuf,
    /// A baked light field of that CT to render (2PP or DPP); without it, the field baked by
    /// this profile is rendered.
    #[arg(long = "light-field", visible_alias = "lf")]
    light_field: Option<PathBuf>,
    /// Random valid poses rendered per call.
    #[arg(long, default_value_t = 4)]
    poses: usize,
    /// Timed calls per stage after one warm-up call; the fastest is reported.
    #[arg(long, default_value_t = 3)]
    repeat: usize,
    /// Sample budget of the 2PP field the profile bakes (f16), e.g. 4MiB.
    #[arg(long, default_value = "4MiB")]
    bake_budget: String,
    /// Where the profile's field is baked (replaced).
    #[arg(long, default_value = "target/profile-field.zarr")]
    bake_out: PathBuf,
    /// Projection space of the poses and the baked field.
    #[arg(long, default_value = "reference")]
    space: String,
    /// Markdown file the table is written to.
    #[arg(long, default_value = "docs/results/profile.md")]
    out: PathBuf,
    #[command(flatten)]
    geometry: GeometryArgs,
}

/// One row: a call's wall time and its dispatches' sums, ms.
struct Row {
    stage: String,
    what: String,
    wall_ms: f64,
    dispatches: Vec<DispatchTiming>,
    per: usize,
}

impl Row {
    /// A row of a call's wall time (s) and the dispatches it recorded, for `per` DRRs.
    fn new(
        stage: &str,
        what: String,
        (wall_s, dispatches): (f64, Vec<DispatchTiming>),
        per: usize,
    ) -> Self {
        Row {
            stage: stage.into(),
            what,
            wall_ms: wall_s * 1e3,
            dispatches,
            per,
        }
    }

    fn line(&self) -> String {
        let sum = |f: &dyn Fn(&DispatchTiming) -> Option<f64>| -> Option<f64> {
            self.dispatches
                .iter()
                .map(f)
                .try_fold(0.0, |a, v| v.map(|v| a + v * 1e3))
        };
        let none = self.dispatches.is_empty();
        let ms = |v: Option<f64>| match v {
            Some(v) if !none => format!("{v:.2}"),
            _ => "-".to_string(),
        };
        let setup = sum(&|d| Some(d.setup_s));
        let submit = sum(&|d| Some(d.submit_s));
        let wait = sum(&|d| d.wait_s);
        let gpu = sum(&|d| d.gpu_s);
        // `ms` writes "-" for a row without dispatches.
        let host =
            self.wall_ms - setup.unwrap_or(0.0) - submit.unwrap_or(0.0) - wait.unwrap_or(0.0);
        format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.3} | {:.3} |",
            self.stage,
            self.what,
            self.dispatches.len(),
            ms(setup),
            ms(submit),
            ms(gpu),
            ms(wait),
            ms(Some(host)),
            self.wall_ms,
            self.wall_ms / self.per.max(1) as f64
        )
    }
}

/// `f` once to warm up, then the fastest of `repeat` timed calls, with the dispatches it
/// recorded.
fn timed<T>(
    repeat: usize,
    mut f: impl FnMut() -> Result<T>,
) -> Result<(T, f64, Vec<DispatchTiming>)> {
    let mut best = (f()?, f64::INFINITY, Vec::new());
    for _ in 0..repeat {
        profile::drain();
        let t = Instant::now();
        let out = f()?;
        let s = t.elapsed().as_secs_f64();
        if s < best.1 {
            best = (out, s, profile::drain());
        }
    }
    Ok(best)
}

/// What every stage of the profile runs on.
struct Profile<'a> {
    a: &'a ProfileArgs,
    vol: lfdrr::volume::Volume,
    space: ProjectionSpace,
    geo: BeamGeometry,
    poses: Vec<Pose>,
    ctx: lfdrr::gpu::GpuContext,
    floor: Floor,
}

pub fn run(a: ProfileArgs) -> Result<()> {
    anyhow::ensure!(a.poses >= 1, "--poses must be at least 1");
    anyhow::ensure!(a.repeat >= 1, "--repeat must be at least 1");
    let budget = crate::cli::field::parse_bytes(&a.bake_budget)?;
    let space = ProjectionSpace::load(&a.space)?;
    let vol = lfdrr::volume::load(&a.ct)?;
    let geo = a.geometry.build_with(vol.center_mm(), 0.0, space.d_si_mm)?;
    let mut rng = SplitMix(0x5eed_1234);
    let poses: Vec<Pose> = (0..a.poses).map(|_| space.sample_pose(&mut rng)).collect();
    let ctx = crate::cli::gpu()?;
    let (cols, rows) = (geo.detector.cols, geo.detector.rows);
    eprintln!(
        "profile: {} ({:?}), {} poses of {cols}x{rows}; {}",
        a.ct.display(),
        vol.dims,
        poses.len(),
        ctx.adapter_line()
    );
    profile::start();
    let floor = Floor::new(&ctx.device)?;
    let p = Profile {
        a: &a,
        vol,
        space,
        geo,
        poses,
        ctx,
        floor,
    };
    let mut table = vec![p.floor_row()?];
    table.extend(p.raymarch_rows()?);
    table.push(p.bake_row(budget)?);
    let (field_rows, images, fgeo, meta) = p.field_rows()?;
    table.extend(field_rows);
    table.push(p.field_floor_row(&meta)?);
    table.extend(p.output_rows(images, &fgeo)?);
    profile::take();
    let md = p.report(&table, &fgeo);
    lfdrr::output::write_atomic(&a.out, md.as_bytes())?;
    print!("{md}");
    eprintln!("wrote {}", a.out.display());
    Ok(())
}

impl Profile<'_> {
    /// The adapter's floor: an empty dispatch and a 1 MiB readback.
    fn floor_row(&self) -> Result<Row> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let (_, s, d) = timed(self.a.repeat, || Ok(self.floor.empty(dev, q, 1 << 20)?))?;
        Ok(Row::new(
            "floor",
            "empty dispatch + 1 MiB readback".into(),
            (s, d),
            1,
        ))
    }

    /// The ray-march (r32float as `lfdrr render` does, and r16float), h = 1 and 0.5.
    fn raymarch_rows(&self) -> Result<Vec<Row>> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let n = self.poses.len();
        let sampling = GpuRaymarcher::preferred_sampling(dev, TexelFormat::R32Float);
        let march = GpuRaymarcher::new(dev, sampling)?;
        let mut rows = Vec::new();
        for format in [TexelFormat::R32Float, TexelFormat::R16Float] {
            let t = Instant::now();
            let volume = GpuVolume::upload(dev, q, &self.vol, format)?;
            let upload_s = t.elapsed().as_secs_f64();
            profile::drain();
            rows.push(Row::new(
                "ray-march",
                format!("upload the CT ({})", format.name()),
                (upload_s, Vec::new()),
                1,
            ));
            for step_vox in [1.0, 0.5] {
                let rm = crate::cli::raymarch(&self.ctx, &march, &volume, step_vox);
                let (_, s, d) = timed(self.a.repeat, || Ok(rm.project(&self.geo, &self.poses)?))?;
                rows.push(Row::new(
                    "ray-march",
                    format!("{}, h = {step_vox} vox, {n} DRRs", format.name()),
                    (s, d),
                    n,
                ));
            }
        }
        Ok(rows)
    }

    /// Bakes a small 2PP field of `budget` (f16, the default texels) to `--bake-out`.
    fn bake_row(&self, budget: u64) -> Result<Row> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let (vol, frame) = (&self.vol, Frame::of(&self.geo));
        let param = lfdrr::lightfield::parameterization::Parameterization::TwoPlane;
        let layout =
            match crate::cli::field::plan_layout(param, &self.space, vol, &frame, budget, 2)? {
                lfdrr::lightfield::parameterization::PlannedLayout::TwoPlane(l) => l,
                _ => unreachable!("the 2PP planner plans a 2PP layout"),
            };
        let texels = bake::BAKE_TEXELS;
        let gv = GpuVolume::upload(dev, q, vol, texels)?;
        let baker =
            GpuBaker::<Slab2ppLayout>::new(dev, GpuRaymarcher::preferred_sampling(dev, texels))?;
        let opts = BakeOptions {
            mode: lfdrr::lightfield::store::StoreMode::Overwrite,
            progress: Default::default(),
            ..Default::default()
        };
        profile::drain();
        let t = Instant::now();
        let ct = BakeCt::new(vol, &gv, &frame);
        let rep = bake::bake(dev, q, &baker, &ct, &layout, &self.a.bake_out, &opts)?;
        let s = t.elapsed().as_secs_f64();
        let d = profile::drain();
        let rays = layout.total_samples() as f64;
        Ok(Row::new(
            "bake",
            format!(
                "2PP {} samples ({}, h = {} vox), {} blocks, {:.3} M rays/s",
                layout.total_samples(),
                texels.name(),
                opts.step_vox,
                rep.blocks_baked,
                rays / s / 1e6
            ),
            (s, d),
            1,
        ))
    }

    /// The light field (`--lf`, or the one just baked) opened and rendered by the WGSL
    /// renderer and the CPU renderer; with the last images, the field's geometry and its
    /// attributes.
    fn field_rows(
        &self,
    ) -> Result<(
        Vec<Row>,
        Vec<f32>,
        BeamGeometry,
        lfdrr::lightfield::field::CommonMeta,
    )> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let (a, n) = (self.a, self.poses.len());
        let field = a.light_field.clone().unwrap_or_else(|| a.bake_out.clone());
        let meta = lfdrr::lightfield::field::read_common_meta(&field)?;
        let fgeo: BeamGeometry = a.geometry.for_field(&meta)?;
        let (mut rows, mut images) = (Vec::new(), Vec::new());
        for device in [DeviceChoice::Gpu, DeviceChoice::Cpu] {
            let t = Instant::now();
            let renderers = Renderers::default();
            let session = FieldSession::open(dev, q, &field, Some(&self.vol), &renderers, device)?;
            let open_s = t.elapsed().as_secs_f64();
            profile::drain();
            let name = format!(
                "{} {} ({})",
                meta.parameterization,
                meta.sample_type,
                session.render_device().describe()
            );
            rows.push(Row::new(
                "light field",
                format!("open {name}"),
                (open_s, Vec::new()),
                1,
            ));
            let refuse = lfdrr::request::Fallback::Refuse;
            let (out, s, d) = timed(a.repeat, || {
                Ok(session.render(dev, q, &fgeo, &self.poses, refuse)?.0)
            })?;
            rows.push(Row::new(
                "light field",
                format!("{name}, {n} DRRs"),
                (s, d),
                n,
            ));
            images = out;
        }
        Ok((rows, images, fgeo, meta))
    }

    /// The floor of the field: its bytes (up to the storage limit) read once.
    fn field_floor_row(&self, meta: &lfdrr::lightfield::field::CommonMeta) -> Result<Row> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let sample = (meta
            .sample_type
            .parse::<lfdrr::lightfield::store::SampleType>())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let bytes = (meta.total_samples * sample.bytes() as u64)
            .min(lfdrr::gpu::kernel::max_storage_bytes(dev))
            / 4
            * 4;
        let words: Vec<u32> = (0..bytes / 4)
            .map(|i| (i as u32).wrapping_mul(2_654_435_761))
            .collect();
        let label = "lfdrr floor words";
        let buffer = lfdrr::gpu::kernel::storage_init(dev, label, bytemuck::cast_slice(&words));
        let (_, s, d) = timed(self.a.repeat, || Ok(self.floor.stream(dev, q, &buffer)?))?;
        Ok(Row::new(
            "floor",
            format!(
                "read {:.1} MiB once ({:.1} GB/s)",
                bytes as f64 / 1048576.0,
                bytes as f64 / s / 1e9
            ),
            (s, d),
            1,
        ))
    }

    /// The output: the quantity and the encoding of `images`, as `lfdrr render` does.
    fn output_rows(&self, mut images: Vec<f32>, fgeo: &BeamGeometry) -> Result<Vec<Row>> {
        let n = self.poses.len();
        let t = Instant::now();
        Quantity::LineIntegral.apply(&mut images, 0.0195);
        let mut rows = vec![Row::new(
            "output",
            format!("line integral of {n} DRRs"),
            (t.elapsed().as_secs_f64(), Vec::new()),
            n,
        )];
        let tmp = self.a.out.with_extension("profile-tmp.npy");
        let t = Instant::now();
        let (cols, rows_px) = (fgeo.detector.cols as usize, fgeo.detector.rows as usize);
        let mut w = lfdrr::output::StackWriter::create(&tmp, n, cols, rows_px)?;
        w.push(images)?;
        w.finish()?;
        rows.push(Row::new(
            "output",
            format!("NPY of {n} DRRs written and fsynced"),
            (t.elapsed().as_secs_f64(), Vec::new()),
            n,
        ));
        let _ = std::fs::remove_file(&tmp);
        Ok(rows)
    }

    /// The report: how it was measured, then one line per row.
    fn report(&self, table: &[Row], fgeo: &BeamGeometry) -> String {
        let (a, n) = (self.a, self.poses.len());
        let (cols, rows) = (self.geo.detector.cols, self.geo.detector.rows);
        let timestamps = (self.ctx.device.features()).contains(wgpu::Features::TIMESTAMP_QUERY);
        let mut md = format!(
            "# Where the time goes\n\n{}.\n\n\
             - Machine: {}; adapter: {}\n- {n} random valid poses of the `{}` space per call, {cols}x{rows} pixels \
             (the light field: {}x{}); one warm-up call, then the fastest of {} timed calls.\n\
             - Per dispatch (`lfdrr::gpu::profile`): host setup (buffers, bind group, encoding), submission, GPU time \
             between the pass's timestamps ({}), and the wait from the submission until the output is in host memory. \
             \"other host\" is the call's wall time less those: fans, uploads, copies, conversions.\n\n\
             | stage | what | dispatches | setup ms | submit ms | GPU ms | wait + readback ms | other host ms | wall ms | ms per DRR |\n\
             |---|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
            super::written_by(),
            crate::cli::machine_line(),
            self.ctx.adapter_line(),
            a.space,
            fgeo.detector.cols,
            fgeo.detector.rows,
            a.repeat,
            if timestamps { "timestamp queries" } else { "none: the adapter has no TIMESTAMP_QUERY" },
        );
        for r in table {
            md.push_str(&r.line());
            md.push('\n');
        }
        md
    }
}
