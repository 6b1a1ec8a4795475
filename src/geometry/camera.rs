//! Pinhole X-ray cameras, the convention of nanodrr, DiffDRR and computer vision, as lfdrr's
//! beam geometry and pose (and back).
//!
//! The camera frame: the source at the origin, `+z_c` toward the detector (the plane
//! `z_c = sdd`), `+x_c` along the image's columns (left to right) and `+y_c` along its rows
//! (top to bottom). Pixel `(col, row)`'s centre is at
//! `x_c = (col + 0.5 - cols / 2) pitch_x - x0`, `y_c = (row + 0.5 - rows / 2) pitch_y - y0`,
//! nanodrr's `make_k_inv` with `(x0, y0)` the principal point's offset from the detector's
//! centre. lfdrr's beam frame sees the same rays with `x_b = x_c`, `y_b = -y_c` and
//! `z_b = SAD - z_c`; the camera's placement relative to the CT becomes the pose.

use glam::{DMat3, DMat4, DVec3, DVec4};

use super::{BeamGeometry, Detector, Pose};
use crate::error::{Error, Result};

/// A pinhole X-ray camera placed in the CT's (LPS) frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    /// Camera frame -> CT (LPS) mm: a rigid motion (no mirror).
    pub lps_from_camera: DMat4,
    /// Source-to-detector distance, mm.
    pub sdd_mm: f64,
    pub cols: u32,
    pub rows: u32,
    /// Pixel pitch at the detector (x along columns, y along rows), mm.
    pub pitch_mm: [f64; 2],
    /// The principal point's offset from the detector's centre, `(x0, y0)` mm (nanodrr's).
    pub principal_point_mm: [f64; 2],
}

/// The beam frame from the camera frame at source-to-isocenter distance `sad_mm`: an
/// involution (its own inverse).
fn beam_from_camera(sad_mm: f64) -> DMat4 {
    DMat4::from_cols(
        DVec4::new(1.0, 0.0, 0.0, 0.0),
        DVec4::new(0.0, -1.0, 0.0, 0.0),
        DVec4::new(0.0, 0.0, -1.0, 0.0),
        DVec4::new(0.0, 0.0, sad_mm, 1.0),
    )
}

/// Whether the 3x3 part of `m` is a rotation (orthonormal, determinant +1) to 1e-6.
fn is_rotation(m: &DMat4) -> bool {
    let r = DMat3::from_mat4(*m);
    let off = (r.transpose() * r - DMat3::IDENTITY).to_cols_array();
    off.iter().all(|v| v.abs() < 1e-6) && (r.determinant() - 1.0).abs() < 1e-6
}

impl PinholeCamera {
    /// The source, in CT (LPS) mm.
    pub fn source_mm(&self) -> DVec3 {
        self.lps_from_camera.transform_point3(DVec3::ZERO)
    }

    /// Pixel `(col, row)`'s centre on the detector, in CT (LPS) mm.
    pub fn pixel_mm(&self, col: u32, row: u32) -> DVec3 {
        let [px, py] = self.pitch_mm;
        let [x0, y0] = self.principal_point_mm;
        let x = (col as f64 + 0.5 - self.cols as f64 / 2.0) * px - x0;
        let y = (row as f64 + 0.5 - self.rows as f64 / 2.0) * py - y0;
        self.lps_from_camera
            .transform_point3(DVec3::new(x, y, self.sdd_mm))
    }

    /// Checks the camera: a rigid placement, finite sizes, a detector of pixels.
    pub fn validate(&self) -> Result<()> {
        let finite = self
            .lps_from_camera
            .to_cols_array()
            .iter()
            .all(|v| v.is_finite());
        if !finite || !is_rotation(&self.lps_from_camera) {
            return Err(Error::param(
                "camera",
                "the camera's placement must be a rigid motion (an orthonormal rotation of \
                 determinant +1 and a finite translation)",
            ));
        }
        let bottom = self.lps_from_camera.row(3);
        if bottom != DVec4::new(0.0, 0.0, 0.0, 1.0) {
            return Err(Error::param(
                "camera",
                format!("the placement's last row is {bottom:?}, not (0, 0, 0, 1)"),
            ));
        }
        if !(self.sdd_mm.is_finite() && self.sdd_mm > 0.0) {
            return Err(Error::param(
                "sdd",
                format!("{} mm: must be finite and > 0", self.sdd_mm),
            ));
        }
        Detector::from_pitch(self.cols, self.rows, self.pitch_mm, [0.0; 2]).map(|_| ())?;
        if !self.principal_point_mm.iter().all(|v| v.is_finite()) {
            return Err(Error::param("principal point", "must be finite"));
        }
        Ok(())
    }

    /// The geometry at `gantry_deg` and the pose that see the CT as this camera does, ray for
    /// ray. The isocenter is the point of the camera's axis nearest `near_mm` (e.g. the CT's
    /// centre), which must lie between the source and the detector.
    pub fn to_beam(&self, near_mm: DVec3, gantry_deg: f64) -> Result<(BeamGeometry, Pose)> {
        self.validate()?;
        let axis = self.lps_from_camera.transform_vector3(DVec3::Z);
        let sad_mm = (near_mm - self.source_mm()).dot(axis);
        if !(sad_mm > 0.0 && sad_mm < self.sdd_mm) {
            return Err(Error::param(
                "near",
                format!(
                    "{near_mm:?} mm lies {sad_mm:.1} mm along the camera's axis: the isocenter \
                     must lie between the source and the detector (0 to {} mm)",
                    self.sdd_mm
                ),
            ));
        }
        let geo = BeamGeometry {
            sad_mm,
            sid_mm: self.sdd_mm,
            gantry_deg,
            isocenter_mm: self.source_mm() + axis * sad_mm,
            detector: Detector::from_pitch(
                self.cols,
                self.rows,
                self.pitch_mm,
                [-self.principal_point_mm[0], self.principal_point_mm[1]],
            )?,
        };
        geo.validate()?;
        // The moved patient in the beam frame is where the camera sees the static CT.
        let moved = beam_from_camera(sad_mm) * self.lps_from_camera.inverse() * geo.ct_from_beam();
        Ok((geo, Pose::from_beam_from_moved(&moved)))
    }

    /// The camera that sees what `geo` sees with the patient moved by `pose`.
    pub fn of_beam(geo: &BeamGeometry, pose: &Pose) -> PinholeCamera {
        let d = &geo.detector;
        PinholeCamera {
            lps_from_camera: geo.ct_from_beam()
                * pose.beam_from_moved().inverse()
                * beam_from_camera(geo.sad_mm),
            sdd_mm: geo.sid_mm,
            cols: d.cols,
            rows: d.rows,
            pitch_mm: d.pitch_mm,
            principal_point_mm: [-d.principal_offset_mm[0], d.principal_offset_mm[1]],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera() -> PinholeCamera {
        let r = DMat3::from_rotation_z(0.4) * DMat3::from_rotation_x(-1.2);
        PinholeCamera {
            lps_from_camera: DMat4::from_mat3_translation(r, DVec3::new(30.0, 700.0, -150.0)),
            sdd_mm: 1100.0,
            cols: 7,
            rows: 5,
            pitch_mm: [1.5, 2.0],
            principal_point_mm: [4.0, -3.0],
        }
    }

    #[test]
    fn the_beam_geometry_casts_the_cameras_rays() {
        let cam = camera();
        for gantry in [0.0, 37.0, 180.0, 270.0] {
            let axis = cam.lps_from_camera.transform_vector3(DVec3::Z);
            let near = cam.source_mm() + axis * 640.0 + DVec3::new(3.0, -2.0, 1.0);
            let (geo, pose) = cam.to_beam(near, gantry).unwrap();
            let fan = geo.ray_fan(&pose);
            assert!((fan.source_mm - cam.source_mm()).length() < 1e-9);
            for (col, row) in [(0, 0), (6, 0), (0, 4), (3, 2), (6, 4)] {
                let p =
                    fan.pixel00_mm + fan.col_step_mm * col as f64 + fan.row_step_mm * row as f64;
                assert!((p - cam.pixel_mm(col, row)).length() < 1e-9, "{col},{row}");
            }
            let back = PinholeCamera::of_beam(&geo, &pose);
            let d = (back.lps_from_camera - cam.lps_from_camera).to_cols_array();
            assert!(d.iter().all(|v| v.abs() < 1e-9), "{back:?}");
            assert_eq!(back.principal_point_mm, cam.principal_point_mm);
        }
    }

    #[test]
    fn refusals_name_the_problem() {
        let mut cam = camera();
        let behind = cam.source_mm() - cam.lps_from_camera.transform_vector3(DVec3::Z) * 10.0;
        let e = cam.to_beam(behind, 0.0).unwrap_err().to_string();
        assert!(e.contains("between the source and the detector"), "{e}");
        cam.lps_from_camera.x_axis *= -1.0;
        let e = cam.to_beam(DVec3::ZERO, 0.0).unwrap_err().to_string();
        assert!(e.contains("rigid motion"), "{e}");
        let mut cam = camera();
        cam.sdd_mm = f64::NAN;
        let e = cam.to_beam(DVec3::ZERO, 0.0).unwrap_err().to_string();
        assert!(e.contains("sdd"), "{e}");
    }
}
