//! Baking a light field of any layout: every stored line is ray-marched through the CT's
//! density texture with the ray-march's own kernel, block by block (whole rows of windows: 2PP
//! st rows, DPP direction rows), each block written to the store as soon as it is baked so that
//! an interrupted bake resumes. GPU host [`GpuBaker`] (the layout's `BAKE_SHADER` on
//! `shaders/shared/bake_lf.wgsl`); its CPU twin is `layout::bake_sample_cpu`.

use std::marker::PhantomData;
use std::path::Path;
use std::time::Instant;

use glam::{DMat4, DVec3, Mat4};

use super::field::{BakeMeta, CtMeta, Field, FieldMeta};
use super::layout::{uniform_bytes, BakeHeader, Layout, Window, WindowGpu};
use super::samples::SampleData;
use super::store::{SampleType, Shard, StoreLayout, StoreMode, StoreWriter};
use crate::error::{Error, Result};
use crate::geometry::space::ProjectionSpace;
use crate::geometry::Frame;
use crate::gpu::shaders::Sampling;
use crate::render::raymarch::{GpuVolume, MarchKernel, TexelFormat};
use crate::volume::Volume;

/// A block of whole rows of windows (2PP st rows, DPP direction rows) and the flat sample range
/// it fills; `st_begin..st_end` are window indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block {
    pub st_begin: usize,
    pub st_end: usize,
    pub sample_begin: u64,
    pub sample_end: u64,
}

/// Splits a layout into blocks of whole rows of windows of at most ~`target_samples` (a single
/// larger row is a block of its own). Blocks are contiguous and cover `0..total_samples`.
pub fn plan_blocks<L: Layout>(layout: &L, target_samples: u64) -> Vec<Block> {
    plan_row_blocks(
        layout.windows(),
        layout.row_len(),
        layout.total_samples(),
        target_samples,
    )
}

/// Splits windows stored in rows of `row_len` (2PP st rows, DPP direction rows) into blocks of
/// whole rows of at most ~`target_samples` (a single larger row is a block of its own). Blocks
/// are contiguous and cover `0..total_samples`; `st_begin..st_end` are window indices.
pub fn plan_row_blocks(
    windows: &[Window],
    row_len: usize,
    total_samples: u64,
    target_samples: u64,
) -> Vec<Block> {
    let row = row_len;
    let rows = windows.len() / row.max(1);
    let row_end = |r: usize| -> u64 {
        // End of the last window of row r (windows are in increasing offset order).
        let w = &windows[(r + 1) * row - 1];
        w.offset + w.len()
    };
    let mut blocks = Vec::new();
    let mut start_row = 0;
    let mut start_sample = 0u64;
    for r in 0..rows {
        let last = r + 1 == rows;
        let end = if last { total_samples } else { row_end(r) };
        if last || row_end(r + 1) - start_sample > target_samples {
            blocks.push(Block {
                st_begin: start_row * row,
                st_end: (r + 1) * row,
                sample_begin: start_sample,
                sample_end: end,
            });
            start_row = r + 1;
            start_sample = end;
        }
    }
    blocks
}

/// The store's `[offset, u0, v0, nu, nv]` records of windows.
pub fn store_windows(windows: &[Window]) -> Vec<[i64; 5]> {
    windows
        .iter()
        .map(|w| {
            [
                w.offset as i64,
                w.u0 as i64,
                w.v0 as i64,
                w.nu as i64,
                w.nv as i64,
            ]
        })
        .collect()
}

/// `voxel_from_beam` of a CT in a light-field frame, as the f32 matrix the shader uses.
pub fn voxel_from_beam_f32(vol: &Volume, ct_from_beam: &DMat4) -> Mat4 {
    (vol.voxel_from_world() * *ct_from_beam).as_mat4()
}

/// The texel format bakes sample the CT in unless told otherwise (`lfdrr bake --texels`, the
/// Python package's `bake`): r16float keeps the field's error (that of a bake from r32float
/// texels) at less bake time on lavapipe, where the baker is bound by memory traffic
/// (docs/performance.md, "Baking").
pub const BAKE_TEXELS: TexelFormat = crate::render::raymarch::RAYMARCH_TEXELS;

/// The bake pipeline of layout `L` (long-lived): a ray-marching kernel of `L::BAKE_SHADER`,
/// dispatched once per block: x over a window's samples (64 per workgroup), y and z over the
/// block's windows.
pub struct GpuBaker<L: Layout> {
    kernel: MarchKernel,
    pub sampling: Sampling,
    _layout: PhantomData<fn() -> L>,
}

impl<L: Layout> GpuBaker<L> {
    /// Builds the pipeline with the ray-march's bindings.
    pub fn new(device: &wgpu::Device, sampling: Sampling) -> Result<Self> {
        Ok(GpuBaker {
            kernel: MarchKernel::new(device, L::BAKE_SHADER, sampling)?
                .with_readback_limit(crate::gpu::readback::bake_timeout()?),
            sampling,
            _layout: PhantomData,
        })
    }

    /// Bakes one block: the f32 WEPL (mm) of every sample in `block.sample_begin..sample_end`
    /// (page padding stays 0).
    pub fn bake_block(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        volume: &GpuVolume,
        job: &BakeJob<L>,
        block: &Block,
    ) -> Result<Vec<f32>> {
        let windows: Vec<WindowGpu> = job.layout.windows()[block.st_begin..block.st_end]
            .iter()
            .map(WindowGpu::from)
            .collect();
        let order = WindowOrder::new(windows.len() as u32);
        let header = BakeHeader {
            voxel_from_beam: job.voxel_from_beam.to_cols_array_2d(),
            dims: [volume.dims[0], volume.dims[1], volume.dims[2], 0].map(|d| d as u32),
            first_window: block.st_begin as u32,
            n_windows: windows.len() as u32,
            block_start: block.sample_begin as u32,
            step_vox: job.step_vox,
            run_windows: order.run_windows,
            n_runs: order.n_runs,
            run_stride: order.run_stride,
            across_windows: u32::from(L::BAKE_ACROSS_WINDOWS),
        };
        let max_len = windows.iter().map(|w| w.nu * w.nv).max().unwrap_or(0);
        let uniform = uniform_bytes(&job.layout.params(), &header);
        let out_bytes = (block.sample_end - block.sample_begin) * 4;
        let groups = order.workgroups(max_len, L::BAKE_ACROSS_WINDOWS);
        let data = (&uniform[..], bytemuck::cast_slice(&windows));
        self.kernel
            .run((device, queue), volume, data, (out_bytes, groups))
    }
}

/// The order in which a bake dispatch walks a block's windows. The windows are cut into runs
/// of `run_windows` neighbouring windows (at most [`RUN_WINDOWS`], at least [`MIN_RUNS`]
/// runs); workgroup (x, y, z) bakes samples `64 y .. 64 y + 63` of window x of run
/// `(z * run_stride) % n_runs`, x and y swapped for a layout that bakes window by window
/// (`Layout::BAKE_ACROSS_WINDOWS` false: the DPP). llvmpipe runs the workgroups x fastest and
/// hands each thread one contiguous share of them, so
/// - for the 2PP, consecutive workgroups bake the same uv samples of neighbouring st points:
///   lines a voxel or two apart in the CT, which read the same cache lines (in plain order,
///   window by window, each window's lines fan out over the whole CT, about the size of the
///   last-level cache);
/// - the runs are taken with a stride coprime with their number, near `n_runs / golden ratio`
///   (a Weyl sequence): every run is baked once and any contiguous range of them spreads over
///   the whole block. In plain order the st rows whose lines cross the most tissue fall to one
///   thread, which then runs alone for much of the block (docs/performance.md).
///
/// Keep in sync with `BakeParams` (shaders/shared/bake_lf.wgsl).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WindowOrder {
    pub run_windows: u32,
    pub n_runs: u32,
    pub run_stride: u32,
}

/// Windows per run of [`WindowOrder`] at most (more only when a block has more than 65535
/// runs' worth): measured on the chest CT, docs/performance.md.
pub const RUN_WINDOWS: u32 = 128;

/// Runs per block at least (fewer only when a block has fewer windows): the threads' shares are
/// whole runs, so a block of few runs cannot be shared evenly (a DPP block of ~400 windows in
/// runs of 128 is three and a bit runs, which 2 threads cannot split evenly).
pub const MIN_RUNS: u32 = 64;

impl WindowOrder {
    /// The walk over `n_windows` windows (workgroups x and z within 65535 up to 4.29e9 windows).
    pub fn new(n_windows: u32) -> Self {
        let run_windows = n_windows
            .div_ceil(MIN_RUNS)
            .clamp(1, RUN_WINDOWS)
            .max(n_windows.div_ceil(65535));
        let n_runs = n_windows.div_ceil(run_windows).max(1);
        WindowOrder {
            run_windows,
            n_runs,
            run_stride: weyl_stride(n_runs),
        }
    }

    /// The dispatch's workgroups for windows of at most `max_len` samples: (window in run,
    /// chunk of 64 samples, run) when `across_windows`, the first two swapped otherwise (the
    /// shader swaps them back).
    pub fn workgroups(&self, max_len: u32, across_windows: bool) -> [u32; 3] {
        let chunks = max_len.div_ceil(64);
        if across_windows {
            [self.run_windows, chunks, self.n_runs]
        } else {
            [chunks, self.run_windows, self.n_runs]
        }
    }

    /// The window (index in the block) that workgroup column `x` of row of runs `z` bakes,
    /// `None` past the last window: the shader's walk.
    pub fn window(&self, x: u32, z: u32, n_windows: u32) -> Option<u32> {
        let run = (z * self.run_stride) % self.n_runs;
        let w = run * self.run_windows + x;
        (x < self.run_windows && z < self.n_runs && w < n_windows).then_some(w)
    }
}

/// The integer nearest `n / golden ratio` coprime with `n` (1 for n <= 2): `i * stride % n`
/// then visits 0..n once each, any contiguous range of i evenly over 0..n.
pub fn weyl_stride(n: u32) -> u32 {
    if n <= 2 {
        return 1;
    }
    let golden = (5f64.sqrt() - 1.0) / 2.0;
    let target = (f64::from(n) * golden).round() as u32;
    (0..n)
        .flat_map(|d| [target.saturating_sub(d), target + d])
        .find(|&s| s >= 1 && s < n && gcd(s, n) == 1)
        .unwrap_or(1)
}

fn gcd(mut a: u32, mut b: u32) -> u32 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// What one bake of a layout needs besides the device: the layout, where the CT sits in its
/// frame, and the ray-march step.
pub struct BakeJob<'a, L: Layout> {
    pub layout: &'a L,
    /// Beam frame (mm) -> continuous voxel index of the CT, f32 as the shader uses it.
    pub voxel_from_beam: Mat4,
    pub step_vox: f32,
}

impl<'a, L: Layout> BakeJob<'a, L> {
    /// The job of baking `layout` of `vol` in `frame` at `step_vox`.
    pub fn new(layout: &'a L, vol: &Volume, frame: &Frame, step_vox: f32) -> Self {
        BakeJob {
            layout,
            voxel_from_beam: voxel_from_beam_f32(vol, &frame.ct_from_beam()),
            step_vox,
        }
    }
}

/// The finest step [`auto_step_vox`] chooses (voxels): the ray-march's default, which coarse
/// CTs keep (their voxels are coarser than the lattice).
pub const AUTO_STEP_MIN_VOX: f32 = crate::render::raymarch::STEP_DEFAULT_VOX;
/// The coarsest step [`auto_step_vox`] chooses (voxels): the coarsest measured to keep a
/// field's error (docs/performance.md).
pub const AUTO_STEP_MAX_VOX: f32 = 2.0;
/// The bake step [`auto_step_vox`] aims at, as a fraction of the lattice's finest step.
pub const AUTO_STEP_OF_LATTICE: f64 = 0.5;

/// The longest path (mm) one voxel of a ray-march step covers along the lines of a field of
/// `space` in `frame`: a step is measured in continuous voxel indices, so its length in mm
/// depends on the direction through anisotropic voxels. Taken over the central ray and the
/// rays to the corners of the field (beam frame: from the source at `z = d_si` to the corners
/// of the field at the isocenter plane).
pub fn mm_per_voxel_step(vol: &Volume, frame: &Frame, space: &ProjectionSpace) -> f64 {
    let voxel_from_beam = vol.voxel_from_world() * frame.ct_from_beam();
    let [fx, fy] = space.field_mm.map(|f| 0.5 * f);
    [(0.0, 0.0), (-fx, -fy), (fx, -fy), (-fx, fy), (fx, fy)]
        .into_iter()
        .map(|(x, y)| {
            let dir_mm = DVec3::new(x, y, -space.d_si_mm).normalize();
            1.0 / voxel_from_beam.transform_vector3(dir_mm).length()
        })
        .fold(0.0, f64::max)
}

/// The bake step (voxels) lfdrr chooses when none is given: half the lattice's finest step
/// ([`Layout::finest_step_mm`]) in mm, turned into voxels along the field's rays
/// ([`mm_per_voxel_step`]), within [`AUTO_STEP_MIN_VOX`]..=[`AUTO_STEP_MAX_VOX`]. A field's
/// error is then its lattice's, not its bake step's: on the chest CT, steps up to 2 voxels
/// (below the lattice step) keep the 0.5-voxel bake's error and a step about the lattice's adds
/// to it (docs/performance.md); a coarse CT (voxels coarser than the lattice, as the tests'
/// phantom's) keeps 0.5 voxels.
pub fn auto_step_vox<L: Layout>(layout: &L, vol: &Volume, frame: &Frame) -> f32 {
    let step_mm = AUTO_STEP_OF_LATTICE * L::finest_step_mm(layout.config());
    let step = step_mm / mm_per_voxel_step(vol, frame, layout.space());
    (step as f32).clamp(AUTO_STEP_MIN_VOX, AUTO_STEP_MAX_VOX)
}

/// The ray-march step of a bake: [`auto_step_vox`] of the layout and CT, or given in voxels.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum BakeStep {
    #[default]
    Auto,
    Voxels(f32),
}

impl BakeStep {
    /// The step (voxels) of baking `layout` of `vol` in `frame`.
    pub fn voxels<L: Layout>(self, layout: &L, vol: &Volume, frame: &Frame) -> f32 {
        match self {
            BakeStep::Auto => auto_step_vox(layout, vol, frame),
            BakeStep::Voxels(v) => v,
        }
    }
}

impl std::str::FromStr for BakeStep {
    type Err = String;
    /// `auto` or a number of voxels > 0.
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        if s == "auto" {
            return Ok(BakeStep::Auto);
        }
        match s.parse::<f32>() {
            Ok(v) if v.is_finite() && v > 0.0 => Ok(BakeStep::Voxels(v)),
            _ => Err(format!("`{s}` is not `auto` or a number of voxels > 0")),
        }
    }
}

/// How to bake.
#[derive(Clone, Debug)]
pub struct BakeOptions {
    pub sample_type: SampleType,
    pub step_vox: f32,
    /// Target samples per block (one store chunk, one GPU dispatch).
    pub block_samples: u64,
    /// What to do with a store already at the output path.
    pub mode: StoreMode,
    /// Bake only this share of the blocks, leaving the store for
    /// [`StoreWriter::finish_partial`] to finish once every shard is done (none: all of them,
    /// and finish).
    pub shard: Option<Shard>,
    /// Stop (as if killed) after this many blocks were written: for resume tests.
    pub stop_after_blocks: Option<usize>,
    /// Told how the bake advances (a front end draws a progress bar from it).
    pub progress: Progress,
    /// Checked before each block: a cancelled bake stops with [`Error::Cancelled`], its store
    /// left resumable (every block written so far is kept).
    pub cancel: crate::cancel::Cancel,
}

/// What a bake tells its [`Progress`] callback.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BakeEvent {
    /// The bake starts with `samples` rays to bake (a resumed bake: those left).
    Start { samples: u64 },
    /// `samples` more rays were baked and written.
    Advance { samples: u64 },
    /// The bake ended: `completed` is false when it stopped early or failed.
    Finish { completed: bool },
}

/// A bake's progress callback (none by default).
#[derive(Clone, Default)]
pub struct Progress(Option<std::sync::Arc<dyn Fn(BakeEvent) + Send + Sync>>);

impl Progress {
    /// A callback told every [`BakeEvent`].
    pub fn new(f: impl Fn(BakeEvent) + Send + Sync + 'static) -> Self {
        Progress(Some(std::sync::Arc::new(f)))
    }

    fn emit(&self, e: BakeEvent) {
        if let Some(f) = &self.0 {
            f(e)
        }
    }
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "Progress(callback)"
        } else {
            "Progress(none)"
        })
    }
}

impl Default for BakeOptions {
    fn default() -> Self {
        BakeOptions {
            sample_type: SampleType::F32,
            step_vox: crate::render::raymarch::STEP_DEFAULT_VOX,
            block_samples: 1 << 22,
            mode: StoreMode::Create,
            shard: None,
            stop_after_blocks: None,
            progress: Progress::default(),
            cancel: crate::cancel::Cancel::default(),
        }
    }
}

/// What a bake did.
#[derive(Clone, Debug)]
pub struct BakeReport {
    pub blocks_total: usize,
    pub blocks_baked: usize,
    pub samples: u64,
    pub seconds: f64,
    /// u16 samples clipped at 65535 steps (0 for the float types).
    pub saturated: usize,
    /// Finished (false when stopped by `stop_after_blocks`, and for a shard: the store is
    /// finished once every shard is done).
    pub finished: bool,
    /// The shard baked, if one.
    pub shard: Option<Shard>,
    /// Blocks of the store no process has written yet, when this shard was done (0 unless
    /// sharded).
    pub blocks_missing: usize,
    /// A finished field of these settings was already there and was kept
    /// ([`StoreMode::Resume`]): nothing was baked.
    pub kept: bool,
}

/// Conservative upper bound of any line integral through `vol` (mm): the largest density times
/// the box diagonal. Fixes the u16 scale before baking, so that resumed bakes agree.
pub fn wepl_upper_bound(vol: &Volume) -> f64 {
    let dmax = vol
        .hu
        .iter()
        .map(|h| vol.density(*h))
        .fold(0.0f32, f32::max);
    let c = vol.box_corners_mm();
    (c[7] - c[0]).length() * dmax as f64
}

/// The u16 scale (mm per step) of a bake of `vol`, fixed before baking so that resumed bakes
/// agree; 1 for the float types.
pub fn sample_scale(vol: &Volume, sample_type: SampleType) -> f32 {
    match sample_type {
        SampleType::U16 => (wepl_upper_bound(vol) / 65535.0).max(1e-9) as f32,
        _ => 1.0,
    }
}

/// The CT a bake ray-marches, as the field will know it: on the host (its content hash,
/// geometry and u16 scale), on the device, and the light-field frame it is baked in; for a
/// field of two materials, also its bone part on the device.
#[derive(Clone, Copy)]
pub struct BakeCt<'a> {
    pub volume: &'a Volume,
    pub gpu: &'a GpuVolume,
    pub frame: &'a Frame,
    /// The bone part of the density ([`GpuVolume::upload_part`] of
    /// [`crate::render::DensityPart::Of`] bone): a second channel is baked from it.
    pub bone: Option<&'a GpuVolume>,
}

impl<'a> BakeCt<'a> {
    /// `volume` (uploaded as `gpu`) in `frame`.
    pub fn new(volume: &'a Volume, gpu: &'a GpuVolume, frame: &'a Frame) -> Self {
        BakeCt {
            volume,
            gpu,
            frame,
            bone: None,
        }
    }

    /// The same CT baked as two materials: `bone` is its bone part on the device.
    pub fn with_bone(self, bone: &'a GpuVolume) -> Self {
        BakeCt {
            bone: Some(bone),
            ..self
        }
    }
}

/// Bakes `layout` of `ct` into a Zarr store at `path`, resuming a partial bake.
pub fn bake<L: Layout>(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    baker: &GpuBaker<L>,
    ct: &BakeCt,
    layout: &L,
    path: &Path,
    opts: &BakeOptions,
) -> Result<BakeReport> {
    let (vol, gpu_volume, frame) = (ct.volume, ct.gpu, ct.frame);
    let lattice_blocks = plan_blocks(layout, opts.block_samples);
    let scale = sample_scale(vol, opts.sample_type);
    let mut meta = FieldMeta::of(
        layout,
        frame,
        CtMeta::of(vol),
        BakeMeta::new(opts.step_vox, baker.sampling, gpu_volume.format),
        opts.sample_type,
        scale,
    );
    // A two-material field stores its bone channel after the whole density's: the same blocks
    // again, offset by the lattice's samples (the bone part is at most the whole, so the u16
    // scale serves both).
    let lattice = layout.total_samples();
    let mut blocks = lattice_blocks.clone();
    if ct.bone.is_some() {
        meta.common.materials = Some(super::field::MaterialsMeta::of(vol));
        blocks.extend(lattice_blocks.iter().map(|b| Block {
            sample_begin: b.sample_begin + lattice,
            sample_end: b.sample_end + lattice,
            ..*b
        }));
    }
    let store_layout = StoreLayout {
        sample_type: opts.sample_type,
        windows: store_windows(layout.windows()),
        blocks: blocks
            .iter()
            .map(|b| (b.sample_begin, b.sample_end))
            .collect(),
        attributes: serde_json::to_value(&meta).expect("meta serializes"),
    };
    // Refused before the store is created: a CT that reaches the source (its lines would count
    // tissue behind it), a field the renderers could not bind, and a block
    // (one row of windows) larger than one dispatch of the baker may write.
    check_ct_before_source(vol, frame, layout.space())?;
    super::render::check_renderable(device, layout.total_samples(), opts.sample_type, L::KIND)?;
    if let Some((i, b)) = blocks
        .iter()
        .enumerate()
        .max_by_key(|(_, b)| b.sample_end - b.sample_begin)
    {
        let n = b.sample_end - b.sample_begin;
        crate::gpu::kernel::check_storage(
            device,
            n * 4,
            &format!(
                "block {i} of this {} layout ({n} samples in one row of windows, baked as f32)",
                L::KIND
            ),
        )?;
    }
    let job = BakeJob::new(layout, vol, frame, opts.step_vox);
    bake_blocks(
        path,
        &store_layout,
        &blocks,
        opts,
        scale,
        |block| match ct.bone {
            Some(bone) if block.sample_begin >= lattice => {
                let of_lattice = Block {
                    sample_begin: block.sample_begin - lattice,
                    sample_end: block.sample_end - lattice,
                    ..*block
                };
                baker.bake_block(device, queue, bone, &job, &of_lattice)
            }
            _ => baker.bake_block(device, queue, gpu_volume, &job, block),
        },
    )
}

/// Refuses a CT whose box reaches the source of `space` (at z_b = d_si in the beam frame of
/// `frame`): its stored lines would count tissue behind the source.
pub fn check_ct_before_source(vol: &Volume, frame: &Frame, space: &ProjectionSpace) -> Result<()> {
    let [_, z1] = super::plan::ct_z_range_beam(vol, &frame.ct_from_beam());
    if z1 < space.d_si_mm {
        return Ok(());
    }
    Err(Error::param(
        "geometry",
        format!(
            "the CT's box reaches z_b = {z1:.1} mm in the beam frame, at or behind the source \
             (d_si {} mm): the light field's lines would count tissue behind the source; bake \
             a space of a larger d_si, or move the isocenter",
            space.d_si_mm
        ),
    ))
}

impl BakeReport {
    /// The report of a bake of `blocks` with `opts` that has baked nothing yet.
    fn empty(blocks: &[Block], opts: &BakeOptions) -> Self {
        BakeReport {
            blocks_total: blocks.len(),
            blocks_baked: 0,
            samples: blocks.last().map_or(0, |b| b.sample_end),
            seconds: 0.0,
            saturated: 0,
            finished: false,
            kept: false,
            shard: opts.shard,
            blocks_missing: 0,
        }
    }
}

/// Block `b`'s refusal: `sat` of its line integrals `values` exceed f16's range.
fn f16_overflow(path: &Path, b: usize, sat: usize, values: &[f32]) -> Error {
    let largest = values.iter().copied().fold(0.0f32, f32::max);
    Error::param(
        "sample",
        format!(
            "block {b}: {sat} line integrals exceed f16's largest value (65504 mm; the \
             largest is {largest:.0} mm): bake with --sample f32 or u16 (and remove \
             {}.partial)",
            path.display()
        ),
    )
}

/// The block loop every bake shares: creates or resumes the store of `store_layout` at `path`,
/// bakes each missing block with `bake_block` (f32 mm), quantizes it to the sample type with
/// `scale` and writes it as soon as it is baked, then finishes the store.
pub fn bake_blocks(
    path: &Path,
    store_layout: &StoreLayout,
    blocks: &[Block],
    opts: &BakeOptions,
    scale: f32,
    mut bake_block: impl FnMut(&Block) -> Result<Vec<f32>>,
) -> Result<BakeReport> {
    if opts.mode == StoreMode::Resume && super::store::exists(path)? {
        StoreWriter::check_finished(path, store_layout)?;
        tracing::info!(
            "{}: a finished field of these settings, kept",
            path.display()
        );
        return Ok(BakeReport {
            finished: true,
            kept: true,
            ..BakeReport::empty(blocks, opts)
        });
    }
    let (writer, todo) =
        StoreWriter::create_or_resume_shard(path, store_layout, opts.mode, opts.shard)?;
    if opts.shard.is_none() && todo.len() < blocks.len() {
        tracing::info!(
            "resuming {}: {} of {} blocks left",
            path.display(),
            todo.len(),
            blocks.len()
        );
    }
    let todo_samples: u64 = todo
        .iter()
        .map(|&b| blocks[b].sample_end - blocks[b].sample_begin)
        .sum();
    let progress = &opts.progress;
    progress.emit(BakeEvent::Start {
        samples: todo_samples,
    });
    let t = Instant::now();
    let mut report = BakeReport::empty(blocks, opts);
    for &b in &todo {
        if opts.stop_after_blocks == Some(report.blocks_baked) {
            progress.emit(BakeEvent::Finish { completed: false });
            report.seconds = t.elapsed().as_secs_f64();
            return Ok(report);
        }
        if let Err(e) = opts.cancel.check(&format!(
            "the bake of {} (resumable: bake again to go on)",
            path.display()
        )) {
            progress.emit(BakeEvent::Finish { completed: false });
            return Err(e);
        }
        let block = &blocks[b];
        let values = bake_block(block)?;
        let (data, sat) = SampleData::quantize(&values, opts.sample_type, scale);
        if sat > 0 && opts.sample_type == SampleType::F16 {
            progress.emit(BakeEvent::Finish { completed: false });
            return Err(f16_overflow(path, b, sat, &values));
        }
        report.saturated += sat;
        writer.write_block(b, &data.to_le_bytes())?;
        report.blocks_baked += 1;
        progress.emit(BakeEvent::Advance {
            samples: block.sample_end - block.sample_begin,
        });
        tracing::debug!(
            "block {b} written ({} samples)",
            block.sample_end - block.sample_begin
        );
    }
    progress.emit(BakeEvent::Finish { completed: true });
    match opts.shard {
        Some(shard) => {
            report.blocks_missing = writer.blocks_missing();
            tracing::info!(
                "shard {shard}: {} blocks baked; {} of the store's {} not yet written",
                report.blocks_baked,
                report.blocks_missing,
                blocks.len()
            );
        }
        None => {
            writer.finish()?;
            report.finished = true;
        }
    }
    report.seconds = t.elapsed().as_secs_f64();
    if report.saturated > 0 {
        tracing::warn!(
            "{} u16 samples saturated at {} mm",
            report.saturated,
            scale * 65535.0
        );
    }
    Ok(report)
}

/// Writes `field`'s layout and metadata with other `samples` (e.g. a f32 bake quantized to f16)
/// as a finished store at `path`, replacing one that exists.
pub fn write_field<L: Layout>(path: &Path, field: &Field<L>, samples: &SampleData) -> Result<()> {
    let mut meta = field.meta.clone();
    meta.common.sample_type = samples.sample_type().name().into();
    meta.common.scale = samples.scale();
    let (windows, total_samples) = (field.layout.windows(), field.layout.total_samples());
    if samples.len() as u64 != total_samples {
        return Err(Error::param(
            "samples",
            "sample count differs from the layout",
        ));
    }
    let blocks = plan_row_blocks(
        windows,
        field.layout.row_len(),
        total_samples,
        BakeOptions::default().block_samples,
    );
    let store_layout = StoreLayout {
        sample_type: samples.sample_type(),
        windows: store_windows(windows),
        blocks: blocks
            .iter()
            .map(|b| (b.sample_begin, b.sample_end))
            .collect(),
        attributes: serde_json::to_value(&meta).expect("meta serializes"),
    };
    let (writer, todo) = StoreWriter::create_or_resume(path, &store_layout, StoreMode::Overwrite)?;
    let bytes = samples.to_le_bytes();
    let per = samples.sample_type().bytes();
    for b in todo {
        let blk = &blocks[b];
        writer.write_block(
            b,
            &bytes[blk.sample_begin as usize * per..blk.sample_end as usize * per],
        )?;
    }
    writer.finish()
}
