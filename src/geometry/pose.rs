//! Patient pose: a rigid motion about the isocenter in the beam frame, `x' = R x + t`,
//! `R = Rz(rz) Ry(ry) Rx(rx)` (degrees about `x_b`, `y_b`, `z_b`), `t` in mm.

use std::str::FromStr;

use glam::{DMat3, DMat4, DVec3};

use crate::error::{Error, Result};

/// A rigid patient motion in the beam frame (CLI spelling `rx,ry,rz,tx,ty,tz`, degrees and mm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotations about `x_b`, `y_b`, `z_b`, degrees (applied x first, then y, then z).
    pub rotation_deg: [f64; 3],
    /// Translation in the beam frame, mm.
    pub translation_mm: [f64; 3],
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}

impl Pose {
    /// No motion.
    pub const IDENTITY: Pose = Pose {
        rotation_deg: [0.0; 3],
        translation_mm: [0.0; 3],
    };

    /// `[rx, ry, rz, tx, ty, tz]` (deg, mm), as `--pose` writes it.
    pub fn to_array(&self) -> [f64; 6] {
        let (r, t) = (self.rotation_deg, self.translation_mm);
        [r[0], r[1], r[2], t[0], t[1], t[2]]
    }

    /// The pose of `[rx, ry, rz, tx, ty, tz]` (deg, mm): the inverse of [`Pose::to_array`].
    pub fn from_array(p: [f64; 6]) -> Self {
        Pose::new([p[0], p[1], p[2]], [p[3], p[4], p[5]])
    }

    /// A pose from rotations (deg) and a translation (mm).
    pub fn new(rotation_deg: [f64; 3], translation_mm: [f64; 3]) -> Self {
        Pose {
            rotation_deg,
            translation_mm,
        }
    }

    /// `R = Rz Ry Rx`.
    pub fn rotation(&self) -> DMat3 {
        let [rx, ry, rz] = self.rotation_deg.map(f64::to_radians);
        DMat3::from_rotation_z(rz) * DMat3::from_rotation_y(ry) * DMat3::from_rotation_x(rx)
    }

    /// `t` as a vector.
    pub fn translation(&self) -> DVec3 {
        DVec3::from_array(self.translation_mm)
    }

    /// The motion as a matrix: beam-frame point of the static patient -> where it moved to.
    pub fn beam_from_moved(&self) -> DMat4 {
        DMat4::from_mat3_translation(self.rotation(), self.translation())
    }

    /// The pose of a rigid motion matrix (inverse of [`Pose::beam_from_moved`]): the angles of
    /// `R = Rz Ry Rx` (ry in [-90, 90] degrees) and the translation.
    pub fn from_beam_from_moved(m: &DMat4) -> Self {
        let (x, y, z) = (m.x_axis, m.y_axis, m.z_axis);
        // Column 0 of Rz(c) Ry(b) Rx(a) is (cb cc, cb sc, -sb); row 2 is (-sb, cb sa, cb ca).
        let ry = (-x.z).clamp(-1.0, 1.0).asin();
        let rx = y.z.atan2(z.z);
        let rz = x.y.atan2(x.x);
        Pose::new(
            [rx.to_degrees(), ry.to_degrees(), rz.to_degrees()],
            m.w_axis.truncate().to_array(),
        )
    }

    /// Mean target registration error (mm) of `self` against `truth` over `points` (beam
    /// frame, mm): the mean distance between where each motion takes each point.
    pub fn mtre_mm(&self, truth: &Pose, points: &[DVec3]) -> f64 {
        let (a, b) = (self.beam_from_moved(), truth.beam_from_moved());
        points
            .iter()
            .map(|p| (a.transform_point3(*p) - b.transform_point3(*p)).length())
            .sum::<f64>()
            / points.len().max(1) as f64
    }

    /// Mean projection distance (mm) of `self` against `truth` over `points` (beam frame, mm)
    /// for a source at `source_mm` (beam frame; `(0, 0, SAD)`): the mean distance of where
    /// this motion takes each point from the line through the source and where `truth` takes
    /// it. The in-plane part of the error, what one view determines (the error along the
    /// projection lines, depth for one view, does not count).
    pub fn mpd_mm(&self, truth: &Pose, points: &[DVec3], source_mm: DVec3) -> f64 {
        let (a, b) = (self.beam_from_moved(), truth.beam_from_moved());
        points
            .iter()
            .map(|p| {
                let (got, want) = (a.transform_point3(*p), b.transform_point3(*p));
                let dir = (want - source_mm).normalize();
                let off = got - source_mm;
                (off - dir * off.dot(dir)).length()
            })
            .sum::<f64>()
            / points.len().max(1) as f64
    }

    /// The angle (degrees, about whichever axis) of the rotation that takes `other`'s rotation
    /// to this pose's: a registration's rotation error against the truth.
    pub fn rotation_error_deg(&self, other: &Pose) -> f64 {
        angle_deg(self.rotation() * other.rotation().transpose())
    }

    /// Rotation angle of `R` (degrees, about whichever axis), what the projection space bounds.
    pub fn rotation_angle_deg(&self) -> f64 {
        angle_deg(self.rotation())
    }

    /// The pose that, at geometry `to`, moves the patient as `self` does at geometry `from`:
    /// both render the same rays through the CT (`M(p_to) = M(p_from) beam_from_ct_from
    /// ct_from_beam_to`), as Euler angles (x, then y, then z).
    pub fn in_other_frame(
        &self,
        from: &crate::geometry::BeamGeometry,
        to: &crate::geometry::BeamGeometry,
    ) -> Pose {
        let m = self.beam_from_moved() * from.ct_from_beam().inverse() * to.ct_from_beam();
        let r = DMat3::from_mat4(m);
        let (z, y, x) = glam::DQuat::from_mat3(&r).to_euler(glam::EulerRot::ZYX);
        Pose::new(
            [x.to_degrees(), y.to_degrees(), z.to_degrees()],
            m.w_axis.truncate().to_array(),
        )
    }

    /// Checks every component is finite.
    pub fn validate(&self) -> Result<()> {
        if self
            .rotation_deg
            .iter()
            .chain(&self.translation_mm)
            .all(|v| v.is_finite())
        {
            Ok(())
        } else {
            Err(Error::param(
                "pose",
                format!("{self}: every component must be finite"),
            ))
        }
    }

    /// Reads a pose file: one `rx,ry,rz,tx,ty,tz` per line (commas or whitespace); `#` comments
    /// and blank lines are skipped. Errors name the line.
    pub fn parse_list(text: &str, origin: &str) -> Result<Vec<Pose>> {
        let mut out = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let pose = line
                .parse::<Pose>()
                .map_err(|e| Error::param("poses", format!("{origin} line {}: {e}", n + 1)))?;
            out.push(pose);
        }
        if out.is_empty() {
            return Err(Error::param("poses", format!("{origin}: no pose in file")));
        }
        Ok(out)
    }
}

impl std::fmt::Display for Pose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [rx, ry, rz] = self.rotation_deg;
        let [tx, ty, tz] = self.translation_mm;
        write!(f, "{rx},{ry},{rz},{tx},{ty},{tz}")
    }
}

/// The angle (degrees) of a rotation matrix, from its trace.
fn angle_deg(r: DMat3) -> f64 {
    let c = ((r.x_axis.x + r.y_axis.y + r.z_axis.z - 1.0) * 0.5).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

impl FromStr for Pose {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        let parts: Vec<&str> = s
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|p| !p.is_empty())
            .collect();
        if parts.len() != 6 {
            return Err(format!(
                "`{s}`: a pose is 6 numbers rx,ry,rz,tx,ty,tz (degrees, mm), got {}",
                parts.len()
            ));
        }
        let mut v = [0.0; 6];
        for (slot, p) in v.iter_mut().zip(&parts) {
            *slot = p
                .parse::<f64>()
                .map_err(|_| format!("`{s}`: `{p}` is not a number"))?;
            if !slot.is_finite() {
                return Err(format!("`{s}`: `{p}` is not finite"));
            }
        }
        Ok(Pose::new([v[0], v[1], v[2]], [v[3], v[4], v[5]]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composition_order_is_rz_ry_rx() {
        let p = Pose::new([90.0, 90.0, 0.0], [0.0; 3]);
        // Rx(90) takes y to z; then Ry(90) takes z to x.
        let v = p.rotation() * DVec3::Y;
        assert!((v - DVec3::X).length() < 1e-12, "{v}");
        let q = Pose::new([0.0, 0.0, 90.0], [0.0; 3]);
        assert!((q.rotation() * DVec3::X - DVec3::Y).length() < 1e-12);
    }

    #[test]
    fn motion_applies_rotation_then_translation() {
        let p = Pose::new([0.0, 0.0, 90.0], [1.0, 2.0, 3.0]);
        let moved = p.beam_from_moved().transform_point3(DVec3::X);
        assert!((moved - DVec3::new(1.0, 3.0, 3.0)).length() < 1e-12);
    }

    #[test]
    fn matrix_round_trips_to_the_pose() {
        for p in [
            Pose::new([3.0, -4.0, 5.0], [1.0, -2.0, 3.0]),
            Pose::new([-60.0, 80.0, 170.0], [0.0; 3]),
            Pose::IDENTITY,
        ] {
            let q = Pose::from_beam_from_moved(&p.beam_from_moved());
            for i in 0..3 {
                assert!(
                    (q.rotation_deg[i] - p.rotation_deg[i]).abs() < 1e-9,
                    "{p} -> {q}"
                );
                assert!((q.translation_mm[i] - p.translation_mm[i]).abs() < 1e-12);
            }
        }
        let p = Pose::new([1.0, 0.0, 0.0], [2.0, 0.0, 0.0]);
        let pts = [DVec3::ZERO];
        assert!((p.mtre_mm(&Pose::IDENTITY, &pts) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn angle_of_combined_rotation() {
        assert!((Pose::new([10.0, 0.0, 0.0], [0.0; 3]).rotation_angle_deg() - 10.0).abs() < 1e-9);
        let a = Pose::new([5.0, 5.0, 0.0], [0.0; 3]).rotation_angle_deg();
        assert!(a > 7.0 && a < 7.1, "{a}");
    }

    #[test]
    fn parse() {
        let p: Pose = "1,2,3,4,5,6".parse().unwrap();
        assert_eq!(p.rotation_deg, [1.0, 2.0, 3.0]);
        assert_eq!(p.translation_mm, [4.0, 5.0, 6.0]);
        assert!("1,2,3".parse::<Pose>().is_err());
        assert!("1,2,3,4,5,x".parse::<Pose>().is_err());
        assert!("1,2,3,4,5,NaN".parse::<Pose>().is_err());
        let list = Pose::parse_list("# header\n0 0 0 0 0 0\n\n1,0,0,0,0,0 # c\n", "f").unwrap();
        assert_eq!(list.len(), 2);
        let e = Pose::parse_list("0,0,0,0,0,0\nbad\n", "poses.txt").unwrap_err();
        assert!(e.to_string().contains("poses.txt line 2"), "{e}");
    }

    #[test]
    fn the_projection_distance_ignores_motion_along_the_rays() {
        let source = DVec3::new(0.0, 0.0, 1000.0);
        let points = [DVec3::new(30.0, -20.0, 10.0), DVec3::new(-40.0, 5.0, -25.0)];
        let truth = Pose::new([1.0, -2.0, 0.5], [3.0, 1.0, -2.0]);
        // The truth moved 5 mm along the central ray (depth): tiny mPD, mTRE 5 mm.
        let deeper = Pose::from_beam_from_moved(
            &(DMat4::from_translation(DVec3::new(0.0, 0.0, 5.0)) * truth.beam_from_moved()),
        );
        assert!((deeper.mtre_mm(&truth, &points) - 5.0).abs() < 1e-9);
        let mpd = deeper.mpd_mm(&truth, &points, source);
        // Off the central ray the depth shift shows as its parallax: 5 mm x r / 1000.
        assert!(mpd < 0.3, "mPD {mpd}");
        // Moved 2 mm across the beam: mPD about 2 mm.
        let across = Pose::from_beam_from_moved(
            &(DMat4::from_translation(DVec3::new(2.0, 0.0, 0.0)) * truth.beam_from_moved()),
        );
        let mpd = across.mpd_mm(&truth, &points, source);
        assert!((mpd - 2.0).abs() < 0.05, "mPD {mpd}");
        assert!(truth.mpd_mm(&truth, &points, source) < 1e-9);
    }
}
