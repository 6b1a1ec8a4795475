//! Baking a DPP light field: every stored (direction, point) line is ray-marched through the
//! CT's density texture with the ray-march's own kernel, block by block (whole rows of
//! directions), each block written to the store as soon as it is baked so that an interrupted
//! bake resumes. GPU host (`GpuBakerDpp`, `shaders/bake_dpp.wgsl`) and CPU twin
//! (`bake_sample_dpp_cpu`); the block dispatch, the block loop and the store are the 2PP's
//! (`bake.rs`).

use std::path::Path;

use glam::{Mat4, Vec2, Vec3};

use super::bake::{
    bake_blocks, plan_row_blocks, sample_scale, store_windows, volume_dims, voxel_from_beam_f32,
    write_samples, BakeOptions, BakeReport, Block, BlockBaker,
};
use super::field::{CtMeta, Frame};
use super::field_dpp::{DppFieldMeta, LightFieldDpp};
use super::gpu_types::{BakeParamsDpp, DppParams, WindowGpu};
use super::layout_dpp::DppLayout;
use super::render_2pp::SampleData;
use super::store::StoreLayout;
use crate::error::Result;
use crate::gpu::shaders::Sampling;
use crate::render::raymarch::{integrate_line, GpuVolume};
use crate::volume::Volume;

/// CPU twin of `dpp_theta_trig` (shaders/shared/dpp.wgsl): `(cos θ, sin θ)` at global axis-1
/// lattice index `n`, in f32.
pub fn dpp_theta_trig(p: &DppParams, n: i32) -> Vec2 {
    let w = n as f32 * p.dir_step;
    if p.equal_area != 0 {
        return Vec2::new(w, (1.0 - w * w).max(0.0).sqrt());
    }
    Vec2::new(w.sin(), w.cos())
}

/// CPU twin of `dpp_direction`: the unit direction (toward the source) of `(n_phi, n_w)`.
pub fn dpp_direction(p: &DppParams, n_phi: i32, n_w: i32) -> Vec3 {
    let phi = n_phi as f32 * p.dir_step;
    let t = dpp_theta_trig(p, n_w);
    Vec3::new(t.y * phi.sin(), t.x, t.y * phi.cos())
}

/// CPU twin of `dpp_steps`: grid steps on P of direction `(n_phi, n_w)`, mm.
pub fn dpp_steps(p: &DppParams, n_phi: i32, n_w: i32) -> Vec2 {
    let phi = n_phi as f32 * p.dir_step;
    Vec2::new(
        p.pos_step_mm / phi.cos(),
        p.pos_step_mm / dpp_theta_trig(p, n_w).y,
    )
}

/// Splits a DPP layout into blocks of whole direction rows (one row: every φ at one w) of at
/// most ~`target_samples`.
pub fn plan_blocks_dpp(layout: &DppLayout, target_samples: u64) -> Vec<Block> {
    plan_row_blocks(
        &layout.windows,
        layout.dir_count[0] as usize,
        layout.total_samples,
        target_samples,
    )
}

/// CPU twin of `bake_dpp.wgsl` for one stored sample (direction `dir`, window-local `local`).
pub fn bake_sample_dpp_cpu(
    density: &[f32],
    dims: [usize; 3],
    params: &DppParams,
    window: &WindowGpu,
    dir: u32,
    local: u32,
    voxel_from_beam: &Mat4,
    step_vox: f32,
) -> f32 {
    let n_phi = params.dir_first[0] + (dir % params.dir_count[0]) as i32;
    let n_w = params.dir_first[1] + (dir / params.dir_count[0]) as i32;
    let d = dpp_direction(params, n_phi, n_w);
    let steps = dpp_steps(params, n_phi, n_w);
    let k = window.u0 + (local % window.nu) as i32;
    let l = window.v0 + (local / window.nu) as i32;
    let p = Vec3::new(k as f32 * steps.x, l as f32 * steps.y, 0.0);
    let origin = (*voxel_from_beam * p.extend(1.0)).truncate();
    let dir_vox = (*voxel_from_beam * d.extend(0.0)).truncate();
    integrate_line(density, dims, origin, dir_vox, d.length(), step_vox)
}

/// The DPP bake pipeline (long-lived).
pub struct GpuBakerDpp {
    inner: BlockBaker,
    pub sampling: Sampling,
}

impl GpuBakerDpp {
    /// Builds the pipeline with the ray-march's bindings.
    pub fn new(device: &wgpu::Device, sampling: Sampling) -> Result<Self> {
        Ok(GpuBakerDpp {
            inner: BlockBaker::new(device, "bake_dpp.wgsl", sampling)?,
            sampling,
        })
    }

    /// Bakes one block: the f32 WEPL (mm) of every sample in `block.sample_begin..sample_end`
    /// (page padding stays 0).
    pub fn bake_block(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        volume: &GpuVolume,
        layout: &DppLayout,
        voxel_from_beam: &Mat4,
        block: &Block,
        step_vox: f32,
    ) -> Result<Vec<f32>> {
        let windows: Vec<WindowGpu> = layout.windows[block.st_begin..block.st_end]
            .iter()
            .map(WindowGpu::from)
            .collect();
        let params = BakeParamsDpp {
            voxel_from_beam: voxel_from_beam.to_cols_array_2d(),
            dims: volume_dims(volume),
            dpp: DppParams::from(layout),
            dir_begin: block.st_begin as u32,
            n_dir: windows.len() as u32,
            block_start: block.sample_begin as u32,
            step_vox,
        };
        self.inner.bake(
            device,
            queue,
            volume,
            bytemuck::bytes_of(&params),
            &windows,
            block.sample_end - block.sample_begin,
            "DPP bake",
        )
    }
}

/// Bakes `layout` of `vol` (in `frame`) into a Zarr store at `path`, resuming a partial bake.
pub fn bake_dpp(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    baker: &GpuBakerDpp,
    gpu_volume: &GpuVolume,
    vol: &Volume,
    layout: &DppLayout,
    frame: &Frame,
    path: &Path,
    opts: &BakeOptions,
) -> Result<BakeReport> {
    let blocks = plan_blocks_dpp(layout, opts.block_samples);
    let scale = sample_scale(vol, opts.sample_type);
    let meta = DppFieldMeta::for_dpp(
        layout,
        frame,
        CtMeta::of(vol),
        opts.sample_type,
        scale,
        opts.step_vox,
        baker.sampling,
        gpu_volume.format,
    );
    let store_layout = StoreLayout {
        sample_type: opts.sample_type,
        windows: store_windows(&layout.windows),
        blocks: blocks
            .iter()
            .map(|b| (b.sample_begin, b.sample_end))
            .collect(),
        attributes: serde_json::to_value(&meta).expect("meta serializes"),
    };
    let voxel_from_beam = voxel_from_beam_f32(vol, &frame.ct_from_beam());
    bake_blocks(path, &store_layout, &blocks, opts, scale, |block| {
        baker.bake_block(
            device,
            queue,
            gpu_volume,
            layout,
            &voxel_from_beam,
            block,
            opts.step_vox,
        )
    })
}

/// Writes `field`'s layout and metadata with other `samples` (e.g. a f32 bake quantized to f16)
/// as a finished store at `path`, replacing one that exists.
pub fn write_field_dpp(path: &Path, field: &LightFieldDpp, samples: &SampleData) -> Result<()> {
    let mut meta = field.meta.clone();
    meta.sample_type = samples.sample_type().name().into();
    meta.scale = samples.scale();
    write_samples(
        path,
        &field.layout.windows,
        field.layout.dir_count[0] as usize,
        field.layout.total_samples,
        serde_json::to_value(&meta).expect("meta serializes"),
        samples,
    )
}
