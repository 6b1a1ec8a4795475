//! Beam frame, patient pose and flat detector (DESIGN §2): pure f64 math, no GPU.
//!
//! The beam frame follows IEC 61217's beam-limiting-device system: origin at the isocenter, `z_b`
//! from the isocenter toward the source, `x_b` the detector column direction (image right), `y_b`
//! detector "up". A DRR of a moved patient is rendered as the static CT seen from a source and
//! detector moved by the inverse motion; [`RayFanCt`] is that source and pixel grid in CT (LPS)
//! mm, [`RayFanBeam`] the same in the beam frame. A light field's [`Frame`] (the beam frame it
//! was baked in) and its projection space with the valid-ray sampler (`space.rs`) live here too.

pub mod camera;
mod pose;
pub mod space;

pub use camera::PinholeCamera;
pub use pose::Pose;

use glam::{DMat3, DMat4, DVec3};

use crate::error::{Error, Result};

/// `fixed_from_lps` for a head-first-supine patient: IEC `X_f = +x_LPS` (left), `Y_f = +z_LPS`
/// (superior), `Z_f = -y_LPS` (anterior). Rows are the fixed axes in LPS.
pub fn fixed_from_lps_hfs() -> DMat3 {
    DMat3::from_cols(
        DVec3::new(1.0, 0.0, 0.0),
        DVec3::new(0.0, 0.0, -1.0),
        DVec3::new(0.0, 1.0, 0.0),
    )
}

/// A flat detector of `cols x rows` pixels, perpendicular to `z_b` at `z_b = -(SID - SAD)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detector {
    /// Pixels along `x_b` (image columns).
    pub cols: u32,
    /// Pixels along `-y_b` (image rows, row 0 at the top).
    pub rows: u32,
    /// Pixel pitch at the detector plane, mm, along columns and rows.
    pub pitch_mm: [f64; 2],
    /// Principal-point offset at the detector plane (mm along `x_b`, `y_b`).
    pub principal_offset_mm: [f64; 2],
}

impl Detector {
    /// A detector whose `cols x rows` pixels exactly cover `field_mm` at the isocenter plane.
    pub fn from_field(
        cols: u32,
        rows: u32,
        field_mm: [f64; 2],
        sad_mm: f64,
        sid_mm: f64,
    ) -> Result<Self> {
        if cols == 0 || rows == 0 {
            return Err(Error::param(
                "pixels",
                format!("{cols}x{rows}: both must be > 0"),
            ));
        }
        for f in field_mm {
            if !f.is_finite() || f <= 0.0 {
                return Err(Error::param(
                    "field",
                    format!("{f} mm: must be finite and > 0"),
                ));
            }
        }
        let mag = sid_mm / sad_mm;
        Ok(Detector {
            cols,
            rows,
            pitch_mm: [
                field_mm[0] / cols as f64 * mag,
                field_mm[1] / rows as f64 * mag,
            ],
            principal_offset_mm: [0.0, 0.0],
        })
    }

    /// A detector of `cols x rows` pixels of `pitch_mm`, its principal point
    /// `principal_offset_mm` off the centre.
    pub fn from_pitch(
        cols: u32,
        rows: u32,
        pitch_mm: [f64; 2],
        principal_offset_mm: [f64; 2],
    ) -> Result<Self> {
        if cols == 0 || rows == 0 {
            return Err(Error::param(
                "pixels",
                format!("{cols}x{rows}: both must be > 0"),
            ));
        }
        Ok(Detector {
            cols,
            rows,
            pitch_mm: checked_pitch(pitch_mm)?,
            principal_offset_mm,
        })
    }

    /// The detector of the CLI's flags (and the Python `Geometry`): pixels of `pitch_mm` at the
    /// detector when given, else covering `field_mm` at the isocenter plane (a source `sad_mm`
    /// from the isocenter, the detector `sid_mm` from the source); the principal point
    /// `principal_offset_mm` off the centre.
    pub fn of_pitch_or_field(
        cols: u32,
        rows: u32,
        pitch_mm: Option<[f64; 2]>,
        field_mm: [f64; 2],
        (sad_mm, sid_mm): (f64, f64),
        principal_offset_mm: [f64; 2],
    ) -> Result<Self> {
        let pitch_mm = match pitch_mm {
            Some(p) => checked_pitch(p)?,
            None => Detector::from_field(cols, rows, field_mm, sad_mm, sid_mm)?.pitch_mm,
        };
        Ok(Detector {
            cols,
            rows,
            pitch_mm,
            principal_offset_mm,
        })
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.cols as usize * self.rows as usize
    }

    /// True when the detector has no pixel (never, once validated).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// `pitch_mm` when both pitches are finite and > 0.
fn checked_pitch(pitch_mm: [f64; 2]) -> Result<[f64; 2]> {
    if !pitch_mm.iter().all(|p| p.is_finite() && *p > 0.0) {
        return Err(Error::param(
            "pitch",
            format!("{pitch_mm:?} mm: must be finite and > 0"),
        ));
    }
    Ok(pitch_mm)
}

/// The nominal imaging geometry: source, detector, gantry angle and isocenter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BeamGeometry {
    /// Source-to-axis (isocenter) distance, mm.
    pub sad_mm: f64,
    /// Source-to-image (detector) distance, mm.
    pub sid_mm: f64,
    /// Gantry angle, degrees, IEC sense: rotation of source and detector about `Y_f`.
    pub gantry_deg: f64,
    /// Isocenter in CT (LPS) mm.
    pub isocenter_mm: DVec3,
    /// The detector.
    pub detector: Detector,
}

/// Reference geometry values (DESIGN §2).
pub const SAD_DEFAULT_MM: f64 = 1000.0;
pub const SID_DEFAULT_MM: f64 = 1600.0;
pub const PIXELS_DEFAULT: u32 = 512;
pub const FIELD_DEFAULT_MM: f64 = 200.0;

impl BeamGeometry {
    /// The reference geometry (SAD 1000, SID 1600, 512x512 px covering 200x200 mm at the
    /// isocenter, gantry 0) about `isocenter_mm`.
    pub fn reference(isocenter_mm: DVec3) -> Self {
        BeamGeometry {
            sad_mm: SAD_DEFAULT_MM,
            sid_mm: SID_DEFAULT_MM,
            gantry_deg: 0.0,
            isocenter_mm,
            detector: Detector::from_field(
                PIXELS_DEFAULT,
                PIXELS_DEFAULT,
                [FIELD_DEFAULT_MM; 2],
                SAD_DEFAULT_MM,
                SID_DEFAULT_MM,
            )
            .expect("reference detector is valid"),
        }
    }

    /// Checks distances and the isocenter; names the first bad parameter.
    pub fn validate(&self) -> Result<()> {
        if !self.sad_mm.is_finite() || self.sad_mm <= 0.0 {
            return Err(Error::param(
                "sad",
                format!("{} mm: must be finite and > 0", self.sad_mm),
            ));
        }
        if !self.sid_mm.is_finite() || self.sid_mm <= self.sad_mm {
            return Err(Error::param(
                "sid",
                format!(
                    "{} mm: must be finite and > SAD ({} mm): the detector lies beyond the isocenter",
                    self.sid_mm, self.sad_mm
                ),
            ));
        }
        if !self.gantry_deg.is_finite() {
            return Err(Error::param("gantry", "must be finite"));
        }
        if !self.isocenter_mm.is_finite() {
            return Err(Error::param("isocenter", "must be finite"));
        }
        let d = &self.detector;
        if d.cols == 0 || d.rows == 0 {
            return Err(Error::param("pixels", "both counts must be > 0"));
        }
        checked_pitch(d.pitch_mm)?;
        if !d.principal_offset_mm.iter().all(|p| p.is_finite()) {
            return Err(Error::param("principal-offset", "must be finite"));
        }
        Ok(())
    }

    /// Rotation taking beam-frame vectors to CT (LPS) vectors.
    pub fn lps_from_beam_rotation(&self) -> DMat3 {
        // fixed_from_beam = Ry(gantry): at gantry 90 the source sits at +X_f (patient left, HFS).
        let fixed_from_beam = DMat3::from_rotation_y(self.gantry_deg.to_radians());
        fixed_from_lps_hfs().transpose() * fixed_from_beam
    }

    /// Rigid transform beam frame -> CT (LPS) mm.
    pub fn ct_from_beam(&self) -> DMat4 {
        DMat4::from_mat3_translation(self.lps_from_beam_rotation(), self.isocenter_mm)
    }

    /// This geometry's beam frame from `other`'s: a point in `other`'s beam frame, in this
    /// one's (the two beams' CT frame is the same).
    pub fn beam_from_beam(&self, other: &BeamGeometry) -> DMat4 {
        self.ct_from_beam().inverse() * other.ct_from_beam()
    }

    /// Nominal source position in the beam frame.
    pub fn source_in_beam(&self) -> DVec3 {
        DVec3::new(0.0, 0.0, self.sad_mm)
    }

    /// Centre of pixel (row 0, col 0) in the beam frame, and the steps to the next column / row.
    pub fn detector_grid_in_beam(&self) -> (DVec3, DVec3, DVec3) {
        let d = &self.detector;
        let centre = DVec3::new(
            d.principal_offset_mm[0],
            d.principal_offset_mm[1],
            -(self.sid_mm - self.sad_mm),
        );
        let col_step = DVec3::new(d.pitch_mm[0], 0.0, 0.0);
        let row_step = DVec3::new(0.0, -d.pitch_mm[1], 0.0);
        let pixel00 = centre
            - col_step * ((d.cols as f64 - 1.0) * 0.5)
            - row_step * ((d.rows as f64 - 1.0) * 0.5);
        (pixel00, col_step, row_step)
    }

    /// Source and pixel grid, in CT (LPS) mm, of the static CT seen by a patient moved by `pose`.
    pub fn ray_fan(&self, pose: &Pose) -> RayFanCt {
        self.fan_in(self.ct_from_beam(), pose)
    }

    /// The same fan in the (static) beam frame: the light-field frame.
    pub fn ray_fan_beam(&self, pose: &Pose) -> RayFanBeam {
        let f = self.fan_in(DMat4::IDENTITY, pose);
        RayFanBeam {
            source_mm: f.source_mm,
            pixel00_mm: f.pixel00_mm,
            col_step_mm: f.col_step_mm,
            row_step_mm: f.row_step_mm,
            cols: f.cols,
            rows: f.rows,
        }
    }

    fn fan_in(&self, target_from_beam: DMat4, pose: &Pose) -> RayFanCt {
        // Moved patient x' = R x + t: the static CT sees source/detector at R^T (p - t).
        let static_from_moved = pose.beam_from_moved().inverse();
        let m = target_from_beam * static_from_moved;
        let (p00, cs, rs) = self.detector_grid_in_beam();
        RayFanCt {
            source_mm: m.transform_point3(self.source_in_beam()),
            pixel00_mm: m.transform_point3(p00),
            col_step_mm: m.transform_vector3(cs),
            row_step_mm: m.transform_vector3(rs),
            cols: self.detector.cols,
            rows: self.detector.rows,
        }
    }
}

/// The light-field frame (= the beam frame it was baked in) relative to the CT.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Frame {
    /// Gantry angle, degrees (IEC 61217).
    pub gantry_deg: f64,
    /// Isocenter in CT (LPS) mm.
    pub isocenter_mm: [f64; 3],
}

impl Frame {
    /// The frame of a beam geometry.
    pub fn of(geo: &BeamGeometry) -> Self {
        Frame {
            gantry_deg: geo.gantry_deg,
            isocenter_mm: geo.isocenter_mm.to_array(),
        }
    }

    /// Beam frame -> CT (LPS) mm.
    pub fn ct_from_beam(&self) -> DMat4 {
        let mut g = BeamGeometry::reference(DVec3::from_array(self.isocenter_mm));
        g.gantry_deg = self.gantry_deg;
        g.ct_from_beam()
    }

    /// Whether a render geometry uses this frame (same gantry and isocenter within 1e-6).
    pub fn matches(&self, geo: &BeamGeometry) -> bool {
        (self.gantry_deg - geo.gantry_deg).abs() < 1e-6
            && (DVec3::from_array(self.isocenter_mm) - geo.isocenter_mm).length() < 1e-6
    }
}

/// Declares a fan type: one DRR's rays from `source_mm` through every pixel centre, all in
/// the frame the type names.
macro_rules! ray_fan {
    ($(#[$doc:meta])* $name:ident, $frame:literal) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub struct $name {
            pub source_mm: DVec3,
            /// Centre of pixel (row 0, col 0).
            pub pixel00_mm: DVec3,
            /// From one column to the next.
            pub col_step_mm: DVec3,
            /// From one row to the next (row 0 at the top).
            pub row_step_mm: DVec3,
            pub cols: u32,
            pub rows: u32,
        }

        impl $name {
            #[doc = concat!("Centre of pixel (row, col) in ", $frame, " mm (fractional indices allowed).")]
            #[inline]
            pub fn pixel_mm(&self, row: f64, col: f64) -> DVec3 {
                self.pixel00_mm + self.col_step_mm * col + self.row_step_mm * row
            }

            /// Number of pixels.
            pub fn len(&self) -> usize {
                self.cols as usize * self.rows as usize
            }

            /// True when the fan has no pixel.
            pub fn is_empty(&self) -> bool {
                self.len() == 0
            }

            /// The largest distance (mm) between this fan's rays and `other`'s: of the
            /// sources, of pixel (0, 0), and across the grid of steps.
            pub fn max_distance_mm(&self, other: &Self) -> f64 {
                [
                    (self.source_mm - other.source_mm).length(),
                    (self.pixel00_mm - other.pixel00_mm).length(),
                    (self.col_step_mm - other.col_step_mm).length() * self.cols as f64,
                    (self.row_step_mm - other.row_step_mm).length() * self.rows as f64,
                ]
                .into_iter()
                .fold(0.0, f64::max)
            }
        }
    };
}

ray_fan!(
    /// One DRR's rays in CT (LPS) mm: what the exact renderer and the ray-march trace.
    RayFanCt,
    "CT (LPS)"
);
ray_fan!(
    /// One DRR's rays in the beam (light-field) frame, mm: what a light field is read with.
    RayFanBeam,
    "beam-frame"
);

#[cfg(test)]
mod tests {
    use super::*;

    fn geo() -> BeamGeometry {
        BeamGeometry::reference(DVec3::new(10.0, -20.0, 30.0))
    }

    #[test]
    fn hfs_gantry0_source_is_anterior() {
        let g = geo();
        let fan = g.ray_fan(&Pose::IDENTITY);
        let rel = fan.source_mm - g.isocenter_mm;
        // Anterior is -y in LPS.
        assert!(
            (rel - DVec3::new(0.0, -1000.0, 0.0)).length() < 1e-9,
            "{rel}"
        );
        // Image right (increasing column) is patient left (+x), up is superior (+z).
        assert!(fan.col_step_mm.x > 0.0 && fan.col_step_mm.y.abs() < 1e-12);
        assert!(fan.row_step_mm.z < 0.0);
    }

    #[test]
    fn gantry90_source_is_patient_left() {
        let mut g = geo();
        g.gantry_deg = 90.0;
        let fan = g.ray_fan(&Pose::IDENTITY);
        let rel = fan.source_mm - g.isocenter_mm;
        assert!(
            (rel - DVec3::new(1000.0, 0.0, 0.0)).length() < 1e-9,
            "{rel}"
        );
    }

    #[test]
    fn beam_frame_is_right_handed_rotation() {
        for gantry in [0.0, 33.0, 90.0, 271.0] {
            let mut g = geo();
            g.gantry_deg = gantry;
            let r = g.lps_from_beam_rotation();
            assert!((r.determinant() - 1.0).abs() < 1e-12);
            assert!((r * r.transpose() - DMat3::IDENTITY).abs_diff_eq(DMat3::ZERO, 1e-12));
        }
    }

    #[test]
    fn detector_field_and_centre() {
        let g = geo();
        let (p00, cs, rs) = g.detector_grid_in_beam();
        // 512 px covering 200 mm at the isocenter = 320 mm at SID 1600.
        assert!((cs.x * 512.0 - 320.0).abs() < 1e-9);
        let centre = p00 + cs * 255.5 + rs * 255.5;
        assert!((centre - DVec3::new(0.0, 0.0, -600.0)).length() < 1e-9);
        // Row 0 is at the top (+y_b).
        assert!(p00.y > 0.0 && p00.x < 0.0);
    }

    #[test]
    fn pose_translation_moves_the_image_with_the_patient() {
        // Patient moves +x_b by 10 mm: the static CT sees the source moved by -10 mm.
        let g = geo();
        let p = Pose::new([0.0; 3], [10.0, 0.0, 0.0]);
        let a = g.ray_fan(&Pose::IDENTITY);
        let b = g.ray_fan(&p);
        assert!(((a.source_mm - b.source_mm) - DVec3::new(10.0, 0.0, 0.0)).length() < 1e-9);
    }

    #[test]
    fn bad_geometry_is_named() {
        let mut g = geo();
        g.sid_mm = 900.0;
        let e = g.validate().unwrap_err().to_string();
        assert!(e.contains("sid"), "{e}");
        g = geo();
        g.sad_mm = f64::NAN;
        assert!(g.validate().unwrap_err().to_string().contains("sad"));
        assert!(Detector::from_field(0, 10, [200.0; 2], 1000.0, 1600.0).is_err());
        assert!(Detector::from_field(10, 10, [0.0, 200.0], 1000.0, 1600.0).is_err());
    }
}
