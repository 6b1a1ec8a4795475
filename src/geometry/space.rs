//! The projection space (DESIGN §4, thesis §4.1, §5.1.1): the poses a registration may ask for,
//! and what follows from them in the beam (light-field) frame: the source box, the field box and
//! the largest ray angles sigma_x, sigma_y. A sampler of random valid rays drives the coverage
//! tests and the eps1 estimates.
//!
//! Valid pose: `|t_i| <= pd_i`, rotation angle `<= tau`. Its rays run, in the static CT's beam
//! frame, from `R^T (S - t)` through `R^T (F - t)`, `S = (0, 0, d_si)`, `F` in the field rectangle
//! at the isocenter plane.

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geometry::Pose;

/// An axis-aligned box in the beam frame, mm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
}

impl Aabb {
    /// Its 8 corners.
    pub fn corners(&self) -> [DVec3; 8] {
        let mut out = [DVec3::ZERO; 8];
        for (n, c) in out.iter_mut().enumerate() {
            *c = DVec3::new(
                if n & 1 == 0 { self.lo[0] } else { self.hi[0] },
                if n & 2 == 0 { self.lo[1] } else { self.hi[1] },
                if n & 4 == 0 { self.lo[2] } else { self.hi[2] },
            );
        }
        out
    }
    /// Whether `p` lies inside (with a tolerance in mm).
    pub fn contains(&self, p: DVec3, tol: f64) -> bool {
        (0..3).all(|a| p[a] >= self.lo[a] - tol && p[a] <= self.hi[a] + tol)
    }
}

/// A line in the beam frame: `origin + s * dir`.
#[derive(Clone, Copy, Debug)]
pub struct Line {
    pub origin: DVec3,
    pub dir: DVec3,
}

impl Line {
    /// Crossing with the plane `z = z` (the line must not be parallel to it).
    #[inline]
    pub fn at_z(&self, z: f64) -> [f64; 2] {
        let s = (z - self.origin.z) / self.dir.z;
        [
            self.origin.x + s * self.dir.x,
            self.origin.y + s * self.dir.y,
        ]
    }
}

/// The bounded set of poses a light field must serve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProjectionSpace {
    /// Field `fd` at the isocenter plane, mm (x, y).
    pub field_mm: [f64; 2],
    /// Source-to-isocenter distance `d_si` (= SAD), mm.
    pub d_si_mm: f64,
    /// Translation bounds `pd_max`, mm, along x_b, y_b, z_b.
    pub pd_max_mm: [f64; 3],
    /// Rotation bound `tau`, degrees (rotation angle about any axis through the isocenter).
    pub tau_deg: f64,
}

/// A pose outside the space, naming the bound it violates.
#[derive(Clone, Debug, PartialEq)]
pub struct Violation(pub String);

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Largest value of `e . w` over the cap `{R^T v : angle(R) <= tau}` (all rotations of `v` by at
/// most `tau`): `|v| cos(max(angle(v, e) - tau, 0))`. Convex in `v`.
fn cap_max(v: DVec3, e: DVec3, tau: f64) -> f64 {
    let len = v.length();
    if len == 0.0 {
        return 0.0;
    }
    let ang = (v.dot(e) / len).clamp(-1.0, 1.0).acos();
    len * (ang - tau).max(0.0).cos()
}

/// Bounding box of all rotations (by at most `tau`) of all points of `b`: exact, because
/// `cap_max` is convex, so its maximum over a box is at a corner.
fn rotated_box_bounds(b: &Aabb, tau: f64) -> Aabb {
    let reach = |e: DVec3| {
        b.corners()
            .iter()
            .map(|c| cap_max(*c, e, tau))
            .fold(f64::MIN, f64::max)
    };
    Aabb {
        lo: DVec3::AXES.map(|e| -reach(-e)),
        hi: DVec3::AXES.map(reach),
    }
}

impl ProjectionSpace {
    /// The reference space (thesis §4.1.1): fd 200x200, d_si 1000, pd 20/20/20, tau 10 deg.
    pub const REFERENCE: ProjectionSpace = ProjectionSpace {
        field_mm: [200.0, 200.0],
        d_si_mm: 1000.0,
        pd_max_mm: [20.0, 20.0, 20.0],
        tau_deg: 10.0,
    };

    /// The thesis's quality-test space: the reference space with tau 20 deg.
    pub const QUALITY_TEST: ProjectionSpace = ProjectionSpace {
        field_mm: [200.0, 200.0],
        d_si_mm: 1000.0,
        pd_max_mm: [20.0, 20.0, 20.0],
        tau_deg: 20.0,
    };

    /// A built-in space by name (`reference`, `quality-test`).
    pub fn builtin(name: &str) -> Option<Self> {
        match name {
            "reference" => Some(Self::REFERENCE),
            "quality-test" => Some(Self::QUALITY_TEST),
            _ => None,
        }
    }

    /// Reads a space from a TOML file (`field_mm`, `d_si_mm`, `pd_max_mm`, `tau_deg`), or a
    /// built-in name.
    pub fn load(spec: &str) -> Result<Self> {
        if let Some(s) = Self::builtin(spec) {
            return Ok(s);
        }
        let path = std::path::Path::new(spec);
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let s: ProjectionSpace = toml::from_str(&text)
            .map_err(|e| Error::format(path, format!("projection space TOML: {e}")))?;
        s.validate()
            .map_err(|e| Error::format(path, e.to_string()))?;
        Ok(s)
    }

    /// TOML text of this space.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a projection space serializes")
    }

    /// Checks every bound is finite and sensible.
    pub fn validate(&self) -> Result<()> {
        if !self.field_mm.iter().all(|f| f.is_finite() && *f > 0.0) {
            return Err(Error::param(
                "field_mm",
                format!("{:?}: must be > 0", self.field_mm),
            ));
        }
        Error::positive("d_si_mm", self.d_si_mm, "")?;
        if !self.pd_max_mm.iter().all(|p| p.is_finite() && *p >= 0.0) {
            return Err(Error::param(
                "pd_max_mm",
                format!("{:?}: must be >= 0", self.pd_max_mm),
            ));
        }
        if !(self.tau_deg.is_finite() && (0.0..60.0).contains(&self.tau_deg)) {
            return Err(Error::param(
                "tau_deg",
                format!("{}: must be in [0, 60)", self.tau_deg),
            ));
        }
        let half = self.field_mm[0].max(self.field_mm[1]) * 0.5;
        if self.pd_max_mm[2] + half >= self.d_si_mm * 0.5 {
            return Err(Error::param(
                "d_si_mm",
                format!(
                    "{} mm: the source must stay far outside the field (half the field, {half} \
                     mm, plus pd_max z, {} mm, must stay under half of d_si)",
                    self.d_si_mm, self.pd_max_mm[2]
                ),
            ));
        }
        Ok(())
    }

    /// Whether `pose` lies inside the space; the error names the violated bound.
    pub fn check_pose(&self, pose: &Pose) -> std::result::Result<(), Violation> {
        const TOL: f64 = 1e-9;
        for (a, name) in ["tx", "ty", "tz"].iter().enumerate() {
            let t = pose.translation_mm[a];
            if !t.is_finite() || t.abs() > self.pd_max_mm[a] + TOL {
                return Err(Violation(format!(
                    "pose {pose}: |{name}| = {:.4} mm exceeds pd_max {} mm",
                    t.abs(),
                    self.pd_max_mm[a]
                )));
            }
        }
        let ang = pose.rotation_angle_deg();
        if !ang.is_finite() || ang > self.tau_deg + TOL {
            return Err(Violation(format!(
                "pose {pose}: rotation angle {ang:.4} deg exceeds tau {} deg",
                self.tau_deg
            )));
        }
        Ok(())
    }

    fn tau(&self) -> f64 {
        self.tau_deg.to_radians()
    }

    /// Bounding box of every valid source position (exact).
    pub fn source_box(&self) -> Aabb {
        let [px, py, pz] = self.pd_max_mm;
        let b = Aabb {
            lo: [-px, -py, self.d_si_mm - pz],
            hi: [px, py, self.d_si_mm + pz],
        };
        rotated_box_bounds(&b, self.tau())
    }

    /// Bounding box of every valid field rectangle (exact).
    pub fn field_box(&self) -> Aabb {
        let [px, py, pz] = self.pd_max_mm;
        let [fx, fy] = [self.field_mm[0] * 0.5, self.field_mm[1] * 0.5];
        let b = Aabb {
            lo: [-fx - px, -fy - py, -pz],
            hi: [fx + px, fy + py, pz],
        };
        rotated_box_bounds(&b, self.tau())
    }

    /// The thesis's sigma (eq. 5.1, 5.2): `tau + atan(fdm / d_si)`, `fdm` the field box's
    /// half-width, radians (x, y).
    pub fn sigma_thesis(&self) -> [f64; 2] {
        let fb = self.field_box();
        [0, 1].map(|a| self.tau() + (fb.hi[a].max(-fb.lo[a]) / self.d_si_mm).atan())
    }

    /// The largest angle (x-z and y-z projections) between a valid ray and z_b, radians, found
    /// from the definition: directions `R^T (F - S)` (translations cancel), maximised over the
    /// field's boundary and the boundary of the rotation ball, plus a margin for the sampling.
    pub fn sigma(&self) -> [f64; 2] {
        let tau = self.tau();
        let [fx, fy] = [self.field_mm[0] * 0.5, self.field_mm[1] * 0.5];
        let s = DVec3::new(0.0, 0.0, self.d_si_mm);
        let mut best = [0.0f64; 2];
        let n_edge = 24;
        let mut fields = Vec::new();
        for i in 0..=n_edge {
            let a = -1.0 + 2.0 * i as f64 / n_edge as f64;
            fields.extend([
                DVec3::new(a * fx, fy, 0.0),
                DVec3::new(a * fx, -fy, 0.0),
                DVec3::new(fx, a * fy, 0.0),
                DVec3::new(-fx, a * fy, 0.0),
            ]);
        }
        let axes = fibonacci_sphere(400);
        for f in &fields {
            let d0 = *f - s;
            let mut eval = |d: DVec3| {
                best[0] = best[0].max(d.x.abs().atan2(-d.z));
                best[1] = best[1].max(d.y.abs().atan2(-d.z));
            };
            eval(d0);
            if tau > 0.0 {
                for ax in &axes {
                    eval(glam::DQuat::from_axis_angle(*ax, tau) * d0);
                }
            }
        }
        // Margin: the axis sampling leaves gaps of ~ sqrt(4 pi / 400) rad on the sphere of axes,
        // moving a direction by at most that times sin(tau).
        let margin = (4.0 * std::f64::consts::PI / 400.0).sqrt() * tau.sin() + 1e-6;
        best.map(|b| b + margin)
    }

    /// A random valid ray: pose uniform inside the bounds (rotation vector uniform in the ball of
    /// radius tau), field point uniform in the field. Returns the pose, the point `F` and the
    /// beam-frame line of the static CT.
    pub fn sample_ray(&self, rng: &mut SplitMix) -> (Pose, [f64; 2], Line) {
        let pose = self.sample_pose(rng);
        let f = [
            rng.range(-0.5, 0.5) * self.field_mm[0],
            rng.range(-0.5, 0.5) * self.field_mm[1],
        ];
        (pose, f, self.ray(&pose, f))
    }

    /// A random valid pose.
    pub fn sample_pose(&self, rng: &mut SplitMix) -> Pose {
        let axis = loop {
            let v = DVec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            );
            let l = v.length();
            if l > 1e-3 && l <= 1.0 {
                break v / l;
            }
        };
        let angle = self.tau() * rng.next_f64().cbrt();
        let q = glam::DQuat::from_axis_angle(axis, angle);
        // Back to the Rz Ry Rx angles of a Pose.
        let (z, y, x) = q.to_euler(glam::EulerRot::ZYX);
        let t = [0, 1, 2].map(|a| rng.range(-1.0, 1.0) * self.pd_max_mm[a]);
        Pose::new([x.to_degrees(), y.to_degrees(), z.to_degrees()], t)
    }

    /// The beam-frame line of field point `f` (mm at the isocenter plane) at `pose`.
    pub fn ray(&self, pose: &Pose, f: [f64; 2]) -> Line {
        let rt = pose.rotation().transpose();
        let t = pose.translation();
        let src = rt * (DVec3::new(0.0, 0.0, self.d_si_mm) - t);
        let fp = rt * (DVec3::new(f[0], f[1], 0.0) - t);
        Line {
            origin: src,
            dir: fp - src,
        }
    }

    /// A multi-line description: inputs and everything derived.
    pub fn describe(&self) -> String {
        let sb = self.source_box();
        let fb = self.field_box();
        let sig = self.sigma();
        let th = self.sigma_thesis();
        let fmt_box = |b: &Aabb| {
            format!(
                "x [{:.2}, {:.2}]  y [{:.2}, {:.2}]  z [{:.2}, {:.2}] mm",
                b.lo[0], b.hi[0], b.lo[1], b.hi[1], b.lo[2], b.hi[2]
            )
        };
        format!(
            "projection space (beam frame, mm and degrees)\n  field fd: {} x {} mm at the isocenter\n  \
             d_si: {} mm\n  pd_max: {:?} mm\n  tau: {} deg\nderived\n  source box: {}\n  field box:  {}\n  \
             sigma_x: {:.3} deg (from the definition)  thesis eq. 5.1: {:.3} deg\n  \
             sigma_y: {:.3} deg (from the definition)  thesis eq. 5.2: {:.3} deg",
            self.field_mm[0],
            self.field_mm[1],
            self.d_si_mm,
            self.pd_max_mm,
            self.tau_deg,
            fmt_box(&sb),
            fmt_box(&fb),
            sig[0].to_degrees(),
            th[0].to_degrees(),
            sig[1].to_degrees(),
            th[1].to_degrees()
        )
    }
}

fn fibonacci_sphere(n: usize) -> Vec<DVec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - y * y).sqrt();
            let th = golden * i as f64;
            DVec3::new(r * th.cos(), y, r * th.sin())
        })
        .collect()
}

/// A small deterministic generator (SplitMix64) so that samples are reproducible.
#[derive(Clone, Debug)]
pub struct SplitMix(pub u64);

impl SplitMix {
    /// Uniform in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boxes_contain_every_sampled_ray_end() {
        let sp = ProjectionSpace::REFERENCE;
        let (sb, fb) = (sp.source_box(), sp.field_box());
        let sig = sp.sigma();
        let mut rng = SplitMix(1);
        let mut seen = [0.0f64; 2];
        for _ in 0..200_000 {
            let (pose, _, line) = sp.sample_ray(&mut rng);
            assert!(sp.check_pose(&pose).is_ok(), "{pose}");
            assert!(sb.contains(line.origin, 1e-9), "{:?}", line.origin);
            assert!(fb.contains(line.origin + line.dir, 1e-9));
            let d = line.dir;
            seen[0] = seen[0].max(d.x.abs().atan2(-d.z));
            seen[1] = seen[1].max(d.y.abs().atan2(-d.z));
        }
        assert!(seen[0] <= sig[0] && seen[1] <= sig[1], "{seen:?} > {sig:?}");
        // Random poses rarely reach the extremes; the bound must still be near what they reach.
        assert!(sig[0] - seen[0] < 3f64.to_radians(), "{seen:?} {sig:?}");
        let th = sp.sigma_thesis()[0].to_degrees();
        assert!((th - 17.0).abs() < 1.5, "thesis sigma {th}");
    }

    #[test]
    fn source_box_is_tight() {
        let sp = ProjectionSpace::REFERENCE;
        let sb = sp.source_box();
        // x extent: d_si sin(tau) plus the translation, rotated.
        assert!(
            sb.hi[0] > 1000.0 * 10f64.to_radians().sin() && sb.hi[0] < 200.0,
            "{sb:?}"
        );
        assert!(
            (sb.hi[2] - (1000.0f64 + 20.0).hypot(28.28)).abs() < 1.0,
            "{sb:?}"
        );
    }

    #[test]
    fn poses_are_checked_and_named() {
        let sp = ProjectionSpace::REFERENCE;
        assert!(sp
            .check_pose(&Pose::new([10.0, 0.0, 0.0], [20.0, -20.0, 20.0]))
            .is_ok());
        let e = sp
            .check_pose(&Pose::new([0.0; 3], [0.0, 20.5, 0.0]))
            .unwrap_err();
        assert!(e.0.contains("ty") && e.0.contains("pd_max"), "{e}");
        let e = sp
            .check_pose(&Pose::new([8.0, 8.0, 0.0], [0.0; 3]))
            .unwrap_err();
        assert!(e.0.contains("tau"), "{e}");
    }

    #[test]
    fn toml_round_trip_and_bad_input() {
        let sp = ProjectionSpace::QUALITY_TEST;
        let back: ProjectionSpace = toml::from_str(&sp.to_toml()).unwrap();
        assert_eq!(back, sp);
        let bad = ProjectionSpace { d_si_mm: 0.0, ..sp };
        assert!(bad.validate().is_err());
        assert!(toml::from_str::<ProjectionSpace>("field_mm = [1, 2]\nfoo = 3").is_err());
    }
}
