//! `#[repr(C)]` + Pod mirrors of the light-field shaders' structs. Keep in sync with
//! `shaders/shared/slab_2pp.wgsl`, `shaders/bake_2pp.wgsl` and `shaders/render_2pp.wgsl`, and
//! (the DPP's) `shaders/shared/dpp.wgsl`, `shaders/bake_dpp.wgsl`, `shaders/render_dpp.wgsl`;
//! `tests/shaders.rs` checks their sizes against naga's layout.

use bytemuck::{Pod, Zeroable};

use super::layout_2pp::{Slab2ppLayout, Window};

/// `WindowGpu`: one st sample's uv window.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct WindowGpu {
    pub offset: u32,
    pub u0: i32,
    pub v0: i32,
    pub nu: u32,
    pub nv: u32,
}

impl From<&Window> for WindowGpu {
    fn from(w: &Window) -> Self {
        WindowGpu {
            offset: w.offset as u32,
            u0: w.u0,
            v0: w.v0,
            nu: w.nu,
            nv: w.nv,
        }
    }
}

/// `SlabParams`: the lattice of a 2PP layout.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct SlabParams {
    pub st_first: [i32; 2],
    pub st_count: [u32; 2],
    pub st_step_mm: f32,
    pub uv_step_mm: f32,
    pub z_st_mm: f32,
    pub z_uv_mm: f32,
}

impl From<&Slab2ppLayout> for SlabParams {
    fn from(l: &Slab2ppLayout) -> Self {
        SlabParams {
            st_first: [l.st_first[0] as i32, l.st_first[1] as i32],
            st_count: l.st_count,
            st_step_mm: l.config.st_step_mm as f32,
            uv_step_mm: l.config.uv_step_mm as f32,
            z_st_mm: l.config.z_st_mm as f32,
            z_uv_mm: l.config.z_uv_mm as f32,
        }
    }
}

/// `BakeParams` of `bake_2pp.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct BakeParams {
    /// Column-major beam (mm) -> continuous voxel index.
    pub voxel_from_beam: [[f32; 4]; 4],
    pub dims: [u32; 4],
    pub slab: SlabParams,
    pub st_begin: u32,
    pub n_st: u32,
    pub block_start: u32,
    pub step_vox: f32,
}

/// `RenderParams` of `render_2pp.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct RenderParams {
    pub slab: SlabParams,
    pub cols: u32,
    pub rows: u32,
    pub n_fans: u32,
    pub scale: f32,
}

/// `FanBeam` of `render_2pp.wgsl`: one DRR's rays in the beam frame, mm.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct FanBeam {
    pub source: [f32; 4],
    pub pixel00: [f32; 4],
    pub col_step: [f32; 4],
    pub row_step: [f32; 4],
}

impl From<&crate::geometry::RayFan> for FanBeam {
    /// From a fan already in the beam frame (`BeamGeometry::ray_fan_beam`).
    fn from(f: &crate::geometry::RayFan) -> Self {
        let v = |p: glam::DVec3| [p.x as f32, p.y as f32, p.z as f32, 0.0];
        FanBeam {
            source: v(f.source_mm),
            pixel00: v(f.pixel00_mm),
            col_step: v(f.col_step_mm),
            row_step: v(f.row_step_mm),
        }
    }
}

/// `DppParams` of `shaders/shared/dpp.wgsl`: the lattices of a DPP layout. Keep in sync.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct DppParams {
    /// First global lattice index along φ and w.
    pub dir_first: [i32; 2],
    pub dir_count: [u32; 2],
    /// Directional step in lattice units (radians of φ and e, or units of s = cos θ).
    pub dir_step: f32,
    /// Positional step h on the plane orthogonal to each direction, mm.
    pub pos_step_mm: f32,
    /// 1 for the equal-area grid, 0 for the spherical one.
    pub equal_area: u32,
    pub _pad: u32,
}

impl From<&super::layout_dpp::DppLayout> for DppParams {
    fn from(l: &super::layout_dpp::DppLayout) -> Self {
        DppParams {
            dir_first: [l.dir_first[0] as i32, l.dir_first[1] as i32],
            dir_count: l.dir_count,
            dir_step: l.config.dir_step() as f32,
            pos_step_mm: l.config.pos_step_mm as f32,
            equal_area: (l.config.grid == super::layout_dpp::DirGrid::EqualArea) as u32,
            _pad: 0,
        }
    }
}

/// `BakeParamsDpp` of `shaders/bake_dpp.wgsl`. Keep in sync.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct BakeParamsDpp {
    /// Column-major beam (mm) -> continuous voxel index.
    pub voxel_from_beam: [[f32; 4]; 4],
    pub dims: [u32; 4],
    pub dpp: DppParams,
    /// First direction (window index) of the block, directions in it, its first flat sample.
    pub dir_begin: u32,
    pub n_dir: u32,
    pub block_start: u32,
    pub step_vox: f32,
}

/// `RenderParamsDpp` of `shaders/render_dpp.wgsl`. Keep in sync.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct RenderParamsDpp {
    pub dpp: DppParams,
    pub cols: u32,
    pub rows: u32,
    pub n_fans: u32,
    pub scale: f32,
}
