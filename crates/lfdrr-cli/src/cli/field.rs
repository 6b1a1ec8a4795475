//! `lfdrr space`, `lfdrr bake` and the light-field half of `lfdrr render`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;

use super::TexelArg;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::Frame;
use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::lightfield::bake::{BakeCt, BakeOptions, BakeReport, BakeStep};
use lfdrr::lightfield::layout::{DppConfig, DppLayout, Layout, Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::parameterization::{Parameterization, PlannedLayout};
use lfdrr::lightfield::plan::{
    ct_z_range_beam, format_candidates, format_dpp_candidates, plan_2pp, plan_dpp, DppPlanOptions,
    PlanOptions,
};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderedBy};
use lfdrr::lightfield::store::{SampleType, Shard, StoreMode};
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume};
use lfdrr::request::{Fallback, Limits, RenderRequest};

#[derive(Args)]
pub struct SpaceArgs {
    /// `reference` (fd 200x200 mm, d_si 1000 mm, pd 20/20/20 mm, tau 10 deg), `quality-test`
    /// (tau 20 deg) or a TOML file with field_mm, d_si_mm, pd_max_mm, tau_deg.
    #[arg(long, default_value = "reference")]
    space: String,
    /// Print the derived source box, field box and sigmas (the default action).
    #[arg(long)]
    describe: bool,
    /// Also write the space as TOML to this file (a template to edit).
    #[arg(long)]
    write: Option<PathBuf>,
}

pub fn space(a: SpaceArgs) -> Result<()> {
    let sp = ProjectionSpace::load(&a.space)?;
    println!("{}", sp.describe());
    if let Some(p) = a.write {
        lfdrr::output::write_atomic(&p, sp.to_toml().as_bytes())?;
        println!("wrote {}", p.display());
    }
    Ok(())
}

pub use lfdrr::lightfield::plan::parse_bytes;

/// The sample type `--sample` names.
pub fn sample_type(s: &str) -> Result<SampleType> {
    s.parse().map_err(|e| anyhow::anyhow!("--sample: {e}"))
}

/// `--mode`: what a bake does with a field already at its output, its values listed in `--help`.
fn mode_parser() -> impl clap::builder::TypedValueParser<Value = StoreMode> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(StoreMode::ALL.map(StoreMode::name))
        .try_map(|s| s.parse::<StoreMode>())
}

/// `--param`: a light-field parameterization, its possible values listed in `--help`.
fn param_parser() -> impl clap::builder::TypedValueParser<Value = Parameterization> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(Parameterization::ALL.map(Parameterization::name))
        .try_map(|s| s.parse::<Parameterization>())
}

/// What a light field is planned for: its parameterization, CT, projection space and budget
/// (`lfdrr bake` and `lfdrr plan`).
#[derive(Args)]
pub struct FieldTarget {
    /// Parameterization: 2pp (two planes), dpp (directions and one plane) or dpp-equal-area
    /// (equal-area directions).
    #[arg(long, default_value = "2pp", value_parser = param_parser())]
    param: Parameterization,
    /// CT: .nii, .nii.gz, .mha, .mhd, or a DICOM series directory (the planner places the
    /// layout against its extent along the beam axis).
    // An Option only so that `lfdrr bake --finish` (exclusive: clap then skips the required
    // checks) parses without it; clap requires it otherwise.
    #[arg(long, required = true)]
    ct: Option<PathBuf>,
    /// Projection space: `reference`, `quality-test` or a TOML file (see `lfdrr space`).
    #[arg(long, default_value = "reference")]
    space: String,
    /// Memory budget for the samples when the planner chooses the layout (e.g. 512MiB).
    #[arg(long, default_value = "512MiB")]
    budget: String,
}

#[derive(Args)]
pub struct BakeArgs {
    /// Finish the sharded bake at STORE once every shard is done: every block decoded and
    /// verified, the digests written, STORE.partial renamed to STORE (byte-identical to a bake
    /// in one process); refused, naming the blocks, while any is missing. Takes no other
    /// option.
    #[arg(long, value_name = "STORE", exclusive = true)]
    finish: Option<PathBuf>,
    #[command(flatten)]
    target: FieldTarget,
    /// st-plane position along the beam axis, mm from the isocenter (+ toward the source).
    /// With --z-uv, --st-step and --uv-step, skips the planner.
    #[arg(long, allow_hyphen_values = true)]
    z_st: Option<f64>,
    /// uv-plane position along the beam axis, mm from the isocenter.
    #[arg(long, allow_hyphen_values = true)]
    z_uv: Option<f64>,
    /// st lattice step, mm.
    #[arg(long)]
    st_step: Option<f64>,
    /// uv lattice step, mm.
    #[arg(long)]
    uv_step: Option<f64>,
    /// DPP directional step, degrees (with --pos-step, skips the planner).
    #[arg(long)]
    dir_step: Option<f64>,
    /// DPP positional step on the plane orthogonal to each direction, mm.
    #[arg(long)]
    pos_step: Option<f64>,
    /// Sample type: f32, f16 (half the bytes) or u16 (half the bytes, fixed-point with a per-field scale).
    #[arg(long, default_value = "f16")]
    sample: String,
    /// Ray-march step of the baker, voxels, or `auto`: half the lattice's finest step in mm,
    /// as voxels along the field's rays, within 0.5..=2 voxels (`bake::auto_step_vox`; 0.5 on
    /// coarse CTs, fewer samples on fine ones at the same error: docs/performance.md).
    #[arg(long, default_value = "auto", value_parser = |s: &str| s.parse::<BakeStep>())]
    step: BakeStep,
    /// Texel format of the CT texture the baker samples: r16float or r32float [default:
    /// r16float (`bake::BAKE_TEXELS`): less bake time, the field's error unchanged;
    /// docs/performance.md].
    #[arg(long, value_enum)]
    texels: Option<TexelArg>,
    /// Gantry angle of the light-field frame, degrees [default: 0].
    #[arg(long, allow_hyphen_values = true)]
    gantry: Option<f64>,
    /// Isocenter X,Y,Z in CT (LPS) mm [default: the volume's centre].
    #[arg(long)]
    isocenter: Option<String>,
    /// A DICOM RT Plan: the field's frame (gantry, isocenter) and its source distance d_si come
    /// from `--beam` (a DICOM CT must share the plan's FrameOfReferenceUID).
    #[arg(long, requires = "beam", value_name = "RTPLAN.dcm")]
    plan: Option<PathBuf>,
    /// The plan's beam: its BeamNumber or its BeamName.
    #[arg(long, requires = "plan", value_name = "NUMBER|NAME")]
    beam: Option<String>,
    #[command(flatten)]
    labels: super::LabelArgs,
    #[command(flatten)]
    hu_table: super::HuTableArgs,
    /// With --labels: bake the labels' indicator (0 HU inside, air outside), whose rendered WEPL
    /// is their path length in mm, instead of their density.
    #[arg(long, requires = "labels")]
    path_length: bool,
    /// What to do with a field already at --out: `create` (refuse it), `resume` (keep it when
    /// its settings are these, refuse it otherwise) or `overwrite` (replace it). Each continues
    /// an interrupted bake of the same settings at OUT.partial.
    #[arg(long, default_value = "create", value_parser = mode_parser())]
    mode: StoreMode,
    /// Short for --mode overwrite.
    #[arg(long, conflicts_with = "mode")]
    overwrite: bool,
    /// Bake only share I of N (1-based: blocks b with b mod N = I - 1) into OUT.partial, which
    /// the shards create together (each attribute pinned: a shard of another bake is refused).
    /// Shards may run at once, on any machines sharing OUT; a killed one, run again, resumes.
    /// When all are done, `lfdrr bake --finish OUT` finishes the store.
    #[arg(long, value_name = "I/N", conflicts_with = "overwrite", value_parser = |s: &str| s.parse::<Shard>())]
    shard: Option<Shard>,
    /// The materials a field stores: `water` (one: the water-equivalent path length, the
    /// default) or `water,bone` (a second channel, the bone part's path lengths: twice the
    /// samples and the bake time; DRRs at an --energy or of a --spectrum then render from it).
    #[arg(long, default_value = "water", value_name = "water|water,bone")]
    materials: String,
    /// With --materials water,bone: the fraction of each voxel's density that is bone, by HU:
    /// `default` (0 up to 100 HU, rising linearly to 1 at 1000 HU) or a CSV file of
    /// `hu,bone_fraction` rows.
    #[arg(
        long = "bone-fraction",
        value_name = "default|FILE.csv",
        default_value = "default"
    )]
    bone_fraction: String,
    /// Samples per block (one store chunk and one GPU dispatch).
    #[arg(long, default_value_t = 1 << 22)]
    block_samples: u64,
    /// Output light field (a Zarr v3 store, a directory). An interrupted bake resumes from
    /// OUT.partial when run again with the same arguments.
    #[arg(long, required = true)]
    out: Option<PathBuf>,
}

impl FieldTarget {
    /// `--ct` (clap requires it but with `bake --finish`).
    fn ct(&self) -> &Path {
        self.ct.as_deref().expect("clap requires --ct")
    }
}

impl BakeArgs {
    /// `--out` (clap requires it but with `--finish`).
    fn out(&self) -> &Path {
        self.out.as_deref().expect("clap requires --out")
    }
}

#[derive(Args)]
pub struct PlanArgs {
    #[command(flatten)]
    target: FieldTarget,
    /// Sample type the budget is counted in (f32: 4 bytes, f16/u16: 2 bytes).
    #[arg(long, default_value = "f16")]
    sample: String,
    /// Candidates to print.
    #[arg(long, default_value_t = 25)]
    show: usize,
    /// Random valid rays per eps1 estimate.
    #[arg(long, default_value_t = 20_000)]
    rays: usize,
    /// Gantry angle of the light-field frame, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    gantry: f64,
}

/// `lfdrr plan`: the 2PP planner's candidates (plane positions, steps, eps1) under a budget.
pub fn plan(a: PlanArgs) -> Result<()> {
    let space = ProjectionSpace::load(&a.target.space)?;
    let sb = sample_type(&a.sample)?.bytes() as u64;
    let budget = parse_bytes(&a.target.budget).context("--budget")?;
    let vol = lfdrr::volume::load(a.target.ct())?;
    let frame = Frame {
        gantry_deg: a.gantry,
        isocenter_mm: vol.center_mm().to_array(),
    };
    let z_range = ct_z_range_beam(&vol, &frame.ct_from_beam());
    if let Some(grid) = a.target.param.grid() {
        let opts = DppPlanOptions {
            n_rays: a.rays,
            ..DppPlanOptions::default()
        };
        let t = Instant::now();
        let cands = plan_dpp(&space, grid, z_range, budget, sb, &opts)?;
        println!(
            "CT z-range [{:.1}, {:.1}] mm (beam frame, from the isocenter; the plane P is at 0)",
            z_range[0], z_range[1]
        );
        println!("{}", format_dpp_candidates(&cands, a.show));
        println!(
            "{} candidates in {:.1} s; best: directional step {:.4} deg, positional step {:.4} mm",
            cands.len(),
            t.elapsed().as_secs_f64(),
            cands[0].config.dir_step_deg,
            cands[0].config.pos_step_mm
        );
        return Ok(());
    }
    let opts = PlanOptions {
        n_rays: a.rays,
        ..PlanOptions::default()
    };
    let t = Instant::now();
    let cands = plan_2pp(&space, z_range, budget, sb, &opts)?;
    println!("{}", format_candidates(&cands, z_range, a.show));
    println!(
        "{} candidates in {:.1} s; best: z_st {:+.1} mm, z_uv {:+.1} mm (beam frame, from the isocenter), st {:.3} mm, uv {:.3} mm",
        cands.len(),
        t.elapsed().as_secs_f64(),
        cands[0].config.z_st_mm,
        cands[0].config.z_uv_mm,
        cands[0].config.st_step_mm,
        cands[0].config.uv_step_mm
    );
    Ok(())
}

/// The planner's best layout of `param` for `space` and `vol`, printing what it tried.
pub fn plan_layout(
    param: Parameterization,
    space: &ProjectionSpace,
    vol: &lfdrr::volume::Volume,
    frame: &Frame,
    budget: u64,
    sample_bytes: u64,
) -> Result<PlannedLayout> {
    let z_range = ct_z_range_beam(vol, &frame.ct_from_beam());
    let t = Instant::now();
    let plan = PlannedLayout::plan(param, space, z_range, budget, sample_bytes)?;
    eprintln!("{}", plan.candidates);
    tracing::info!(
        "planned {} {}candidates in {:.1} s",
        plan.count,
        if param.grid().is_some() { "DPP " } else { "" },
        t.elapsed().as_secs_f64()
    );
    Ok(plan.layout)
}

pub fn bake(a: BakeArgs) -> Result<()> {
    match &a.finish {
        Some(store) => finish(store),
        None => bake_field(a),
    }
}

/// `lfdrr bake --finish STORE`.
fn finish(store: &Path) -> Result<()> {
    let t = Instant::now();
    let rep = lfdrr::lightfield::store::StoreWriter::finish_partial(store)?;
    if rep.already_finished {
        println!(
            "{}: already finished ({} blocks, {} samples, verified)",
            store.display(),
            rep.blocks,
            rep.samples
        );
    } else {
        println!(
            "finished {}: {} blocks ({} samples) verified in {:.1} s",
            store.display(),
            rep.blocks,
            rep.samples,
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

fn bake_field(a: BakeArgs) -> Result<()> {
    let mut space = ProjectionSpace::load(&a.target.space)?;
    let sample_type = sample_type(&a.sample)?;
    let sb = sample_type.bytes() as u64;
    let budget = parse_bytes(&a.target.budget).context("--budget")?;
    let beam = plan_beam(&a, &mut space)?;
    let two_materials = lfdrr::physics::attenuation::parse_materials(&a.materials)?.len() == 2;
    let bone_fraction = lfdrr::physics::BoneFraction::parse(&a.bone_fraction)?;
    let t = Instant::now();
    let vol = a
        .labels
        .apply(a.hu_table.load(a.target.ct())?, a.path_length)?
        .with_bone_fraction(bone_fraction);
    tracing::info!(
        "loaded {} in {:.2} s",
        a.target.ct().display(),
        t.elapsed().as_secs_f64()
    );
    let (gantry_deg, iso) = match &beam {
        Some(b) => (b.gantry_deg, b.isocenter_mm),
        None => (
            a.gantry.unwrap_or(0.0),
            super::isocenter_or(&a.isocenter, vol.center_mm())?,
        ),
    };
    let frame = Frame {
        gantry_deg,
        isocenter_mm: iso.to_array(),
    };
    // Planned and described before the GPU is touched.
    let layout = layout_of(&a, &space, &vol, &frame, budget, sb)?;
    println!("{}", describe_layout(&layout, sample_type));
    if two_materials {
        println!("two materials: the bone part's path lengths are a second channel");
    }
    bake_layout(&a, &vol, &frame, &layout, sample_type, two_materials)
}

/// With `--plan` and `--beam`: the plan's beam, checked against the CT; its SAD replaces the
/// space's source distance.
fn plan_beam(
    a: &BakeArgs,
    space: &mut ProjectionSpace,
) -> Result<Option<lfdrr::clinical::plan::PlanBeam>> {
    let (Some(plan), Some(beam)) = (&a.plan, &a.beam) else {
        return Ok(None);
    };
    anyhow::ensure!(
        a.gantry.is_none() && a.isocenter.is_none(),
        "--gantry and --isocenter conflict with --plan: the frame comes from the beam"
    );
    let b = lfdrr::clinical::plan::read_plan_beam(plan, beam)?;
    b.check_ct(lfdrr::clinical::ct_refs(a.target.ct())?.as_ref())?;
    if (space.d_si_mm - b.sad_mm).abs() > 1e-9 {
        tracing::info!(
            "{}: SAD {} mm replaces the space's d_si {} mm",
            b.label(),
            b.sad_mm,
            space.d_si_mm
        );
        space.d_si_mm = b.sad_mm;
        space.validate()?;
    }
    Ok(Some(b))
}

/// The layout of the flags: the steps given (all of a parameterization's, none of another's),
/// or the planner's under the budget.
fn layout_of(
    a: &BakeArgs,
    space: &ProjectionSpace,
    vol: &lfdrr::volume::Volume,
    frame: &Frame,
    budget: u64,
    sb: u64,
) -> Result<PlannedLayout> {
    let planes_given = [a.z_st, a.z_uv, a.st_step, a.uv_step]
        .iter()
        .any(Option::is_some);
    let dpp_given = [a.dir_step, a.pos_step].iter().any(Option::is_some);
    Ok(match a.target.param.grid() {
        None => {
            anyhow::ensure!(
                !dpp_given,
                "--dir-step/--pos-step are DPP steps: give --param dpp or dpp-equal-area"
            );
            match (a.z_st, a.z_uv, a.st_step, a.uv_step) {
                (Some(z_st_mm), Some(z_uv_mm), Some(st_step_mm), Some(uv_step_mm)) => {
                    let config = Slab2ppConfig {
                        z_st_mm,
                        z_uv_mm,
                        st_step_mm,
                        uv_step_mm,
                    };
                    PlannedLayout::TwoPlane(Slab2ppLayout::new(space, config)?)
                }
                (None, None, None, None) => plan_layout(a.target.param, space, vol, frame, budget, sb)?,
                _ => anyhow::bail!(
                    "give all of --z-st, --z-uv, --st-step, --uv-step, or none (the planner chooses)"
                ),
            }
        }
        Some(grid) => {
            anyhow::ensure!(
                !planes_given,
                "--z-st/--z-uv/--st-step/--uv-step are 2PP planes: give --param 2pp"
            );
            match (a.dir_step, a.pos_step) {
                (Some(dir_step_deg), Some(pos_step_mm)) => {
                    let config = DppConfig {
                        grid,
                        dir_step_deg,
                        pos_step_mm,
                    };
                    PlannedLayout::Dpp(DppLayout::new(space, config)?)
                }
                (None, None) => plan_layout(a.target.param, space, vol, frame, budget, sb)?,
                _ => anyhow::bail!(
                    "give both --dir-step and --pos-step, or neither (the planner chooses)"
                ),
            }
        }
    })
}

/// The line `lfdrr bake` prints about the layout it bakes.
fn describe_layout(layout: &PlannedLayout, sample_type: SampleType) -> String {
    let mib = |samples: u64| (samples * sample_type.bytes() as u64) as f64 / 1048576.0;
    match layout {
        PlannedLayout::TwoPlane(layout) => {
            let config = layout.config();
            format!(
                "2PP layout: planes z_st {:.1} mm, z_uv {:.1} mm; steps st {:.3} mm, uv {:.3} mm; {}x{} st samples; \
                 {} samples ({:.1} MiB as {}), {:.1}% of a classic slab",
                config.z_st_mm,
                config.z_uv_mm,
                config.st_step_mm,
                config.uv_step_mm,
                layout.st_count[0],
                layout.st_count[1],
                layout.total_samples,
                mib(layout.total_samples),
                sample_type.name(),
                100.0 * layout.stored_samples() as f64 / layout.classic_samples() as f64
            )
        }
        PlannedLayout::Dpp(layout) => {
            let config = layout.config();
            format!(
                "{} layout: directional step {:.4} deg, positional step {:.4} mm; {}x{} directions \
                 (patch-area ratio 1 : {:.4}); plane P at the isocenter; {} samples ({:.1} MiB as {})",
                config.grid.parameterization(),
                config.dir_step_deg,
                config.pos_step_mm,
                layout.dir_count[0],
                layout.dir_count[1],
                layout.patch_area_ratio(),
                layout.total_samples,
                mib(layout.total_samples),
                sample_type.name()
            )
        }
    }
}

/// Bakes a planned layout of any parameterization.
fn bake_layout(
    a: &BakeArgs,
    vol: &lfdrr::volume::Volume,
    frame: &Frame,
    layout: &PlannedLayout,
    sample_type: SampleType,
    two_materials: bool,
) -> Result<()> {
    let ctx = super::gpu()?;
    tracing::info!("adapter: {}", ctx.adapter_line());
    let format = TexelArg::or_default(a.texels, lfdrr::lightfield::bake::BAKE_TEXELS);
    let sampling = GpuRaymarcher::preferred_sampling(&ctx.device, format);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, vol, format)?;
    let step_vox = layout.step_vox(a.step, vol, frame);
    tracing::info!(
        "bake step {step_vox:.3} voxels ({})",
        match a.step {
            BakeStep::Auto => format!(
                "auto: {:.3} mm per voxel along the rays, lattice step {:.3} mm",
                lfdrr::lightfield::bake::mm_per_voxel_step(vol, frame, layout.space()),
                layout.finest_step_mm()
            ),
            BakeStep::Voxels(_) => "--step".to_string(),
        }
    );
    let opts = BakeOptions {
        sample_type,
        step_vox,
        block_samples: a.block_samples,
        mode: if a.overwrite {
            StoreMode::Overwrite
        } else {
            a.mode
        },
        shard: a.shard,
        stop_after_blocks: None,
        progress: super::progress_bar(),
        cancel: Default::default(),
    };
    let bone = two_materials
        .then(|| {
            let bone = lfdrr::render::DensityPart::Of(lfdrr::physics::Material::Bone);
            GpuVolume::upload_part(&ctx.device, &ctx.queue, vol, bone, format, true)
        })
        .transpose()?;
    let mut ct = BakeCt::new(vol, &gv, frame);
    if let Some(bone) = &bone {
        ct = ct.with_bone(bone);
    }
    let rep = layout.bake(&ctx.device, &ctx.queue, sampling, &ct, a.out(), &opts)?;
    print_bake_report(&rep, a.out());
    Ok(())
}

fn print_bake_report(rep: &BakeReport, out: &Path) {
    if rep.kept {
        println!(
            "kept {}: a finished field of these settings ({} blocks, {} samples)",
            out.display(),
            rep.blocks_total,
            rep.samples
        );
        return;
    }
    if let Some(shard) = rep.shard {
        println!(
            "shard {shard}: baked {} blocks in {:.1} s; {} of {} blocks of {} not yet written{}",
            rep.blocks_baked,
            rep.seconds,
            rep.blocks_missing,
            rep.blocks_total,
            out.display(),
            if rep.blocks_missing == 0 {
                format!(": finish it with `lfdrr bake --finish {}`", out.display())
            } else {
                " (by the other shards)".to_string()
            }
        );
        return;
    }
    println!(
        "baked {} of {} blocks ({} samples) in {:.1} s ({:.2} M rays/s){}; wrote {}",
        rep.blocks_baked,
        rep.blocks_total,
        rep.samples,
        rep.seconds,
        rep.samples as f64 / rep.seconds.max(1e-9) / 1e6,
        if rep.saturated > 0 {
            format!(", {} u16 samples saturated", rep.saturated)
        } else {
            String::new()
        },
        out.display()
    );
}

/// A light field opened for `lfdrr render`: its session (checked against the CT, uploaded or
/// kept for the CPU renderer), the adapter it runs on, and the render geometry its metadata
/// gives.
pub struct FieldRender {
    ctx: lfdrr::gpu::GpuContext,
    session: FieldSession,
    fallback: Fallback,
    pub geo: BeamGeometry,
}

impl FieldRender {
    /// Opens `path` and checks `request` and every one of its poses before anything is
    /// rendered (an error names the pose and the bound it violates).
    pub fn open(
        path: &Path,
        ct: Option<&lfdrr::volume::Volume>,
        request: &RenderRequest,
        step: f32,
        device: DeviceChoice,
    ) -> Result<Self> {
        let meta = lfdrr::lightfield::field::read_common_meta(path)?;
        let checked = request.for_field(&meta, ct.is_some(), &Limits::default())?;
        let (geo, poses, fallback) = (checked.geo, &checked.poses, checked.fallback);
        let ctx = super::gpu()?;
        tracing::info!("adapter: {}", ctx.adapter_line());
        let t = Instant::now();
        let mut session = FieldSession::open(
            &ctx.device,
            &ctx.queue,
            path,
            ct,
            &Renderers::default(),
            device,
        )?;
        session.fallback_step_vox = step;
        tracing::info!(
            "opened {} ({}, {} samples, {:.1} MiB on disk) in {:.2} s; --device {device}: {}",
            path.display(),
            session.meta.parameterization,
            session.total_samples,
            session.bytes_on_disk as f64 / 1048576.0,
            t.elapsed().as_secs_f64(),
            session.render_device().describe()
        );
        let how = session.plan(&geo, poses, fallback).map_err(|e| match e {
            lfdrr::Error::OutsideSpace(_) if fallback != Fallback::Raymarch => {
                anyhow::anyhow!("{e} (use --fallback raymarch with --ct to ray-march such poses)")
            }
            e => e.into(),
        })?;
        for (i, h) in how.iter().enumerate() {
            if *h == RenderedBy::RaymarchFallback {
                tracing::warn!(
                    "pose {i} ({}) is outside the projection space: ray-marched",
                    poses[i]
                );
            }
        }
        Ok(FieldRender {
            ctx,
            session,
            fallback,
            geo,
        })
    }

    /// The path-length images of `poses` a beam needs: the WEPL, or with `two_materials` the
    /// water and bone parts' ([`FieldSession::path_lengths`]).
    pub fn path_lengths(&self, poses: &[Pose], two_materials: bool) -> Result<Vec<Vec<f32>>> {
        let (dev, q) = (&self.ctx.device, &self.ctx.queue);
        let (lengths, _) =
            self.session
                .path_lengths(dev, q, &self.geo, poses, self.fallback, two_materials)?;
        Ok(lengths)
    }

    /// What maps this field's path lengths to pixels under `beam`.
    pub fn beam_map(&self, beam: &lfdrr::physics::Beam) -> Arc<lfdrr::physics::beam::BeamMap> {
        self.session.beam_map(beam)
    }
}
