//! `lfdrr bench`'s polychromatic rows: one spectrum's DRRs (`-ln(I/I0)` through water and bone)
//! by the exact renderer and the ray-march of the CT's two parts, and from a two-material 2PP
//! light field (f32 and f16, each renderer), each light-field row beside the water-model DRR of
//! the same field and renderer (its first channel), timed in the same loop.

use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;

use super::bench::{measure, Measured, Refs};
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Frame, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::gpu::GpuContext;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::field::{AnyField, Field};
use lfdrr::lightfield::layout::{Layout, Slab2ppLayout};
use lfdrr::lightfield::parameterization::{summary_2pp, Parameterization, PlannedLayout};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderDevice};
use lfdrr::lightfield::store::SampleType;
use lfdrr::metrics::{compare, median, Agreement};
use lfdrr::physics::Beam;
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::materials::{beam_map, BeamProjector};
use lfdrr::render::projector::Projector;
use lfdrr::render::raymarch::{GpuVolume, TexelFormat, STEP_DEFAULT_VOX};
use lfdrr::render::DensityPart;
use lfdrr::request::Fallback;
use lfdrr::volume::Volume;

/// What the polychromatic rows run on.
pub(super) struct PolyBench<'a> {
    pub ctx: &'a GpuContext,
    pub vol: &'a Volume,
    pub geo: &'a BeamGeometry,
    pub frame: &'a Frame,
    pub space: &'a ProjectionSpace,
    /// The poses (the bench's random ones: the references cost two renders each).
    pub poses: &'a [(&'a str, Pose)],
    pub beam: Beam,
    /// The 2PP planner's budget (per f16 sample of one channel).
    pub budget: u64,
    pub lf_dir: &'a Path,
    pub stem: &'a str,
    pub devices: &'a [RenderDevice],
    /// The baker's sampling (and the reference ray-march's).
    pub sampling: Sampling,
}

/// One row of the polychromatic table.
pub(super) struct PolyRow {
    pub method: String,
    pub params: String,
    pub device: String,
    pub once: String,
    pub m: Measured,
    /// ms per DRR of the water model from the same field and renderer, one pose per call.
    pub water_ms: Option<f64>,
}

impl PolyBench<'_> {
    /// Every row: the exact renderer, the ray-march (the reference), then the light fields.
    pub fn rows(&self) -> Result<Vec<PolyRow>> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let just: Vec<Pose> = self.poses.iter().map(|(_, p)| *p).collect();
        // The exact renderer of both parts, mapped.
        let t = Instant::now();
        let parts = DensityPart::for_beam(&self.beam);
        let map = Arc::new(beam_map(&self.beam, self.vol));
        let exact_parts = parts.iter().map(|&p| ExactRenderer::of_part(self.vol, p));
        let exact = BeamProjector::new(&self.beam, exact_parts.collect(), map.clone());
        let exact_prep_ms = t.elapsed().as_secs_f64() * 1e3;
        let (exact_refs, exact_ms) = timed(&exact, self.geo, &just, "exact")?;
        // The ray-march of both parts (the baker's: r32float, its sampling, h = 0.5).
        let march = lfdrr::render::raymarch::GpuRaymarcher::new(dev, self.sampling)?;
        let volumes: Vec<GpuVolume> = (parts.iter())
            .map(|&p| GpuVolume::upload_part(dev, q, self.vol, p, TexelFormat::R32Float, true))
            .collect::<lfdrr::Result<_>>()?;
        let step = STEP_DEFAULT_VOX;
        let marches = (volumes.iter())
            .map(|volume| crate::cli::raymarch(self.ctx, &march, volume, step))
            .collect();
        let rm = BeamProjector::new(&self.beam, marches, map.clone());
        let (rm_refs, rm_ms) = timed(&rm, self.geo, &just, "ray-march")?;
        let refs = Refs {
            exact: exact_refs,
            raymarch: rm_refs,
        };
        let agree = |of: &[Vec<f32>], to: &[Vec<f32>]| {
            let ags: Vec<Agreement> = of.iter().zip(to).map(|(a, b)| compare(a, b)).collect();
            Agreement::summarize(&ags)
        };
        let table_ms = map_ms(&self.beam, self.vol);
        let sampling = format!("{:?}", self.sampling).to_lowercase();
        // A baseline's row: its median time, its images against both references.
        let baseline = |method: String,
                        params: String,
                        device: String,
                        once: String,
                        ms: &[f64],
                        images: &[Vec<f32>]| PolyRow {
            method,
            params,
            device,
            once,
            m: Measured {
                ms: median(ms),
                batch_ms: None,
                vs_rm: Some(agree(images, &refs.raymarch)),
                vs_exact: agree(images, &refs.exact),
                worst_group: "-".into(),
            },
            water_ms: None,
        };
        let exact_once = format!("densities {exact_prep_ms:.0} ms (incl. table {table_ms:.0} ms)");
        let (cpu, gpu) = (super::bench::cpu_threads(), self.ctx.info.name.clone());
        let mut rows = vec![
            baseline(
                exact.parts.parts[0].name(),
                "-".into(),
                cpu,
                exact_once,
                &exact_ms,
                &refs.exact,
            ),
            baseline(
                format!("ray-march (r32float, {sampling} trilinear)"),
                format!("h = {step} vox"),
                gpu,
                "two volumes uploaded".into(),
                &rm_ms,
                &refs.raymarch,
            ),
        ];
        for t in [SampleType::F32, SampleType::F16] {
            rows.extend(self.field_rows(t, &refs, &volumes[1])?);
        }
        Ok(rows)
    }

    /// The rows of the two-material field of sample type `t` (baked, or reused from an
    /// earlier run), one per renderer.
    fn field_rows(&self, t: SampleType, refs: &Refs, bone: &GpuVolume) -> Result<Vec<PolyRow>> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let tb = Instant::now();
        let planned = crate::cli::field::plan_layout(
            Parameterization::TwoPlane,
            self.space,
            self.vol,
            self.frame,
            self.budget,
            2,
        )?;
        let PlannedLayout::TwoPlane(layout) = planned else {
            anyhow::bail!("the 2PP planner gave another layout");
        };
        let params = format!(
            "budget {} MiB: {}",
            self.budget >> 20,
            summary_2pp(layout.config())
        );
        let path = self.lf_dir.join(format!(
            "{}-2pp-{}MiB-two-{}.zarr",
            self.stem,
            self.budget >> 20,
            t.name()
        ));
        let baked = self.bake_or_reuse(&layout, t, bone, &path)?;
        let plan_bake_s = tb.elapsed().as_secs_f64();
        let cost = match baked {
            true => format!("plan+bake {plan_bake_s:.0} s"),
            false => format!("plan+load {plan_bake_s:.1} s (the field of an earlier run, reused)"),
        };
        let mut rows = Vec::new();
        for &on in self.devices {
            let (choice, renderer, device) = match on {
                RenderDevice::Gpu => (DeviceChoice::Gpu, "", self.ctx.info.name.clone()),
                RenderDevice::Cpu => (
                    DeviceChoice::Cpu,
                    ", CPU renderer",
                    super::bench::cpu_threads(),
                ),
            };
            let field = AnyField::open(&path, Some(self.vol))?;
            let session =
                FieldSession::of_checked_field(dev, q, field, None, &Renderers::default(), choice)?;
            let beam_p = session.beam_projector(dev, q, &self.beam, Fallback::Refuse)?;
            let water_p = session.projector(dev, q);
            // Side by side in one loop: the beam, then the water model, pose after pose.
            let water_ms = alternate_ms(&beam_p, &water_p, self.geo, self.poses)?;
            let m = measure(&beam_p, self.geo, self.poses, refs, true)?;
            let disk = session.bytes_on_disk as f64 / 1048576.0;
            rows.push(PolyRow {
                method: format!("2PP light field of two materials ({}{renderer})", t.name()),
                params: params.clone(),
                device,
                once: format!("{cost}, disk {disk:.0} MiB"),
                m: Measured {
                    ms: water_ms.0,
                    ..m
                },
                water_ms: Some(water_ms.1),
            });
        }
        Ok(rows)
    }

    /// Bakes the two-material field of `layout` at `path` in `t`, unless the one there holds
    /// it already; whether it baked.
    fn bake_or_reuse(
        &self,
        layout: &Slab2ppLayout,
        t: SampleType,
        bone: &GpuVolume,
        path: &Path,
    ) -> Result<bool> {
        let reuse = Field::<Slab2ppLayout>::open(path, Some(self.vol))
            .ok()
            .filter(|f| {
                f.layout.windows() == layout.windows()
                    && f.bone.is_some()
                    && f.samples.sample_type() == t
            });
        if reuse.is_some() {
            return Ok(false);
        }
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let whole = GpuVolume::upload(dev, q, self.vol, TexelFormat::R32Float)?;
        let ct = BakeCt::new(self.vol, &whole, self.frame).with_bone(bone);
        let baker = GpuBaker::<Slab2ppLayout>::new(dev, self.sampling)?;
        let opts = BakeOptions {
            sample_type: t,
            progress: crate::cli::progress_bar(),
            mode: lfdrr::lightfield::store::StoreMode::Overwrite,
            ..Default::default()
        };
        bake(dev, q, &baker, &ct, layout, path, &opts)?;
        Ok(true)
    }
}

/// The images of `p` at `poses` one pose per call, and the ms of each.
fn timed(
    p: &dyn Projector,
    geo: &BeamGeometry,
    poses: &[Pose],
    what: &str,
) -> Result<(Vec<Vec<f32>>, Vec<f64>)> {
    let (mut images, mut ms) = (Vec::new(), Vec::new());
    for (i, pose) in poses.iter().enumerate() {
        let t = Instant::now();
        images.push(p.project(geo, std::slice::from_ref(pose))?);
        ms.push(t.elapsed().as_secs_f64() * 1e3);
        eprintln!(
            "  {what} of two materials {}/{}: {:.0} ms",
            i + 1,
            poses.len(),
            ms[i]
        );
    }
    Ok((images, ms))
}

/// Median ms per DRR of `a` and of `b`, each pose rendered by one then the other (after one
/// warm-up of each), so that both see the same machine.
fn alternate_ms(
    a: &dyn Projector,
    b: &dyn Projector,
    geo: &BeamGeometry,
    poses: &[(&str, Pose)],
) -> Result<(f64, f64)> {
    let first = std::slice::from_ref(&poses[0].1);
    a.project(geo, first)?;
    b.project(geo, first)?;
    let (mut ta, mut tb) = (Vec::new(), Vec::new());
    for (_, p) in poses {
        for (proj, times) in [(a, &mut ta), (b, &mut tb)] {
            let t = Instant::now();
            proj.project(geo, std::slice::from_ref(p))?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok((median(&ta), median(&tb)))
}

/// Milliseconds to build `beam`'s map over the CT's paths (a spectrum's table).
fn map_ms(beam: &Beam, vol: &Volume) -> f64 {
    let t = Instant::now();
    std::hint::black_box(beam_map(beam, vol));
    t.elapsed().as_secs_f64() * 1e3
}

/// The polychromatic table of the report.
pub(super) fn write_table(
    md: &mut String,
    rows: &[PolyRow],
    beam: &Beam,
    poses: usize,
) -> std::fmt::Result {
    if rows.is_empty() {
        return Ok(());
    }
    writeln!(md, "\n## Polychromatic DRRs\n")?;
    writeln!(
        md,
        "The same geometry, on the {poses} random poses: `-ln(I/I0)` of a spectrum through water and \
         bone ({}), by the exact renderer and the ray-march of the CT's two density parts (the \
         reference: the baker's ray-march) and from a 2PP light field baked with `--materials \
         water,bone`. Errors in units of the line integral; `water-model ms` is the same field's \
         water-model DRR (its first channel) on the same renderer, timed pose by pose alternately \
         with the beam's, and `x water` the ratio of the two.\n",
        beam.describe()
    )?;
    writeln!(
        md,
        "| method | parameters | device | ms / DRR | batch ms / DRR | water-model ms / DRR | x water | one-time costs | rel L2 vs ray-march | max abs vs ray-march | rel L2 vs exact | max abs vs exact |"
    )?;
    writeln!(
        md,
        "|---|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|"
    )?;
    for r in rows {
        let m = &r.m;
        let rm = m.vs_rm.unwrap_or(m.vs_exact);
        writeln!(
            md,
            "| {} | {} | {} | {:.2} | {} | {} | {} | {} | {:.2e} | {:.4} | {:.2e} | {:.4} |",
            r.method,
            r.params,
            r.device,
            m.ms,
            m.batch_ms.map_or("-".into(), |b| format!("{b:.2}")),
            r.water_ms.map_or("-".into(), |w| format!("{w:.2}")),
            r.water_ms
                .map_or("-".into(), |w| format!("{:.2}x", m.ms / w)),
            r.once,
            rm.rel_l2,
            rm.max_abs,
            m.vs_exact.rel_l2,
            m.vs_exact.max_abs,
        )?;
    }
    Ok(())
}
