//! The exact renderer: f64 Siddon/Jacobs traversal of piecewise-constant voxels, rayon-parallel.
//!
//! Each voxel is a constant-density cell `[i - 0.5, i + 0.5]`; a pixel is the sum of the chord
//! length through each cell times its water-equivalent density, over the whole line clipped to the
//! volume box (DESIGN §1). Plane crossings are computed from the plane index (never accumulated),
//! so long rays do not drift.

use glam::DMat4;
use rayon::prelude::*;

use super::{clip_to_box, density_of, voxel_ray, VoxelRay};
use crate::geometry::RayFanCt;
use crate::volume::Volume;

/// Exact renderer of one volume: holds the densities and the voxel transform across poses.
#[derive(Clone)]
pub struct ExactRenderer {
    dims: [usize; 3],
    /// Shared by the renderer's clones (one per view of a registration).
    density: std::sync::Arc<[f32]>,
    voxel_from_world: DMat4,
}

impl ExactRenderer {
    /// Prepares a volume (densities computed once).
    pub fn new(vol: &Volume) -> Self {
        ExactRenderer {
            dims: vol.dims,
            density: density_of(vol).into(),
            voxel_from_world: vol.voxel_from_world(),
        }
    }

    /// The renderer of `part` of the volume's density (its water or bone part).
    pub fn of_part(vol: &Volume, part: super::DensityPart) -> Self {
        ExactRenderer {
            dims: vol.dims,
            density: super::density_part(vol, part).into(),
            voxel_from_world: vol.voxel_from_world(),
        }
    }

    /// Water-equivalent path length (mm) of every pixel of `fan`, row-major. Rayon over rows;
    /// each thread reuses one set of plane buffers for all its rays (no allocation per ray).
    pub fn render(&self, fan: &RayFanCt) -> Vec<f32> {
        let cols = fan.cols as usize;
        let mut out = vec![0.0f32; fan.len()];
        out.par_chunks_mut(cols).enumerate().for_each_init(
            Planes::default,
            |planes, (row, line)| {
                for (col, px) in line.iter_mut().enumerate() {
                    let ray = voxel_ray(&self.voxel_from_world, fan, row as u32, col as u32);
                    *px = siddon_with(&self.density, self.dims, &ray, planes) as f32;
                }
            },
        );
        out
    }

    /// Water-equivalent path length (mm) along one voxel-space line.
    pub fn integrate(&self, ray: &VoxelRay) -> f64 {
        siddon(&self.density, self.dims, ray)
    }
}

/// Per axis, the line parameters at which a ray crosses the cell planes it meets, in the order
/// it meets them (reused between rays).
#[derive(Default)]
pub struct Planes([Vec<f64>; 3]);

/// Siddon traversal: sum of `chord (t units) * density` over the cells the line crosses, in mm.
pub fn siddon(density: &[f32], dims: [usize; 3], ray: &VoxelRay) -> f64 {
    siddon_with(density, dims, ray, &mut Planes::default())
}

/// [`siddon`] with caller-owned plane buffers. Each axis's plane crossings are computed first,
/// every one from its plane index (`(i ± 0.5 - o) / d`, never accumulated), independently of
/// each other so that the divisions overlap; the walk then merges the three sequences. The
/// same values in the same order as a walk that divides as it goes: the same sum, bit for bit.
pub fn siddon_with(density: &[f32], dims: [usize; 3], ray: &VoxelRay, planes: &mut Planes) -> f64 {
    let Some((t_enter, t_exit)) = clip_to_box(ray.origin, ray.dir, dims) else {
        return 0.0;
    };
    let o = ray.origin;
    let d = ray.dir;
    let p = o + d * t_enter;
    let mut idx = [0i64; 3];
    for a in 0..3 {
        let n = dims[a] as i64;
        // Entry index: the cell the line occupies just after t_enter.
        let i = if d[a] < 0.0 {
            (p[a] + 0.5).ceil() as i64 - 1
        } else {
            (p[a] + 0.5).floor() as i64
        };
        idx[a] = i.clamp(0, n - 1);
        // The planes this axis crosses while its index stays in the volume, up to the first at
        // or beyond the exit (past that one the walk has ended): first those up to the cell of
        // the exit point as estimated (one division per plane, a loop without a break that the
        // compiler vectorises), then, one by one, any the estimate fell short of.
        let list = &mut planes.0[a];
        list.clear();
        if d[a] == 0.0 {
            continue;
        }
        let (oa, da) = (o[a], d[a]);
        let exit_cell = (oa + da * t_exit + 0.5).floor();
        if da > 0.0 {
            let last = (exit_cell as i64).clamp(idx[a], n - 1);
            list.extend((idx[a]..=last).map(|i| (i as f64 + 0.5 - oa) / da));
            let mut i = last + 1;
            while list.last().is_some_and(|&t| t < t_exit) && i < n {
                list.push((i as f64 + 0.5 - oa) / da);
                i += 1;
            }
        } else {
            let last = (exit_cell as i64).clamp(0, idx[a]);
            list.extend((last..=idx[a]).rev().map(|i| (i as f64 - 0.5 - oa) / da));
            let mut i = last - 1;
            while list.last().is_some_and(|&t| t < t_exit) && i >= 0 {
                list.push((i as f64 - 0.5 - oa) / da);
                i -= 1;
            }
        }
        // Entries past the first at or beyond the exit are never reached.
    }
    let [nx, ny, _] = dims;
    let stride = [
        if d[0] < 0.0 { -1 } else { 1 },
        (nx as isize) * if d[1] < 0.0 { -1 } else { 1 },
        (nx * ny) as isize * if d[2] < 0.0 { -1 } else { 1 },
    ];
    let next = |list: &[f64]| list.first().copied().unwrap_or(f64::INFINITY);
    let [px, py, pz] = &planes.0;
    let (mut kx, mut ky, mut kz) = (0, 0, 0);
    // The next crossing of each axis, in registers (infinite for an axis the line is parallel to).
    let (mut tx, mut ty, mut tz) = (next(px), next(py), next(pz));
    let mut lin = (idx[0] as usize + nx * (idx[1] as usize + ny * idx[2] as usize)) as isize;
    let mut t = t_enter;
    let mut acc = 0.0f64;
    loop {
        let (t_plane, a) = if tx <= ty && tx <= tz {
            (tx, 0)
        } else if ty <= tz {
            (ty, 1)
        } else {
            (tz, 2)
        };
        // `max(t)` guards against a rounding-misplaced entry index (a zero-length first segment).
        let t_end = t_plane.min(t_exit).max(t);
        let v = density[lin as usize];
        acc += (t_end - t) * v as f64;
        t = t_end;
        if t >= t_exit {
            break;
        }
        // Step to the next cell along `a`; a list run out is the index leaving the volume.
        match a {
            0 => {
                kx += 1;
                let Some(&tn) = px.get(kx) else { break };
                tx = tn;
            }
            1 => {
                ky += 1;
                let Some(&tn) = py.get(ky) else { break };
                ty = tn;
            }
            _ => {
                kz += 1;
                let Some(&tn) = pz.get(kz) else { break };
                tz = tn;
            }
        }
        lin += stride[a];
    }
    acc * ray.mm_per_t
}
