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
pub struct ExactRenderer {
    dims: [usize; 3],
    density: Vec<f32>,
    voxel_from_world: DMat4,
}

impl ExactRenderer {
    /// Prepares a volume (densities computed once).
    pub fn new(vol: &Volume) -> Self {
        ExactRenderer {
            dims: vol.dims,
            density: density_of(vol),
            voxel_from_world: vol.voxel_from_world(),
        }
    }

    /// Water-equivalent path length (mm) of every pixel of `fan`, row-major.
    pub fn render(&self, fan: &RayFanCt) -> Vec<f32> {
        let cols = fan.cols as usize;
        let mut out = vec![0.0f32; fan.len()];
        out.par_chunks_mut(cols)
            .enumerate()
            .for_each(|(row, line)| {
                for (col, px) in line.iter_mut().enumerate() {
                    let ray = voxel_ray(&self.voxel_from_world, fan, row as u32, col as u32);
                    *px = self.integrate(&ray) as f32;
                }
            });
        out
    }

    /// Water-equivalent path length (mm) along one voxel-space line.
    pub fn integrate(&self, ray: &VoxelRay) -> f64 {
        siddon(&self.density, self.dims, ray)
    }
}

/// Siddon traversal: sum of `chord (t units) * density` over the cells the line crosses, in mm.
pub fn siddon(density: &[f32], dims: [usize; 3], ray: &VoxelRay) -> f64 {
    let Some((t_enter, t_exit)) = clip_to_box(ray.origin, ray.dir, dims) else {
        return 0.0;
    };
    let o = ray.origin;
    let d = ray.dir;
    let p = o + d * t_enter;
    let mut idx = [0i64; 3];
    let mut step = [0i64; 3];
    let mut t_next = [f64::INFINITY; 3];
    for a in 0..3 {
        let n = dims[a] as i64;
        // Entry index: the cell the line occupies just after t_enter.
        let i = if d[a] > 0.0 {
            (p[a] + 0.5).floor() as i64
        } else if d[a] < 0.0 {
            (p[a] + 0.5).ceil() as i64 - 1
        } else {
            (p[a] + 0.5).floor() as i64
        };
        idx[a] = i.clamp(0, n - 1);
        if d[a] > 0.0 {
            step[a] = 1;
            t_next[a] = (idx[a] as f64 + 0.5 - o[a]) / d[a];
        } else if d[a] < 0.0 {
            step[a] = -1;
            t_next[a] = (idx[a] as f64 - 0.5 - o[a]) / d[a];
        }
    }
    let [nx, ny, _] = dims;
    let mut t = t_enter;
    let mut acc = 0.0f64;
    loop {
        let a = if t_next[0] <= t_next[1] && t_next[0] <= t_next[2] {
            0
        } else if t_next[1] <= t_next[2] {
            1
        } else {
            2
        };
        // `max(t)` guards against a rounding-misplaced entry index (a zero-length first segment).
        let t_end = t_next[a].min(t_exit).max(t);
        let v = density[idx[0] as usize + nx * (idx[1] as usize + ny * idx[2] as usize)];
        acc += (t_end - t) * v as f64;
        t = t_end;
        if t >= t_exit {
            break;
        }
        idx[a] += step[a];
        if idx[a] < 0 || idx[a] >= dims[a] as i64 {
            break;
        }
        t_next[a] = if step[a] > 0 {
            (idx[a] as f64 + 0.5 - o[a]) / d[a]
        } else {
            (idx[a] as f64 - 0.5 - o[a]) / d[a]
        };
    }
    acc * ray.mm_per_t
}
