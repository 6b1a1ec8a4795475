//! A built-in ellipsoid phantom (a crude thorax: body, lungs, spine, heart, ribs-like shells and an
//! optional metal marker) with exact analytic line integrals, RTK-test style. It lets `lfdrr demo`
//! and the tests run with no CT on disk, and gives the renderers a truth that is not a renderer.

use glam::{DMat3, DVec3};
use rayon::prelude::*;

use super::Volume;
use crate::error::Result;

/// An ellipsoid adding `density` (water-equivalent, 1 = water) inside it. Axes are LPS-aligned.
#[derive(Clone, Copy, Debug)]
pub struct Ellipsoid {
    /// Centre, LPS mm (relative to the phantom's centre).
    pub center_mm: DVec3,
    /// Semi-axes along x, y, z, mm.
    pub semi_axes_mm: DVec3,
    /// Added water-equivalent density (negative to carve).
    pub density: f64,
}

impl Ellipsoid {
    fn contains(&self, p: DVec3) -> bool {
        let q = (p - self.center_mm) / self.semi_axes_mm;
        q.length_squared() <= 1.0
    }

    /// Chord length (mm) of the infinite line `origin + s * dir` (any `dir`, not only unit).
    pub fn chord_mm(&self, origin: DVec3, dir: DVec3) -> f64 {
        let o = (origin - self.center_mm) / self.semi_axes_mm;
        let d = dir / self.semi_axes_mm;
        let a = d.length_squared();
        if a == 0.0 {
            return 0.0;
        }
        let b = o.dot(d);
        let c = o.length_squared() - 1.0;
        let disc = b * b - a * c;
        if disc <= 0.0 {
            return 0.0;
        }
        // Parameter span 2 sqrt(disc)/a, times |dir| for mm.
        2.0 * disc.sqrt() / a * dir.length()
    }
}

/// A sum of ellipsoids over air.
#[derive(Clone, Debug)]
pub struct Phantom {
    pub ellipsoids: Vec<Ellipsoid>,
}

impl Phantom {
    /// A thorax-like phantom about 300 x 200 x 240 mm (LPS x, y, z semi-axes 150, 100, 120).
    pub fn thorax() -> Self {
        let e = |c: [f64; 3], s: [f64; 3], density: f64| Ellipsoid {
            center_mm: DVec3::from_array(c),
            semi_axes_mm: DVec3::from_array(s),
            density,
        };
        Phantom {
            ellipsoids: vec![
                e([0.0, 0.0, 0.0], [150.0, 100.0, 120.0], 1.0), // body (water)
                e([-60.0, -5.0, 10.0], [50.0, 65.0, 90.0], -0.75), // right lung (patient right = -x)
                e([60.0, -5.0, 10.0], [50.0, 65.0, 90.0], -0.75),  // left lung
                e([15.0, -40.0, -20.0], [40.0, 35.0, 45.0], 0.05), // heart (soft tissue)
                e([0.0, 70.0, 0.0], [18.0, 18.0, 115.0], 0.8),     // spine (bone)
                e([0.0, 70.0, 0.0], [8.0, 8.0, 110.0], -0.6),      // spinal canal
                e([0.0, -95.0, 30.0], [12.0, 5.0, 70.0], 0.9),     // sternum
                e([40.0, 20.0, 60.0], [4.0, 4.0, 4.0], 1.5),       // calcification (superior, left)
            ],
        }
    }

    /// Adds a small metal sphere (HU ~ 3000+) at `center_mm`.
    pub fn with_metal(mut self, center_mm: DVec3, radius_mm: f64) -> Self {
        self.ellipsoids.push(Ellipsoid {
            center_mm,
            semi_axes_mm: DVec3::splat(radius_mm),
            density: 3.5,
        });
        self
    }

    /// Water-equivalent density at `p` (mm, phantom frame), clamped at 0 like the CT model.
    pub fn density_at(&self, p: DVec3) -> f64 {
        self.ellipsoids
            .iter()
            .filter(|e| e.contains(p))
            .map(|e| e.density)
            .sum::<f64>()
            .max(0.0)
    }

    /// Exact water-equivalent path length (mm) along the infinite line `origin + s dir`
    /// (phantom frame). Exact while the summed density never goes below 0, as in `thorax()`.
    pub fn line_integral_mm(&self, origin: DVec3, dir: DVec3) -> f64 {
        self.ellipsoids
            .iter()
            .map(|e| e.density * e.chord_mm(origin, dir))
            .sum()
    }

    /// Voxelizes onto an axis-aligned LPS grid centred at the origin, each voxel the mean of
    /// `ss^3` sub-samples (so partial-volume voxels sit between the two densities).
    pub fn voxelize(&self, dims: [usize; 3], spacing_mm: [f64; 3], ss: usize) -> Result<Volume> {
        let ss = ss.max(1);
        let sp = DVec3::from_array(spacing_mm);
        let origin = -DVec3::from_array(dims.map(|d| (d as f64 - 1.0) * 0.5)) * sp;
        let slice = dims[0] * dims[1];
        let mut hu = vec![0.0f32; slice * dims[2]];
        hu.par_chunks_mut(dims[0])
            .enumerate()
            .for_each(|(row, line)| {
                let j = row % dims[1];
                let k = row / dims[1];
                for (i, v) in line.iter_mut().enumerate() {
                    let mut acc = 0.0;
                    for a in 0..ss {
                        for b in 0..ss {
                            for c in 0..ss {
                                let f = |n: usize| (n as f64 + 0.5) / ss as f64 - 0.5;
                                let idx =
                                    DVec3::new(i as f64 + f(a), j as f64 + f(b), k as f64 + f(c));
                                acc += self.density_at(origin + idx * sp);
                            }
                        }
                    }
                    let density = acc / (ss * ss * ss) as f64;
                    *v = ((density - 1.0) * 1000.0) as f32;
                }
            });
        Volume::new(dims, spacing_mm, origin, DMat3::IDENTITY, hu, None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chord_of_sphere() {
        let s = Ellipsoid {
            center_mm: DVec3::ZERO,
            semi_axes_mm: DVec3::splat(10.0),
            density: 1.0,
        };
        assert!((s.chord_mm(DVec3::new(-50.0, 0.0, 0.0), DVec3::X) - 20.0).abs() < 1e-12);
        // Offset 6 from the centre: chord 2*8.
        let c = s.chord_mm(DVec3::new(-50.0, 6.0, 0.0), DVec3::new(3.0, 0.0, 0.0));
        assert!((c - 16.0).abs() < 1e-12, "{c}");
        assert_eq!(s.chord_mm(DVec3::new(-50.0, 11.0, 0.0), DVec3::X), 0.0);
    }

    #[test]
    fn thorax_density_never_negative_inside() {
        let p = Phantom::thorax();
        for e in &p.ellipsoids {
            let sum: f64 = p
                .ellipsoids
                .iter()
                .filter(|o| o.contains(e.center_mm))
                .map(|o| o.density)
                .sum();
            assert!(sum >= 0.0);
        }
    }
}
