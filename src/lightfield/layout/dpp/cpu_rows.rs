//! The DPP's native CPU row kernel (the CPU renderer's part of this layout): a row's pixels
//! by the twin's operations in segments of [`SEG`] pixels, each step a loop over the segment
//! (`crate::lightfield::cpu_render`'s notes).

use glam::{Vec2, Vec3};

use super::{dpp_coords_of_angles, dpp_dir_angles, dpp_steps, DppLayout, DppParams};
use crate::lightfield::cpu_render::{
    first_sample, floor2, with_reader, Channels, CpuLattice, CpuLayout, Reader, RowKernel, SEG,
};
use crate::lightfield::layout::{blend4, mix, Fan, Layout, WindowGpu};

/// The DPP's kernel: the lattice uniform and `dpp_steps` of every direction (window order).
struct RowsDpp(DppParams, Vec<Vec2>);

impl RowKernel for RowsDpp {
    fn row(&self, windows: &[WindowGpu], s: Reader<'_>, fan: &Fan, y: usize, out: &mut [f32]) {
        with_reader!(s, s => row_dpp(&self.0, windows, &self.1, s, fan, y, out))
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
        CpuLattice(Box::new(RowsDpp(p, steps)))
    }
}

/// Row `y` of a fan through a DPP field (`DppLayout::render_ray` per pixel), a segment of
/// [`SEG`] pixels at a time; `steps` holds `dpp_steps` of every direction, in window order.
/// Each pass is a loop over the segment's pixels, the twin's operations pixel by pixel: the
/// rays, their unit directions and plane points (a loop the compiler vectorises); the
/// directions' angles (the twin's [`atan2_f32`](super::atan2_f32), f32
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
