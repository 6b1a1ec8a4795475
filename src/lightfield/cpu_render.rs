//! The native CPU light-field renderer: a field held in host memory rendered by rayon over
//! image rows, for machines whose only adapter is a CPU (Mesa's lavapipe), where it is much
//! faster than the WGSL renderer run by the software driver (docs/performance.md).
//!
//! **Bit-compatible with the twin.** Every pixel is computed by the same f32 operations, in the
//! same order, as the CPU twin of the WGSL renderer (`layout::render_cpu`: each layout's
//! `render_ray`, `window_bilinear`, `blend4`, `SampleData::fetch`), so the images are equal to
//! the twin's bit for bit (tests/cpu_render.rs), NaN exactly where the twin's is. The speed
//! comes from work the twin repeats and this renderer does once, never from reordered floats:
//! - f16 and u16 samples are widened to f32 once, when the field is loaded (up to
//!   [`WIDEN_MAX_BYTES`] of f32; the same values the per-tap conversion gives); beyond that the
//!   sample type is resolved once per render (a monomorphised fetch per type, no `match` per
//!   tap) and f16 is widened inline ([`f16_to_f32`], equal to `half`'s conversion for all 65536
//!   patterns, tested);
//! - `floor` inline and branch-free ([`floor_f32`], equal to `f32::floor` for all 2^32
//!   patterns, tested; `f32::floor` is a libm call on the baseline x86-64 target);
//! - the 2PP in segments of 128 pixels of a row: the plane crossings and floors of all of them
//!   in a loop the compiler vectorises (each lane the twin's scalar operations), then the
//!   sample indices of each (st cell, uv cell) the segment enters, then all their loads in one
//!   loop of independent loads (many cache misses in flight at once, not one per cell behind
//!   the arithmetic: the loads reordered, never the arithmetic), then the taps;
//! - the DPP in segments of 128 pixels too, each step a loop over the segment: the rays, plane
//!   points, directions and direction lattice coordinates (vectorised: the twin's `atan2` is
//!   `atan2_f32`, f32 operations, no libm call), the taps' grid coordinates (vectorised), the
//!   footprints, all their loads, then the bilinears and the blend;
//! - per fan and per row: the plane offsets `z - src.z`, `row_step * y`;
//! - per pixel: the 2PP's two plane parameters `(z - src.z) / d.z` once each (the twin
//!   computes each twice, the same value);
//! - per direction (DPP): the grid steps `dpp_steps` in a table built once per field;
//! - the four windows (and DPP steps) of the last lattice cell, reused while neighbouring
//!   pixels stay in it (they mostly do: a cell spans several pixels);
//! - the 2PP's 16 samples of an (st cell, uv cell) loaded once for the run of pixels in it
//!   (most runs are several pixels: a uv cell spans several pixels and an st cell several
//!   more), and its four window bilinears in the four lanes of one `Vec4` (lane by lane the
//!   twin's scalar operations);
//! - no `Option` or `Vec` per tap; rayon over the rows of every fan of a call.

use bytemuck::Zeroable;
use glam::{Vec2, Vec3, Vec4};
use rayon::prelude::*;

use super::field::AnyField;
use super::layout::dpp::{dpp_coords_of_angles, dpp_dir_angles, dpp_steps, DppParams};
use super::layout::two_plane::SlabParams;
use super::layout::{blend4, mix, DppLayout, Fan, FanBeam, Layout, Slab2ppLayout, WindowGpu};
use super::samples::SampleData;
use crate::error::{Error, Result};

/// f16 to f32, bit for bit what `half::f16::to_f32` gives (tested over every pattern): normal
/// numbers and zeros are widened inline, branch-free (exact: rebias the exponent by 112, shift
/// the mantissa), the rare subnormals, infinities and NaNs go through `half` out of line.
#[inline(always)]
pub fn f16_to_f32(h: half::f16) -> f32 {
    let b = h.to_bits() as u32;
    let mag = b & 0x7fff;
    if mag.wrapping_sub(1) < 0x3ff || mag >= 0x7c00 {
        return f16_to_f32_rare(h);
    }
    // 0x1c000 = 112 << 10; a zero stays a zero of its sign.
    let wide = if mag == 0 { 0 } else { (mag + 0x1_c000) << 13 };
    f32::from_bits((b & 0x8000) << 16 | wide)
}

#[cold]
#[inline(never)]
fn f16_to_f32_rare(h: half::f16) -> f32 {
    h.to_f32()
}

/// `x.floor()` bit for bit for every non-NaN `x` (NaN stays NaN; tested over all 2^32
/// patterns), inline and branch-free so that it vectorises: on the baseline x86-64 target
/// `f32::floor` is a call into libm, four to ten of them per pixel. Below 2^23 in magnitude,
/// adding and subtracting 2^23 (with the sign of `x`) rounds to the nearest integer exactly;
/// step down where that rounded up; the sign is copied so that `-0.0` stays `-0.0`. From 2^23
/// on (and for infinities) every f32 is an integer already.
#[inline(always)]
pub fn floor_f32(x: f32) -> f32 {
    const TWO_23: f32 = 8_388_608.0;
    let c = TWO_23.copysign(x);
    let r = (x + c) - c;
    let r = if r > x { r - 1.0 } else { r };
    if x.abs() < TWO_23 {
        r.copysign(x)
    } else {
        x
    }
}

/// `Vec2::floor` bit for bit ([`floor_f32`] per component).
#[inline(always)]
fn floor2(v: Vec2) -> Vec2 {
    Vec2::new(floor_f32(v.x), floor_f32(v.y))
}

/// A sample array of one stored type: `at(i)` is `SampleData::fetch(i)` bit for bit.
trait Fetch: Copy + Send + Sync {
    fn at(self, i: usize) -> f32;
}

/// The samples of `K` channels at one lattice index: one channel as it is stored, or two
/// interleaved (`[total, bone]` side by side, so that one cache line serves both).
trait Channels<const K: usize>: Copy + Send + Sync {
    fn at(self, i: usize) -> [f32; K];
}

impl<S: Fetch> Channels<1> for S {
    #[inline(always)]
    fn at(self, i: usize) -> [f32; 1] {
        [Fetch::at(self, i)]
    }
}

/// Two channels interleaved in one array: sample `i` of channel `k` at `2 i + k`.
#[derive(Clone, Copy)]
struct Pairs<S>(S);
impl<S: Fetch> Channels<2> for Pairs<S> {
    #[inline(always)]
    fn at(self, i: usize) -> [f32; 2] {
        [self.0.at(2 * i), self.0.at(2 * i + 1)]
    }
}

/// The first of two interleaved channels alone (a two-material field rendered as one).
#[derive(Clone, Copy)]
struct FirstOfPairs<S>(S);
impl<S: Fetch> Fetch for FirstOfPairs<S> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        self.0.at(2 * i)
    }
}

#[derive(Clone, Copy)]
struct F32s<'a>(&'a [f32]);
impl Fetch for F32s<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        self.0[i]
    }
}

#[derive(Clone, Copy)]
struct F16s<'a>(&'a [half::f16]);
impl Fetch for F16s<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        f16_to_f32(self.0[i])
    }
}

#[derive(Clone, Copy)]
struct U16s<'a>(&'a [u16], f32);
impl Fetch for U16s<'_> {
    #[inline(always)]
    fn at(self, i: usize) -> f32 {
        self.0[i] as f32 * self.1
    }
}

/// The first sample of the 2x2 footprint at lattice cell (k, l) of a window already looked up
/// (the twin's `window_bilinear` reads it, the next, and the two a window row on); `None`
/// where the footprint leaves the window (where `window_bilinear` is `None`).
#[inline(always)]
fn first_sample(w: &WindowGpu, k: i32, l: i32) -> Option<u32> {
    let (du, dv) = (k - w.u0, l - w.v0);
    if du < 0 || dv < 0 || du + 1 >= w.nu as i32 || dv + 1 >= w.nv as i32 {
        return None;
    }
    Some(w.offset + dv as u32 * w.nu + du as u32)
}

/// `mix` of the twin in four lanes: `a * (1 - t) + b * t`, each lane the scalar operations.
#[inline(always)]
fn mix4(a: Vec4, b: Vec4, t: f32) -> Vec4 {
    a * (1.0 - t) + b * t
}

/// The first sample of the 2x2 footprint at lattice cell (k, l) of each of the four windows
/// of an st cell, and the windows' widths; `None` when a footprint leaves its window (where
/// the twin's `window_bilinear` is `None`).
#[inline(always)]
fn footprints(w: &[WindowGpu; 4], k: i32, l: i32) -> Option<([u32; 4], [u32; 4])> {
    Some((
        [
            first_sample(&w[0], k, l)?,
            first_sample(&w[1], k, l)?,
            first_sample(&w[2], k, l)?,
            first_sample(&w[3], k, l)?,
        ],
        [w[0].nu, w[1].nu, w[2].nu, w[3].nu],
    ))
}

/// The four windows' footprints at `base` (widths `nu`) as the corners `[a, b, c, d]` of the
/// twin's `window_bilinear` (a, b in one window row, c, d in the next), window `n` in lane `n`.
/// Per channel.
#[inline(always)]
fn gather16<C: Channels<K>, const K: usize>(
    s: C,
    base: &[u32; 4],
    nu: &[u32; 4],
) -> [[Vec4; 4]; K] {
    let at = |n: usize, d: u32| s.at(base[n] as usize + d as usize);
    let mut out = [[Vec4::ZERO; 4]; K];
    for (corner, d) in [[0; 4], [1; 4], *nu, nu.map(|n| n + 1)].iter().enumerate() {
        let v = [at(0, d[0]), at(1, d[1]), at(2, d[2]), at(3, d[3])];
        for k in 0..K {
            out[k][corner] = Vec4::new(v[0][k], v[1][k], v[2][k], v[3][k]);
        }
    }
    out
}

/// Pixels of a row handled together: first the lattice coordinates of all of them (a loop the
/// compiler vectorises: the divisions and floors in SIMD lanes, each lane the twin's scalar
/// operations), then the sample indices of every (st cell, uv cell) they enter, then the
/// loads of those cells (a loop of independent loads, so that many cache misses are in flight
/// at once instead of one per cell behind the arithmetic), then the taps' arithmetic.
const SEG: usize = 128;

/// The slot of a 2PP pixel that renders NaN (off the st lattice, or a footprint leaves its
/// window); any other slot is the entry of the segment's cells it takes its 16 samples from.
const OUTSIDE: u8 = u8::MAX;

/// Row `y` of a fan through a 2PP field (`Slab2ppLayout::render_ray` per pixel), a segment of
/// [`SEG`] pixels at a time. The loads are reordered (all cells of a segment before any
/// arithmetic), never the arithmetic: every pixel is the twin's f32 operations in its order.
fn row_2pp<C: Channels<K>, const K: usize>(
    p: &SlabParams,
    windows: &[WindowGpu],
    s: C,
    fan: &Fan,
    y: usize,
    out: &mut [f32],
) {
    let src = fan.src;
    let rs_y = fan.rs * y as f32;
    let (dz_st, dz_uv) = (p.z_st_mm - src.z, p.z_uv_mm - src.z);
    let (first_s, first_t) = (p.st_first[0] as f32, p.st_first[1] as f32);
    let (count_s, count_t) = (p.st_count[0] as f32, p.st_count[1] as f32);
    let row = p.st_count[0];
    // The windows of the last st cell (index of its first st sample).
    let mut cell = u32::MAX;
    let mut w = [WindowGpu::zeroed(); 4];
    // Lattice coordinates (floored) and fractions of a segment's pixels: s, t, u, v.
    let mut lo = [[0.0f32; SEG]; 4];
    let mut fr = [[0.0f32; SEG]; 4];
    // Per pixel, its entry in `cells`, or OUTSIDE (off the st lattice, or a footprint leaves
    // its window: where the twin's `window_bilinear` is None); per entry the first sample of
    // each of its four windows' footprints and the windows' widths, then its 16 samples.
    let mut slot = [OUTSIDE; SEG];
    let mut cells = [([0u32; 4], [0u32; 4]); SEG];
    let mut corners = [[[Vec4::ZERO; 4]; K]; SEG];
    // `out` holds K channels per pixel, interleaved: a segment is SEG pixels of K values.
    for (n, seg) in out.chunks_mut(SEG * K).enumerate() {
        let len = seg.len() / K;
        for m in 0..SEG {
            let x = (n * SEG + m) as f32;
            // `(p00 + cs * x + rs * y) - src` of glam, component by component.
            let dx = (fan.p00.x + fan.cs.x * x + rs_y.x) - src.x;
            let dy = (fan.p00.y + fan.cs.y * x + rs_y.y) - src.y;
            let dz = (fan.p00.z + fan.cs.z * x + rs_y.z) - src.z;
            let (a_st, a_uv) = (dz_st / dz, dz_uv / dz);
            let c = [
                (src.x + dx * a_st) / p.st_step_mm - first_s,
                (src.y + dy * a_st) / p.st_step_mm - first_t,
                (src.x + dx * a_uv) / p.uv_step_mm,
                (src.y + dy * a_uv) / p.uv_step_mm,
            ];
            for a in 0..4 {
                lo[a][m] = floor_f32(c[a]);
                fr[a][m] = c[a] - lo[a][m];
            }
        }
        // The (st cell, uv cell) of each pixel: a new entry where it differs from the last.
        let mut key = (u32::MAX, i32::MIN, i32::MIN);
        let mut last = OUTSIDE;
        let mut n_cells = 0usize;
        for m in 0..len {
            let (s0, t0) = (lo[0][m], lo[1][m]);
            if s0 < 0.0 || t0 < 0.0 || s0 + 1.0 >= count_s || t0 + 1.0 >= count_t {
                slot[m] = OUTSIDE;
                continue;
            }
            let (i, j, k, l) = (s0 as u32, t0 as u32, lo[2][m] as i32, lo[3][m] as i32);
            let c = j * row + i;
            if c != cell {
                cell = c;
                w = [
                    windows[c as usize],
                    windows[c as usize + 1],
                    windows[(c + row) as usize],
                    windows[(c + row) as usize + 1],
                ];
            }
            if (c, k, l) != key {
                key = (c, k, l);
                last = match footprints(&w, k, l) {
                    Some(f) => {
                        cells[n_cells] = f;
                        n_cells += 1;
                        (n_cells - 1) as u8
                    }
                    None => OUTSIDE,
                };
            }
            slot[m] = last;
        }
        // The loads, cell after cell, nothing waiting on them.
        for ((base, nu), corner) in cells[..n_cells].iter().zip(corners.iter_mut()) {
            *corner = gather16(s, base, nu);
        }
        for (m, px) in seg.chunks_mut(K).enumerate() {
            for (k, px) in px.iter_mut().enumerate() {
                *px = match slot[m] {
                    OUTSIDE => f32::NAN,
                    e => {
                        let [a, b, c, d] = corners[e as usize][k];
                        let (fs, ft, fu, fv) = (fr[0][m], fr[1][m], fr[2][m], fr[3][m]);
                        // The twin's `mix(mix(a, b, fu), mix(c, d, fu), fv)` of each window,
                        // the four windows in the lanes (the same f32 operations lane by lane).
                        let v = mix4(mix4(a, b, fu), mix4(c, d, fu), fv);
                        blend4(v.x, v.y, v.z, v.w, fs, ft)
                    }
                };
            }
        }
    }
}

/// Row `y` of a fan through a DPP field (`DppLayout::render_ray` per pixel), a segment of
/// [`SEG`] pixels at a time; `steps` holds `dpp_steps` of every direction, in window order.
/// Each pass is a loop over the segment's pixels, the twin's operations pixel by pixel: the
/// rays, their unit directions and plane points (a loop the compiler vectorises); the
/// directions' angles (the twin's [`atan2_f32`](super::layout::dpp::atan2_f32), f32
/// operations, no libm call: vectorised too); the direction lattice coordinates and test;
/// per pixel the grid steps of its cell's four directions; the four taps' grid
/// coordinates (vectorised); their footprints' first samples; all their loads (a loop of
/// independent loads); the bilinears and the blend.
fn row_dpp<C: Channels<K>, const K: usize>(
    p: &DppParams,
    windows: &[WindowGpu],
    steps: &[Vec2],
    s: C,
    fan: &Fan,
    y: usize,
    out: &mut [f32],
) {
    let src = fan.src;
    let rs_y = fan.rs * y as f32;
    let src_xy = Vec2::new(src.x, src.y);
    let dz = 0.0 - src.z;
    let (count_phi, count_w) = (p.dir_count[0] as f32, p.dir_count[1] as f32);
    let row = p.dir_count[0];
    // The four directions (windows) of the last direction cell and their grid steps.
    let mut cell = u32::MAX;
    let mut dirs = [0u32; 4];
    let mut st = [Vec2::ONE; 4];
    // Per pixel of a segment: its unit direction, its point on the plane, the direction's
    // angles, its direction lattice cell and fractions, whether it lies inside the lattice.
    let mut dir = [Vec3::Z; SEG];
    let mut pos = [Vec2::ZERO; SEG];
    let mut ang = [Vec2::ZERO; SEG];
    let mut lat = [Vec2::ZERO; SEG];
    let mut fr = [Vec2::ZERO; SEG];
    let mut inside = [false; SEG];
    // Per tap (the cell's four directions) and pixel: the direction and its grid steps, then the
    // grid cell and fractions at the pixel's point, the footprint's first sample and its
    // window's width (None where the footprint leaves the window), then the four samples.
    let mut tap_dir = [[0u32; SEG]; 4];
    let mut tap_steps = [[Vec2::ONE; SEG]; 4];
    let mut tap_cell = [[Vec2::ZERO; SEG]; 4];
    let mut tap_fr = [[Vec2::ZERO; SEG]; 4];
    let mut tap_at = [[None::<(u32, u32)>; SEG]; 4];
    let mut tap_v = [[[[0.0f32; 4]; K]; SEG]; 4];
    // `out` holds K channels per pixel, interleaved: a segment is SEG pixels of K values.
    for (n, seg) in out.chunks_mut(SEG * K).enumerate() {
        let len = seg.len() / K;
        for m in 0..SEG {
            let ray = (fan.p00 + fan.cs * (n * SEG + m) as f32 + rs_y) - src;
            dir[m] = if ray.z < 0.0 { -ray } else { ray }.normalize();
            pos[m] = src_xy + Vec2::new(ray.x, ray.y) * (dz / ray.z);
        }
        for m in 0..SEG {
            ang[m] = dpp_dir_angles(p, dir[m]);
        }
        for m in 0..SEG {
            let fd = dpp_coords_of_angles(p, ang[m]);
            let fd0 = floor2(fd);
            fr[m] = fd - fd0;
            lat[m] = fd0;
            inside[m] =
                !(fd0.x < 0.0 || fd0.y < 0.0 || fd0.x + 1.0 >= count_phi || fd0.y + 1.0 >= count_w);
        }
        inside[len..].fill(false);
        for m in 0..len {
            if !inside[m] {
                continue;
            }
            let c = lat[m].y as u32 * row + lat[m].x as u32;
            if c != cell {
                cell = c;
                dirs = [c, c + 1, c + row, c + row + 1];
                let at = |t: usize| steps[dirs[t] as usize];
                st = [at(0), at(1), at(2), at(3)];
            }
            for t in 0..4 {
                tap_dir[t][m] = dirs[t];
                tap_steps[t][m] = st[t];
            }
        }
        for t in 0..4 {
            for m in 0..SEG {
                // The twin's tap: `uv = pos / steps`, its floor and fraction.
                let uv = pos[m] / tap_steps[t][m];
                let uv0 = floor2(uv);
                tap_fr[t][m] = uv - uv0;
                tap_cell[t][m] = uv0;
            }
        }
        // The footprints in the windows of each pixel's four directions.
        for t in 0..4 {
            for m in 0..len {
                if inside[m] {
                    let w = &windows[tap_dir[t][m] as usize];
                    let (k, l) = (tap_cell[t][m].x as i32, tap_cell[t][m].y as i32);
                    tap_at[t][m] = first_sample(w, k, l).map(|b| (b, w.nu));
                }
            }
        }
        // The loads, nothing waiting on them.
        for t in 0..4 {
            for m in 0..len {
                if let (true, Some((b, nu))) = (inside[m], tap_at[t][m]) {
                    let (b, nu) = (b as usize, nu as usize);
                    let v = [s.at(b), s.at(b + 1), s.at(b + nu), s.at(b + nu + 1)];
                    for k in 0..K {
                        tap_v[t][m][k] = [v[0][k], v[1][k], v[2][k], v[3][k]];
                    }
                }
            }
        }
        for (m, px) in seg.chunks_mut(K).enumerate() {
            let covered = inside[m] && (0..4).all(|t| tap_at[t][m].is_some());
            for (k, px) in px.iter_mut().enumerate() {
                // The twin's `window_bilinear` of each tap, then `blend4` over the four.
                let bilinear = |t: usize| {
                    let [a, b, c, d] = tap_v[t][m][k];
                    let f = tap_fr[t][m];
                    mix(mix(a, b, f.x), mix(c, d, f.x), f.y)
                };
                let (v0, v1, v2, v3) = (bilinear(0), bilinear(1), bilinear(2), bilinear(3));
                *px = if covered {
                    blend4(v0, v1, v2, v3, fr[m].x, fr[m].y)
                } else {
                    f32::NAN
                };
            }
        }
    }
}

/// What a layout keeps for the CPU renderer.
#[derive(Clone, Debug)]
enum Lattice {
    TwoPlane(SlabParams),
    /// The lattice uniform and `dpp_steps` of every direction (window order).
    Dpp(DppParams, Vec<Vec2>),
}

/// A layout the CPU renderer can render: every layout has one (the `match` in
/// [`CpuField::of_field`] makes a new parameterization add its own).
pub trait CpuLayout: Layout {
    #[doc(hidden)]
    fn cpu_lattice(&self) -> CpuLattice;
}

/// What a layout hands the CPU renderer (opaque).
#[derive(Clone, Debug)]
pub struct CpuLattice(Lattice);

impl CpuLayout for Slab2ppLayout {
    fn cpu_lattice(&self) -> CpuLattice {
        CpuLattice(Lattice::TwoPlane(self.params()))
    }
}

impl CpuLayout for DppLayout {
    fn cpu_lattice(&self) -> CpuLattice {
        let p = self.params();
        let steps = (0..p.dir_count[1])
            .flat_map(|i| {
                (0..p.dir_count[0]).map(move |j| {
                    dpp_steps(&p, p.dir_first[0] + j as i32, p.dir_first[1] + i as i32)
                })
            })
            .collect();
        CpuLattice(Lattice::Dpp(p, steps))
    }
}

/// The largest f32 copy of an f16 or u16 field the CPU renderer makes (1 GiB: a 512 MiB field);
/// larger fields are widened per tap instead.
pub const WIDEN_MAX_BYTES: u64 = 1 << 30;

/// A light field in host memory, ready for the CPU renderer: its lattice, window table and
/// samples. f16 and u16 samples are widened to f32 once, when the copy is at most
/// [`WIDEN_MAX_BYTES`]: the values the per-tap conversion gives (`f16_to_f32`, `v * scale`),
/// so the images are the same bit for bit, without a conversion per tap (a large share of an
/// f16 render's time: docs/performance.md).
pub struct CpuField {
    /// `"2PP"`, `"DPP"` (for names).
    pub kind: &'static str,
    lattice: Lattice,
    windows: Vec<WindowGpu>,
    samples: SampleData,
    /// Whether `samples` holds two channels interleaved (a two-material field: `[total, bone]`
    /// per lattice sample), rendered with the same taps by [`CpuField::render_two`].
    two: bool,
}

/// `samples` as f32 when they are f16 or u16 and the copy fits [`WIDEN_MAX_BYTES`]: exactly the
/// values `F16s::at` / `U16s::at` fetch.
fn widened(samples: SampleData) -> SampleData {
    if samples.len() as u64 * 4 > WIDEN_MAX_BYTES {
        return samples;
    }
    match samples {
        SampleData::F16(v) => SampleData::F32(v.par_iter().map(|&h| f16_to_f32(h)).collect()),
        SampleData::U16(v, scale) => {
            SampleData::F32(v.par_iter().map(|&q| q as f32 * scale).collect())
        }
        f32s => f32s,
    }
}

impl CpuField {
    /// The field of `layout` with `samples`; refused when the samples do not fill the layout
    /// or a window lies outside them.
    pub fn new<L: CpuLayout>(layout: &L, samples: SampleData) -> Result<Self> {
        Self::new_with(layout, samples, true)
    }

    /// [`CpuField::new`]; with `widen` false the samples stay in their stored type and are
    /// converted per tap (what a field beyond [`WIDEN_MAX_BYTES`] does; the same images).
    pub fn new_with<L: CpuLayout>(layout: &L, samples: SampleData, widen: bool) -> Result<Self> {
        if samples.len() as u64 != layout.total_samples() {
            return Err(Error::param(
                "samples",
                format!(
                    "{} samples for a {} layout of {}",
                    samples.len(),
                    L::KIND,
                    layout.total_samples()
                ),
            ));
        }
        if let Some((n, w)) =
            layout.windows().iter().enumerate().find(|(_, w)| {
                w.offset + w.len() > samples.len() as u64 || w.offset > u32::MAX as u64
            })
        {
            return Err(Error::param(
                "windows",
                format!(
                    "window {n} ({w:?}) lies outside the {} samples",
                    samples.len()
                ),
            ));
        }
        Ok(CpuField {
            kind: L::KIND,
            lattice: layout.cpu_lattice().0,
            windows: layout.windows().iter().map(WindowGpu::from).collect(),
            samples: if widen { widened(samples) } else { samples },
            two: false,
        })
    }

    /// A loaded field of any parameterization, its samples moved in (not copied); a
    /// two-material field's channels interleaved.
    pub fn of_field(field: AnyField) -> Result<Self> {
        crate::with_field!(field, f => {
            let two = f.bone.is_some();
            let widen = f.samples.len() as u64 * 4 * (1 + two as u64) <= WIDEN_MAX_BYTES;
            let mut cpu = Self::new_with(&f.layout, f.samples, widen)?;
            if let Some(bone) = f.bone {
                let bone = if widen { widened(bone) } else { bone };
                let total = std::mem::replace(&mut cpu.samples, SampleData::F32(Vec::new()));
                cpu.samples = total.interleave(bone)?;
                cpu.two = true;
            }
            Ok(cpu)
        })
    }

    /// Whether it holds a bone channel.
    pub fn has_bone(&self) -> bool {
        self.two
    }

    /// Host bytes held (window table and samples, widened to f32 where they were).
    pub fn host_bytes(&self) -> u64 {
        let per = self.samples.sample_type().bytes() as u64;
        (self.windows.len() * std::mem::size_of::<WindowGpu>()) as u64
            + self.samples.len() as u64 * per
    }

    /// The WEPL (mm) images of `fans` (beam frame), `cols x rows` each, fan after fan, row 0 at
    /// the top: bit for bit `layout::render_cpu` of every fan (NaN where a tap falls outside the
    /// stored windows). Rayon over all rows of all fans.
    pub fn render(&self, fans: &[FanBeam], cols: u32, rows: u32) -> Vec<f32> {
        let (cols, rows) = (cols as usize, rows as usize);
        let mut out = vec![0.0f32; fans.len() * cols * rows];
        if cols == 0 || rows == 0 {
            return out;
        }
        let fans: Vec<Fan> = fans.iter().map(Fan::from).collect();
        let o = &mut out;
        match (&self.samples, self.two) {
            (SampleData::F32(v), false) => self.render_with(F32s(v), &fans, rows, cols, o),
            (SampleData::F16(v), false) => self.render_with(F16s(v), &fans, rows, cols, o),
            (SampleData::U16(v, scale), false) => {
                self.render_with(U16s(v, *scale), &fans, rows, cols, o)
            }
            (SampleData::F32(v), true) => {
                self.render_with(FirstOfPairs(F32s(v)), &fans, rows, cols, o)
            }
            (SampleData::F16(v), true) => {
                self.render_with(FirstOfPairs(F16s(v)), &fans, rows, cols, o)
            }
            (SampleData::U16(v, scale), true) => {
                self.render_with(FirstOfPairs(U16s(v, *scale)), &fans, rows, cols, o)
            }
        }
        out
    }

    /// The whole-density (mm) and bone (mm·g/cm³) images of `fans` in one pass, the same taps
    /// for both: interleaved, `[total, bone]` per pixel, each channel bit for bit
    /// [`CpuField::render`] of that channel. `None` for a field of one material.
    pub fn render_two(&self, fans: &[FanBeam], cols: u32, rows: u32) -> Option<Vec<f32>> {
        if !self.two {
            return None;
        }
        let (cols, rows) = (cols as usize, rows as usize);
        let mut out = vec![0.0f32; 2 * fans.len() * cols * rows];
        if cols == 0 || rows == 0 {
            return Some(out);
        }
        let fans: Vec<Fan> = fans.iter().map(Fan::from).collect();
        let o = &mut out;
        match &self.samples {
            SampleData::F32(v) => self.render_with(Pairs(F32s(v)), &fans, rows, cols, o),
            SampleData::F16(v) => self.render_with(Pairs(F16s(v)), &fans, rows, cols, o),
            SampleData::U16(v, s) => self.render_with(Pairs(U16s(v, *s)), &fans, rows, cols, o),
        }
        Some(out)
    }

    fn render_with<C: Channels<K>, const K: usize>(
        &self,
        s: C,
        fans: &[Fan],
        rows: usize,
        cols: usize,
        out: &mut [f32],
    ) {
        let w = &self.windows[..];
        let rows_of = out.par_chunks_mut(cols * K).enumerate();
        match &self.lattice {
            Lattice::TwoPlane(p) => rows_of.for_each(|(n, line)| {
                row_2pp(p, w, s, &fans[n / rows], n % rows, line);
            }),
            Lattice::Dpp(p, steps) => rows_of.for_each(|(n, line)| {
                row_dpp(p, w, steps, s, &fans[n / rows], n % rows, line);
            }),
        }
    }
}
