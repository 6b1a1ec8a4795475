//! The 2PP's native CPU row kernel (the CPU renderer's part of this layout): a row's pixels
//! by the twin's operations in segments of [`SEG`] pixels, the loads of each (st cell, uv
//! cell) gathered before the arithmetic (`crate::lightfield::cpu_render`'s notes).

use bytemuck::Zeroable;
use glam::Vec4;

use super::{Slab2ppLayout, SlabParams};
use crate::lightfield::cpu_render::{
    first_sample, floor_f32, with_reader, Channels, CpuLattice, CpuLayout, Reader, RowKernel, SEG,
};
use crate::lightfield::layout::{blend4, Fan, Layout, WindowGpu};

/// The 2PP's kernel: its lattice uniform.
struct Rows2pp(SlabParams);

impl RowKernel for Rows2pp {
    fn row(&self, windows: &[WindowGpu], s: Reader<'_>, fan: &Fan, y: usize, out: &mut [f32]) {
        with_reader!(s, s => row_2pp(&self.0, windows, s, fan, y, out))
    }
}

impl CpuLayout for Slab2ppLayout {
    fn cpu_lattice(&self) -> CpuLattice {
        CpuLattice(Box::new(Rows2pp(self.params())))
    }
}

/// The slot of a 2PP pixel that renders NaN (off the st lattice, or a footprint leaves its
/// window); any other slot is the entry of the segment's cells it takes its 16 samples from.
const OUTSIDE: u8 = u8::MAX;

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
