//! What every light-field parameterization shares, and the one trait each implements.
//!
//! A layout decides which lines a light field stores for a projection space and where each lives
//! in one flat sample array: a lattice of *windows* (a 2PP st sample's uv window, a DPP
//! direction's grid window on the plane P), each a rectangle of lattice points stored row-major,
//! ragged, placed in storage pages of [`PAGE_SAMPLES`] that no window straddles
//! ([`place_in_page`]), so the GPU binds the samples as fixed-size pages. Everything that is not
//! the layout's own math (the field's metadata and store, the baker, the renderer, the
//! planner's search, the service) is written once over [`Layout`].
//!
//! **Adding a third parameterization**: write `layout/NAME/mod.rs` with its config, its lattice
//! uniform (`#[repr(C)]` mirror of a WGSL struct aliased `LatticeParams`), and `impl Layout`
//! (construction from a space and from a stored table, windows, coverage, eps1, and the f32
//! CPU twins `bake_line` / `render_ray` of its two shader functions); write
//! `shaders/bake_NAME.wgsl` (defines `lf_bake_line`, includes `shared/bake_lf.wgsl`) and
//! `shaders/render_NAME.wgsl` (defines `lf_sample`, includes `shared/render_lf.wgsl`); add a
//! variant to [`AnyField`](super::field::AnyField) and its planner to `plan/`; write
//! `layout/NAME/cpu_rows.rs` with `impl CpuLayout` and its row kernel for the native CPU
//! renderer. Bake, store, render, session, service and CLI then work for it unchanged.

pub mod dpp;
pub mod two_plane;

use std::fmt::Debug;

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use serde::{de::DeserializeOwned, Serialize};

use super::samples::SampleData;
use crate::error::Result;
use crate::geometry::space::{Aabb, Line, ProjectionSpace};

pub use dpp::{DirGrid, DppConfig, DppLayout};
pub use two_plane::{Slab2ppConfig, Slab2ppLayout};

/// Samples per storage page (2^25: 128 MiB of f32, 64 MiB of f16/u16), fixed so that a layout
/// does not depend on the device; devices with a smaller storage binding limit are refused.
pub const PAGE_SAMPLES: u64 = 1 << 25;

/// One window: samples `offset .. offset + nu * nv`, row-major in v, lattice origin (u0, v0).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Window {
    pub offset: u64,
    pub u0: i32,
    pub v0: i32,
    pub nu: u32,
    pub nv: u32,
}

impl Window {
    /// Number of samples.
    pub fn len(&self) -> u64 {
        self.nu as u64 * self.nv as u64
    }
    /// Whether it stores nothing.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Whether the 2x2 bilinear footprint at lattice index (k, l) lies inside.
    #[inline]
    pub fn holds_footprint(&self, k: i64, l: i64) -> bool {
        k >= self.u0 as i64
            && l >= self.v0 as i64
            && k + 1 < self.u0 as i64 + self.nu as i64
            && l + 1 < self.v0 as i64 + self.nv as i64
    }
}

/// Where a window of `len` samples goes when the next free sample is `offset`: there, or at the
/// next page boundary when it would straddle one (the GPU binds whole pages).
pub fn place_in_page(offset: u64, len: u64) -> u64 {
    if len > 0 && offset / PAGE_SAMPLES != (offset + len - 1) / PAGE_SAMPLES {
        (offset / PAGE_SAMPLES + 1) * PAGE_SAMPLES
    } else {
        offset
    }
}

/// The first lattice index and the count of lattice points at multiples of `step` that cover
/// `[lo, hi]` so that `floor(x)` and `floor(x) + 1` exist for every `x` in it; `None` when they
/// do not fit the GPU's i32 indices (a step far too fine). Checked in f64 before anything is
/// cast or allocated.
pub fn lattice_span(lo: f64, hi: f64, step: f64) -> Option<(i64, i64)> {
    let first = (lo / step).floor();
    let last = (hi / step).floor() + 1.0;
    let fits = |v: f64| v.is_finite() && v >= i32::MIN as f64 && v <= i32::MAX as f64;
    (fits(first) && fits(last) && last >= first).then(|| (first as i64, (last - first) as i64 + 1))
}

/// The smallest interval `[lo, hi]` holding every value (`[inf, -inf]` for none).
pub(crate) fn hull(values: impl IntoIterator<Item = f64>) -> [f64; 2] {
    values
        .into_iter()
        .fold([f64::INFINITY, f64::NEG_INFINITY], |[lo, hi], v| {
            [lo.min(v), hi.max(v)]
        })
}

/// The intersection of two intervals (empty when `lo > hi`).
pub(crate) fn intersect(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0].max(b[0]), a[1].min(b[1])]
}

/// What every layout of one space is computed from: its source box, field box and sigma
/// (computing sigma costs about a millisecond; the planner computes them once for many layouts).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpaceBounds {
    pub source_box: Aabb,
    pub field_box: Aabb,
    pub sigma: [f64; 2],
}

impl SpaceBounds {
    /// The bounds of `space` (validated).
    pub fn of(space: &ProjectionSpace) -> Result<Self> {
        space.validate()?;
        Ok(SpaceBounds {
            source_box: space.source_box(),
            field_box: space.field_box(),
            sigma: space.sigma(),
        })
    }
}

/// A lattice: first global index and count along each of its two axes.
pub type Lattice = ([i64; 2], [u32; 2]);

/// Checks a store's lattice and window table against the lattice recomputed from its space and
/// config (the store must describe the layout this code computes). `what` names the lattice.
pub fn check_stored_lattice(
    what: &'static str,
    stored: Lattice,
    computed: Lattice,
    n_windows: usize,
) -> Result<()> {
    if stored != computed {
        return Err(crate::Error::param(
            what,
            format!(
                "{:?} x {:?} stored, {:?} x {:?} from its space and config",
                stored.0, stored.1, computed.0, computed.1
            ),
        ));
    }
    let n = computed.1[0] as usize * computed.1[1] as usize;
    if n_windows != n {
        return Err(crate::Error::param(
            "windows",
            format!(
                "{n_windows} windows for a {what} of {}x{}",
                computed.1[0], computed.1[1]
            ),
        ));
    }
    Ok(())
}

/// `WindowGpu` of `shaders/shared/window.wgsl`: one window record. Keep in sync.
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

/// `FanBeam` of `shaders/shared/render_lf.wgsl`: one DRR's rays in the beam frame, mm. Keep in
/// sync.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct FanBeam {
    pub source: [f32; 4],
    pub pixel00: [f32; 4],
    pub col_step: [f32; 4],
    pub row_step: [f32; 4],
}

impl From<&crate::geometry::RayFanBeam> for FanBeam {
    /// From a fan in the beam frame (`BeamGeometry::ray_fan_beam`).
    fn from(f: &crate::geometry::RayFanBeam) -> Self {
        let v = |p: glam::DVec3| [p.x as f32, p.y as f32, p.z as f32, 0.0];
        FanBeam {
            source: v(f.source_mm),
            pixel00: v(f.pixel00_mm),
            col_step: v(f.col_step_mm),
            row_step: v(f.row_step_mm),
        }
    }
}

/// One fan's rays, beam frame, mm (`FanBeam` as vectors).
#[derive(Clone, Copy)]
pub(crate) struct Fan {
    pub src: Vec3,
    pub p00: Vec3,
    pub cs: Vec3,
    pub rs: Vec3,
}

impl From<&FanBeam> for Fan {
    fn from(f: &FanBeam) -> Self {
        let v3 = |a: [f32; 4]| Vec3::new(a[0], a[1], a[2]);
        Fan {
            src: v3(f.source),
            p00: v3(f.pixel00),
            cs: v3(f.col_step),
            rs: v3(f.row_step),
        }
    }
}

/// The fields of `RenderParams` (shaders/shared/render_lf.wgsl) after its `lattice`. Keep in
/// sync; the uniform is the layout's `Params` followed by this.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct RenderHeader {
    pub cols: u32,
    pub rows: u32,
    pub n_fans: u32,
    /// Multiplier turning a stored sample into mm (u16); 1 otherwise.
    pub scale: f32,
}

/// The fields of `BakeParams` (shaders/shared/bake_lf.wgsl) after its `lattice`. Keep in sync;
/// the uniform is the layout's `Params` followed by this.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct BakeHeader {
    /// Column-major beam (mm) -> continuous voxel index.
    pub voxel_from_beam: [[f32; 4]; 4],
    pub dims: [u32; 4],
    /// First window (global index) of the block, windows in it, its first flat sample.
    pub first_window: u32,
    pub n_windows: u32,
    pub block_start: u32,
    pub step_vox: f32,
    /// The walk over the block's windows (`bake::WindowOrder`): workgroup (x, y, z) bakes
    /// samples 64 y.. of window x of run `(z * run_stride) % n_runs`.
    pub run_windows: u32,
    pub n_runs: u32,
    pub run_stride: u32,
    /// 1: workgroup x is the window in its run and y the chunk of samples; 0: swapped.
    pub across_windows: u32,
}

/// A uniform made of a layout's lattice `Params` followed by a stage's header (`RenderHeader`,
/// `BakeHeader`): the WGSL structs put `lattice` first, and every `Params` is a multiple of 16
/// bytes (checked against naga in tests/shaders.rs), so the header starts right after it.
pub fn uniform_bytes<P: Pod, H: Pod>(lattice: &P, header: &H) -> Vec<u8> {
    debug_assert_eq!(std::mem::size_of::<P>() % 16, 0);
    [bytemuck::bytes_of(lattice), bytemuck::bytes_of(header)].concat()
}

/// A light-field parameterization: the math that decides which lines are stored and how a ray
/// reads them. Everything else is generic over it.
pub trait Layout: Clone + Debug + Send + Sync + Sized + 'static {
    /// How the layout is chosen (planes and steps, direction grid and steps).
    type Config: Copy + Debug + PartialEq + Serialize + DeserializeOwned + Send + Sync;
    /// The layout's own attributes in a store, beside the shared ones (serde-flattened into
    /// the field's attributes): its config and the lattice it implies.
    type Stored: Clone + Debug + PartialEq + Serialize + DeserializeOwned + Send + Sync;
    /// `#[repr(C)]` mirror of the WGSL lattice uniform (`LatticeParams`), a multiple of 16 bytes.
    type Params: Pod + Debug + PartialEq + Send + Sync;

    /// For messages: `"2PP"`, `"DPP"`.
    const KIND: &'static str;
    /// The version of this layout's math (lattice, windows, where a sample's ray lies), stored
    /// with every field as `layout_math_version` and required on open: bump it whenever that
    /// math changes, so that a field baked by other math is refused instead of read wrong.
    const MATH_VERSION: u32;
    /// Its bake shader (defines `lf_bake_line`).
    const BAKE_SHADER: &'static str;
    /// Its render shader (defines `lf_sample`).
    const RENDER_SHADER: &'static str;
    /// Whether a bake dispatch runs a run's windows in turn for each chunk of samples (`true`)
    /// or each window's samples in turn (`false`): whichever keeps consecutive workgroups'
    /// lines closest (`bake::WindowOrder`).
    const BAKE_ACROSS_WINDOWS: bool;

    /// The `parameterization` attribute of a field of `config`.
    fn parameterization_of(config: &Self::Config) -> &'static str;
    /// Whether a store's `parameterization` attribute names this layout.
    fn accepts(parameterization: &str) -> bool;

    /// Computes the layout of `space` for `config`.
    fn new(space: &ProjectionSpace, config: Self::Config) -> Result<Self>;
    /// The `total_samples` of `new(space, config)` (the same errors too), without keeping the
    /// windows: for searching many configurations of one space.
    fn count_samples(bounds: &SpaceBounds, config: &Self::Config) -> Result<u64>;
    /// The layout of a store: its lattice recomputed from `space` and the stored config (and
    /// refused, naming both, when it differs from the stored one), with the stored windows.
    fn from_stored(
        space: &ProjectionSpace,
        stored: &Self::Stored,
        windows: Vec<Window>,
        total_samples: u64,
    ) -> Result<Self>;
    /// Its attributes for a store.
    fn stored(&self) -> Self::Stored;

    fn space(&self) -> &ProjectionSpace;
    fn config(&self) -> &Self::Config;
    /// One window per lattice cell, in storage (increasing offset) order.
    fn windows(&self) -> &[Window];
    /// Windows per lattice row (the baker writes blocks of whole rows).
    fn row_len(&self) -> usize;
    /// Length of the flat sample array (windows plus page padding).
    fn total_samples(&self) -> u64;
    /// The lattice uniform of the shaders.
    fn params(&self) -> Self::Params;

    /// Whether every one of the 16 taps of a beam-frame line lies in a stored window (f64).
    fn covers_line(&self, line: &Line) -> bool;
    /// The ray-approximation error eps1 (mm², thesis eq. 5.3) of `line` against the lattices
    /// of `config`, inside `z_range` (beam frame, mm). Windows play no part.
    fn eps1(config: &Self::Config, line: &Line, z_range: [f64; 2]) -> f64;
    /// The finest positional step of the lattices of `config` (mm): the 2PP's finer plane
    /// step, the DPP's positional step. The automatic bake step is a fraction of it
    /// (`bake::auto_step_vox`).
    fn finest_step_mm(config: &Self::Config) -> f64;

    /// CPU twin of the bake shader's `lf_bake_line`: the beam-frame line `(origin, dir)` of
    /// sample `local` of window `win` (global index), `|dir|` mm per unit of its parameter.
    fn bake_line(p: &Self::Params, win: u32, w: &WindowGpu, local: u32) -> (Vec3, Vec3);
    /// CPU twin of the render shader's `lf_sample`: the WEPL (mm) of the line from `src` along
    /// `ray` (beam frame), `None` when a tap falls outside the stored windows.
    fn render_ray(
        p: &Self::Params,
        windows: &[WindowGpu],
        samples: &SampleData,
        src: Vec3,
        ray: Vec3,
    ) -> Option<f32>;

    /// Samples actually stored (without page padding).
    fn stored_samples(&self) -> u64 {
        self.windows().iter().map(|w| w.len()).sum()
    }
}

/// `mix(a, b, t)` of WGSL as the CPU twins compute it: `a * (1 - t) + b * t`, in that order.
#[inline]
pub(crate) fn mix(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

/// CPU twin of `window_bilinear` (shaders/shared/render_lf.wgsl): bilinear interpolation at
/// lattice cell (k, l), fractions (fu, fv), inside window `win`; `None` when the 2x2 footprint
/// is not inside it.
#[inline]
pub fn window_bilinear(
    windows: &[WindowGpu],
    samples: &SampleData,
    win: u32,
    k: i32,
    l: i32,
    fu: f32,
    fv: f32,
) -> Option<f32> {
    let w = windows[win as usize];
    let (du, dv) = (k - w.u0, l - w.v0);
    if du < 0 || dv < 0 || du + 1 >= w.nu as i32 || dv + 1 >= w.nv as i32 {
        return None;
    }
    let base = (w.offset + dv as u32 * w.nu + du as u32) as usize;
    let a = samples.fetch(base);
    let b = samples.fetch(base + 1);
    let c = samples.fetch(base + w.nu as usize);
    let d = samples.fetch(base + w.nu as usize + 1);
    Some(mix(mix(a, b, fu), mix(c, d, fu), fv))
}

/// Bilinear blend of four values (the CPU twin of the shaders' outer `mix(mix(..), mix(..))`).
#[inline]
pub fn blend4(v00: f32, v10: f32, v01: f32, v11: f32, fx: f32, fy: f32) -> f32 {
    mix(mix(v00, v10, fx), mix(v01, v11, fx), fy)
}

/// CPU twin of the render shaders' entry point (shaders/shared/render_lf.wgsl) for one fan
/// (beam frame): WEPL in mm, NaN where a tap falls outside the stored windows.
pub fn render_cpu<L: Layout>(
    layout: &L,
    samples: &SampleData,
    fan: &FanBeam,
    cols: u32,
    rows: u32,
) -> Vec<f32> {
    use rayon::prelude::*;
    let p = layout.params();
    let windows: Vec<WindowGpu> = layout.windows().iter().map(WindowGpu::from).collect();
    let Fan { src, p00, cs, rs } = Fan::from(fan);
    let mut out = vec![0.0f32; cols as usize * rows as usize];
    out.par_chunks_mut(cols as usize)
        .enumerate()
        .for_each(|(y, line)| {
            for (x, px) in line.iter_mut().enumerate() {
                let pix = p00 + cs * x as f32 + rs * y as f32;
                *px = L::render_ray(&p, &windows, samples, src, pix - src).unwrap_or(f32::NAN);
            }
        });
    out
}

/// What the CPU twin of a bake ray-marches: the CT's water-equivalent density (x fastest), its
/// dimensions, where it sits in the light-field frame and the step.
#[derive(Clone, Copy)]
pub struct CpuBakeCt<'a> {
    pub density: &'a [f32],
    pub dims: [usize; 3],
    /// Beam frame (mm) -> continuous voxel index, f32 as the shader uses it.
    pub voxel_from_beam: glam::Mat4,
    pub step_vox: f32,
}

/// CPU twin of the bake shaders' entry point (shaders/shared/bake_lf.wgsl) for one stored
/// sample: window `win` (global index), window-local index `local`.
pub fn bake_sample_cpu<L: Layout>(
    ct: &CpuBakeCt,
    params: &L::Params,
    window: &WindowGpu,
    win: u32,
    local: u32,
) -> f32 {
    let (p, d) = L::bake_line(params, win, window, local);
    let origin = (ct.voxel_from_beam * p.extend(1.0)).truncate();
    let dir = (ct.voxel_from_beam * d.extend(0.0)).truncate();
    crate::render::raymarch::integrate_line(
        ct.density,
        ct.dims,
        None,
        origin,
        dir,
        d.length(),
        ct.step_vox,
    )
}
