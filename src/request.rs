//! The one request model of every front end: the CLI's flags, the Python arguments and the
//! service's JSON bodies are each converted into these types, and every check a request needs is
//! made here, once, with one message per refusal. A front end adds no check of its own; it only
//! turns its input into a [`GeometrySpec`] or a [`RenderRequest`] and prints or returns what the
//! library renders.
//!
//! Refusals are [`crate::Error`]s: [`Error::InvalidParameter`] (a value out of range: HTTP 422,
//! Python `ValueError`), [`Error::OverLimit`] (a request over a configured limit: HTTP 413) and
//! [`Error::OutsideSpace`] (a pose a light field cannot serve: HTTP 422, Python
//! `OutOfSpaceError`). Their text is the same from every front end.

use std::str::FromStr;

use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::clinical::plan::PlanBeam;
use crate::geometry::{self, BeamGeometry, Detector, Pose};
use crate::lightfield::field::CommonMeta;
use crate::physics::{Beam, DetectorResponse, Quantity, Spectrum};
use crate::volume::Volume;
use crate::{Error, Result};

/// The largest detector side, pixels (a texture and dispatch bound of every adapter lfdrr runs on).
pub const MAX_DETECTOR_SIDE: u32 = 16384;

/// The largest magnitude a request number may have: products of two such numbers and a
/// detector's pixel count still fit the GPU's 32-bit floats (f32::MAX is about 3.4e38).
pub const F32_SAFE: f64 = 1e15;

/// What one request may ask for. The library's default bounds only what the hardware bounds;
/// the service sets its own (`lfdrr serve --max-pixels`, ...).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Limits {
    /// Pixels of one image (`cols * rows`).
    pub max_pixels: u64,
    /// Poses of one request.
    pub max_poses: usize,
    /// Pixels of one request in all (`poses * cols * rows`): bounds its memory.
    pub max_request_pixels: u64,
    /// Nelder-Mead iterations per level (and restart) a registration may ask for.
    pub max_register_iters: u64,
    /// DRRs one registration may render: its default budget and the most it may ask for.
    pub max_register_drrs: Option<u64>,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_pixels: MAX_DETECTOR_SIDE as u64 * MAX_DETECTOR_SIDE as u64,
            max_poses: usize::MAX,
            max_request_pixels: u64::MAX,
            max_register_iters: u64::MAX,
            max_register_drrs: None,
        }
    }
}

/// What to do with a pose outside a light field's projection space.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fallback {
    /// Refuse it, naming the violated bound (a render's default; `none` is read as this).
    #[default]
    #[serde(alias = "none")]
    Refuse,
    /// Clamp it onto the space (a registration's default: its candidate poses may stray).
    Clamp,
    /// Ray-march it through the CT the field was baked from (which must be loaded).
    Raymarch,
}

crate::words!(Fallback {
    Refuse => "refuse",
    Clamp => "clamp",
    Raymarch => "raymarch",
});

impl FromStr for Fallback {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "none" => Ok(Fallback::Refuse),
            _ => one_of("fallback", s, &Fallback::ALL, Fallback::name),
        }
    }
}

/// The one of `all` that `name` spells `s`, else a refusal of `what` listing the spellings
/// (`` `x` is not a, b or c ``).
pub fn one_of<T: Copy>(
    what: &'static str,
    s: &str,
    all: &[T],
    name: impl Fn(T) -> &'static str,
) -> Result<T> {
    if let Some(t) = all.iter().copied().find(|t| name(*t) == s) {
        return Ok(t);
    }
    let names: Vec<&str> = all.iter().map(|t| name(*t)).collect();
    let (last, rest) = names.split_last().expect("a list of spellings");
    Err(Error::param(
        what,
        format!("`{s}` is not {} or {last}", rest.join(", ")),
    ))
}

/// `v` when finite and within what the GPU's 32-bit floats hold, else a refusal naming `name`.
pub fn finite(name: &'static str, v: f64) -> Result<f64> {
    if !v.is_finite() {
        return Err(Error::param(name, format!("{v} is not finite")));
    }
    if v.abs() > F32_SAFE {
        return Err(Error::param(
            name,
            format!("{v:e} is beyond what the GPU's 32-bit floats hold (|v| <= {F32_SAFE:e})"),
        ));
    }
    Ok(v)
}

fn finite_all(name: &'static str, v: &[f64]) -> Result<()> {
    v.iter().try_for_each(|x| finite(name, *x).map(drop))
}

/// `mu_water` (1/mm) when finite and > 0 (and of GPU range).
pub fn mu_water(v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        finite("mu_water", v)?;
    } else {
        return Err(Error::param(
            "mu_water",
            format!("{v} /mm must be finite and > 0"),
        ));
    }
    Ok(v)
}

/// The imaging geometry of a request, as its front end gave it: `None` means the default. For a
/// CT: SAD 1000 mm, gantry 0 deg, the volume's centre; for a light field: the field's own d_si,
/// gantry and isocenter (giving any of the three asks for another geometry, whose poses the
/// field must still cover). The detector defaults to 512x512 pixels over 200x200 mm at the
/// isocenter, SID 1600 mm. With a plan beam ([`GeometrySpec::with_plan`]) the SAD, gantry and
/// isocenter are the beam's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometrySpec {
    /// Source-to-isocenter distance, mm.
    pub sad_mm: Option<f64>,
    /// Source-to-detector distance, mm.
    pub sid_mm: Option<f64>,
    /// `[cols, rows]`, whole numbers.
    pub pixels: Option<[f64; 2]>,
    /// Field covered at the isocenter plane, `[x, y]` mm (ignored with `pitch_mm`).
    pub field_mm: Option<[f64; 2]>,
    /// Pixel pitch at the detector, `[x, y]` mm.
    pub pitch_mm: Option<[f64; 2]>,
    /// Principal-point offset at the detector, `[x, y]` mm along the image right / up axes.
    pub principal_offset_mm: Option<[f64; 2]>,
    /// Gantry angle, degrees (IEC 61217).
    pub gantry_deg: Option<f64>,
    /// Isocenter in CT (LPS) mm.
    pub isocenter_mm: Option<[f64; 3]>,
    /// The RT Plan beam whose SAD, gantry and isocenter this geometry takes.
    #[serde(skip)]
    pub plan_beam: Option<PlanBeam>,
}

impl GeometrySpec {
    /// This geometry with the SAD, gantry and isocenter of `beam` (a light field must have been
    /// baked in the beam's frame).
    pub fn with_plan(self, beam: PlanBeam) -> Self {
        GeometrySpec {
            plan_beam: Some(beam),
            ..self
        }
    }

    /// Everything that can be checked without a CT or a field: finite numbers, whole pixel
    /// counts of at most [`MAX_DETECTOR_SIDE`] a side, and `limits.max_pixels` per image.
    pub fn check(&self, limits: &Limits) -> Result<()> {
        for (name, v) in [
            ("sad_mm", self.sad_mm),
            ("sid_mm", self.sid_mm),
            ("gantry_deg", self.gantry_deg),
        ] {
            v.map(|v| finite(name, v)).transpose()?;
        }
        for (name, v) in [
            ("field_mm", self.field_mm),
            ("pitch_mm", self.pitch_mm),
            ("principal_offset_mm", self.principal_offset_mm),
        ] {
            v.map(|v| finite_all(name, &v)).transpose()?;
        }
        if let Some(iso) = self.isocenter_mm {
            finite_all("isocenter_mm", &iso)?;
        }
        let [cols, rows] = self.pixel_counts()?;
        let px = cols as u64 * rows as u64;
        if px > limits.max_pixels {
            return Err(Error::param(
                "pixels",
                format!(
                    "{cols}x{rows} = {px} pixels exceeds the limit of {} pixels per image",
                    limits.max_pixels
                ),
            ));
        }
        Ok(())
    }

    /// `[cols, rows]`, refused unless whole numbers between 1 and [`MAX_DETECTOR_SIDE`].
    pub fn pixel_counts(&self) -> Result<[u32; 2]> {
        let px = self.pixels.unwrap_or([geometry::PIXELS_DEFAULT as f64; 2]);
        if !px
            .iter()
            .all(|p| *p >= 1.0 && p.fract() == 0.0 && *p <= MAX_DETECTOR_SIDE as f64)
        {
            return Err(Error::param(
                "pixels",
                format!(
                    "[{}, {}]: whole numbers between 1 and {MAX_DETECTOR_SIDE} (cols, rows)",
                    px[0], px[1]
                ),
            ));
        }
        Ok(px.map(|p| p as u32))
    }

    fn sid(&self) -> f64 {
        self.sid_mm.unwrap_or(geometry::SID_DEFAULT_MM)
    }

    /// The detector for a source at `sad_mm`.
    pub fn detector(&self, sad_mm: f64) -> Result<Detector> {
        let [cols, rows] = self.pixel_counts()?;
        Detector::of_pitch_or_field(
            cols,
            rows,
            self.pitch_mm,
            self.field_mm.unwrap_or([geometry::FIELD_DEFAULT_MM; 2]),
            (sad_mm, self.sid()),
            self.principal_offset_mm.unwrap_or([0.0; 2]),
        )
    }

    /// The SAD (mm), gantry (deg) and isocenter (LPS mm) this spec names: the plan beam's when
    /// it has one; `None` where the default applies.
    pub fn named_source(&self) -> (Option<f64>, Option<f64>, Option<[f64; 3]>) {
        match &self.plan_beam {
            Some(b) => (
                Some(b.sad_mm),
                Some(b.gantry_deg),
                Some(b.isocenter_mm.to_array()),
            ),
            None => (self.sad_mm, self.gantry_deg, self.isocenter_mm),
        }
    }

    /// Whether the SAD, gantry or isocenter was given (a plan beam gives all three).
    pub fn moves_source(&self) -> bool {
        let (sad, gantry, iso) = self.named_source();
        sad.is_some() || gantry.is_some() || iso.is_some()
    }

    /// The beam geometry, with `iso`, `gantry_deg` and `sad_mm` where the spec is silent.
    pub fn build(&self, iso: DVec3, gantry_deg: f64, sad_mm: f64) -> Result<BeamGeometry> {
        self.check(&Limits::default())?;
        let (sad, gantry, isocenter) = self.named_source();
        let (sad_mm, gantry_deg) = (sad.unwrap_or(sad_mm), gantry.unwrap_or(gantry_deg));
        let isocenter_mm = isocenter.map(DVec3::from_array).unwrap_or(iso);
        let g = BeamGeometry {
            sad_mm,
            sid_mm: self.sid(),
            gantry_deg,
            isocenter_mm,
            detector: self.detector(sad_mm)?,
        };
        g.validate()?;
        Ok(g)
    }

    /// The geometry of a render of `vol` (about its centre unless the spec names an isocenter).
    pub fn for_volume(&self, vol: &Volume) -> Result<BeamGeometry> {
        self.build(vol.center_mm(), 0.0, geometry::SAD_DEFAULT_MM)
    }

    /// The geometry of a render of a light field with `meta`: the field's frame and source
    /// distance, the one constructor of every front end, so that all render the same rays. A
    /// plan beam must be the field's frame (refused by name otherwise); a gantry, isocenter or
    /// SAD asks for another geometry, built as given (a pose the field cannot serve there is
    /// refused when it is rendered).
    pub fn for_field(&self, meta: &CommonMeta) -> Result<BeamGeometry> {
        if self.plan_beam.is_none() && self.moves_source() {
            return self.build(
                DVec3::from_array(meta.frame.isocenter_mm),
                meta.frame.gantry_deg,
                meta.space.d_si_mm,
            );
        }
        self.check(&Limits::default())?;
        if let Some(b) = &self.plan_beam {
            check_plan_frame(b, meta)?;
        }
        meta.render_geometry(self.detector(meta.space.d_si_mm)?, self.sid())
    }
}

/// Refuses a plan beam that is not the frame a light field was baked in (0.5 deg, 0.5 mm).
pub fn check_plan_frame(b: &PlanBeam, meta: &CommonMeta) -> Result<()> {
    let iso = DVec3::from_array(meta.frame.isocenter_mm);
    let dg = (b.gantry_deg - meta.frame.gantry_deg).rem_euclid(360.0);
    if dg.min(360.0 - dg) <= 0.5
        && (b.isocenter_mm - iso).length() <= 0.5
        && (b.sad_mm - meta.space.d_si_mm).abs() <= 0.5
    {
        return Ok(());
    }
    Err(Error::param(
        "plan",
        format!(
            "{}: gantry {} deg, isocenter {:?} mm, SAD {} mm, but the light field was baked at \
             gantry {} deg, isocenter {:?} mm, d_si {} mm: bake one for this beam",
            b.label(),
            b.gantry_deg,
            b.isocenter_mm.to_array(),
            b.sad_mm,
            meta.frame.gantry_deg,
            meta.frame.isocenter_mm,
            meta.space.d_si_mm
        ),
    ))
}

/// Poses from `[rx, ry, rz, tx, ty, tz]` arrays (degrees about the beam axes, mm): at least one,
/// at most `limits.max_poses`, every component finite (named as `poses[i].tx`).
pub fn poses(arrays: &[[f64; 6]], limits: &Limits) -> Result<Vec<Pose>> {
    if arrays.is_empty() {
        return Err(Error::param("poses", "no poses"));
    }
    if arrays.len() > limits.max_poses {
        return Err(Error::OverLimit {
            name: "poses",
            reason: format!(
                "{} poses exceed the limit of {} per request",
                arrays.len(),
                limits.max_poses
            ),
        });
    }
    const NAMES: [&str; 6] = ["rx", "ry", "rz", "tx", "ty", "tz"];
    arrays
        .iter()
        .enumerate()
        .map(|(i, p)| {
            for (v, n) in p.iter().zip(NAMES) {
                finite("poses", *v).map_err(|e| match e {
                    Error::InvalidParameter { name, reason } => Error::InvalidParameter {
                        name,
                        reason: format!("poses[{i}].{n} = {reason}"),
                    },
                    e => e,
                })?;
            }
            Ok(Pose::from_array(*p))
        })
        .collect()
}

/// A render: the geometry, the poses, what a pixel holds and what to do with a pose a light
/// field cannot serve.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderRequest {
    pub geometry: GeometrySpec,
    /// `[rx, ry, rz, tx, ty, tz]` each: degrees about the beam axes (x, then y, then z) and mm.
    pub poses: Vec<[f64; 6]>,
    pub quantity: Quantity,
    /// Linear attenuation of water, 1/mm (the water-equivalent model's).
    pub mu_water: f64,
    pub fallback: Fallback,
    /// A monoenergetic beam through water and bone, keV, instead of the water-equivalent model.
    pub energy_kev: Option<f64>,
    /// A tube spectrum through water and bone, instead of the water-equivalent model.
    pub spectrum: Option<Spectrum>,
    /// How the detector weighs the spectrum's energies (energy-integrating by default).
    pub detector: Option<DetectorResponse>,
}

impl Default for RenderRequest {
    fn default() -> Self {
        RenderRequest {
            geometry: GeometrySpec::default(),
            poses: vec![[0.0; 6]],
            quantity: Quantity::default(),
            mu_water: crate::physics::MU_WATER_DEFAULT,
            fallback: Fallback::Refuse,
            energy_kev: None,
            spectrum: None,
            detector: None,
        }
    }
}

/// A [`RenderRequest`] checked and resolved: the rays to render and how to present them.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckedRender {
    pub geo: BeamGeometry,
    pub poses: Vec<Pose>,
    pub quantity: Quantity,
    pub mu_water: f64,
    pub fallback: Fallback,
    /// The beam the pixels simulate (the water-equivalent model at `mu_water` by default).
    pub beam: Beam,
}

impl RenderRequest {
    /// The beam it asks for, checked against its quantity.
    pub fn beam(&self) -> Result<Beam> {
        let beam = Beam::new(
            self.mu_water,
            self.energy_kev,
            self.spectrum.clone(),
            self.detector,
        )?;
        beam.check_quantity(self.quantity)?;
        Ok(beam)
    }

    /// Every check that needs no CT or field, in the order every front end reports them:
    /// `mu_water`, the poses, the geometry, the fallback, the request's pixels in all.
    pub fn validate(&self, limits: &Limits) -> Result<Vec<Pose>> {
        mu_water(self.mu_water)?;
        self.beam()?;
        let poses = poses(&self.poses, limits)?;
        self.geometry.check(limits)?;
        if self.fallback == Fallback::Clamp {
            return Err(Error::param(
                "fallback",
                "clamp moves a pose the caller asked for: a render refuses it (refuse) or \
                 ray-marches it (raymarch)",
            ));
        }
        let [cols, rows] = self.geometry.pixel_counts()?;
        let total = cols as u64 * rows as u64 * poses.len() as u64;
        if total > limits.max_request_pixels {
            return Err(Error::OverLimit {
                name: "poses",
                reason: format!(
                    "{} poses of {cols}x{rows} pixels = {total} pixels in all exceed the limit \
                     of {} pixels per request",
                    poses.len(),
                    limits.max_request_pixels
                ),
            });
        }
        Ok(poses)
    }

    /// Validated for a light field with `meta`; `has_ct` says whether the CT the ray-march
    /// fallback needs is loaded.
    pub fn for_field(
        &self,
        meta: &CommonMeta,
        has_ct: bool,
        limits: &Limits,
    ) -> Result<CheckedRender> {
        let poses = self.validate(limits)?;
        if self.beam()?.two_materials() && meta.materials.is_none() {
            return Err(field_without_materials());
        }
        if self.fallback == Fallback::Raymarch && !has_ct {
            return Err(Error::param(
                "fallback",
                "raymarch needs the CT the light field was baked from; none is loaded",
            ));
        }
        let geo = self.geometry.for_field(meta)?;
        // The field's lines cross the whole CT: a detector inside its box would count the
        // tissue beyond it.
        check_clear_of_box(&meta.ct.box_corners_mm(), &geo, &poses)?;
        self.checked(geo, poses)
    }

    /// Validated for a render of `vol`.
    pub fn for_volume(&self, vol: &Volume, limits: &Limits) -> Result<CheckedRender> {
        let poses = self.validate(limits)?;
        let geo = self.geometry.for_volume(vol)?;
        check_clear_of_box(&vol.box_corners_mm(), &geo, &poses)?;
        self.checked(geo, poses)
    }

    fn checked(&self, geo: BeamGeometry, poses: Vec<Pose>) -> Result<CheckedRender> {
        Ok(CheckedRender {
            geo,
            poses,
            quantity: self.quantity,
            mu_water: self.mu_water,
            fallback: self.fallback,
            beam: self.beam()?,
        })
    }
}

/// A registration's fallback: `clamp` or `raymarch` (its candidate poses go wherever the
/// optimiser takes them, so it cannot refuse them).
/// The refusal of a beam through two materials by a light field of one.
pub fn field_without_materials() -> Error {
    Error::param(
        "energy",
        "this light field holds water-equivalent path lengths only: a DRR at an energy or of a \
         spectrum needs a field baked with the materials water,bone, or the CT (exact or \
         ray-march)",
    )
}

pub fn registration_fallback(f: Fallback) -> Result<Fallback> {
    if f == Fallback::Refuse {
        return Err(Error::param(
            "fallback",
            "refuse: a registration's candidate poses may leave the space; give clamp (onto the \
             space, the default) or raymarch (through the CT)",
        ));
    }
    Ok(f)
}

/// What a registration's X-rays hold: `line-integral` (the default) or `intensity` (converted
/// by `-ln(I / I0)`; `i0` estimated from the background when `None`).
pub fn xray_quantity(
    name: Option<&str>,
    i0: Option<f64>,
) -> Result<crate::register::xray::XrayQuantity> {
    use crate::register::xray::XrayQuantity;
    match name.unwrap_or("line-integral") {
        "line-integral" if i0.is_some() => Err(Error::param(
            "i0",
            "an I0 is for intensity X-rays: give xray_quantity intensity",
        )),
        "line-integral" => Ok(XrayQuantity::LineIntegral),
        "intensity" => Ok(XrayQuantity::Intensity { i0 }),
        o => Err(Error::param(
            "xray_quantity",
            format!("`{o}` is not line-integral or intensity"),
        )),
    }
}

/// The view count of a registration: one or two.
pub fn check_view_count(views: usize) -> Result<()> {
    if !(1..=2).contains(&views) {
        return Err(Error::param(
            "views",
            format!(
                "{views} views: a registration takes one or two views (e.g. an orthogonal pair)"
            ),
        ));
    }
    Ok(())
}

/// Refuses the first pose whose fan has its source or detector inside the CT's box (its corners,
/// LPS mm: [`crate::render::check_fan_clear_of`]), naming it.
fn check_clear_of_box(corners_mm: &[DVec3; 8], geo: &BeamGeometry, poses: &[Pose]) -> Result<()> {
    for (i, p) in poses.iter().enumerate() {
        crate::render::check_fan_clear_of(corners_mm, &geo.ray_fan(p)).map_err(|e| match e {
            Error::InvalidParameter { name, reason } => Error::InvalidParameter {
                name,
                reason: format!("pose {i} ({p}): {reason}"),
            },
            e => e,
        })?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fallback_words_round_trip_and_none_is_refuse() {
        for f in [Fallback::Refuse, Fallback::Clamp, Fallback::Raymarch] {
            assert_eq!(f.name().parse::<Fallback>().unwrap(), f);
            let json = serde_json::to_string(&f).unwrap();
            assert_eq!(serde_json::from_str::<Fallback>(&json).unwrap(), f);
        }
        assert_eq!("none".parse::<Fallback>().unwrap(), Fallback::Refuse);
        assert_eq!(
            serde_json::from_str::<Fallback>("\"none\"").unwrap(),
            Fallback::Refuse
        );
        let e = "maybe".parse::<Fallback>().unwrap_err().to_string();
        assert_eq!(
            e,
            "invalid parameter `fallback`: `maybe` is not refuse, clamp or raymarch"
        );
    }

    #[test]
    fn refusals_are_checked_in_one_order_with_one_text() {
        let bad_mu = RenderRequest {
            mu_water: -1.0,
            geometry: GeometrySpec {
                pixels: Some([20000.0, 20000.0]),
                ..GeometrySpec::default()
            },
            ..RenderRequest::default()
        };
        assert_eq!(
            bad_mu.validate(&Limits::default()).unwrap_err().to_string(),
            "invalid parameter `mu_water`: -1 /mm must be finite and > 0"
        );
        let big = RenderRequest {
            mu_water: 0.02,
            ..bad_mu
        };
        assert_eq!(
            big.validate(&Limits::default()).unwrap_err().to_string(),
            "invalid parameter `pixels`: [20000, 20000]: whole numbers between 1 and 16384 \
             (cols, rows)"
        );
        let limits = Limits {
            max_pixels: 1000,
            max_poses: 2,
            max_request_pixels: 1500,
            ..Limits::default()
        };
        let r = |pixels: f64, n: usize| RenderRequest {
            geometry: GeometrySpec {
                pixels: Some([pixels; 2]),
                ..GeometrySpec::default()
            },
            poses: vec![[0.0; 6]; n],
            ..RenderRequest::default()
        };
        let e = r(32.0, 1).validate(&limits).unwrap_err().to_string();
        assert!(
            e.contains("32x32 = 1024 pixels exceeds the limit of 1000"),
            "{e}"
        );
        let e = r(8.0, 3).validate(&limits).unwrap_err();
        assert!(matches!(e, Error::OverLimit { .. }), "{e}");
        let e = r(30.0, 2).validate(&limits).unwrap_err().to_string();
        assert!(
            e.contains("1800 pixels in all exceed the limit of 1500"),
            "{e}"
        );
        let e = r(8.0, 0).validate(&limits).unwrap_err().to_string();
        assert_eq!(e, "invalid parameter `poses`: no poses");
        let nan_pose = RenderRequest {
            poses: vec![[0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0]],
            ..RenderRequest::default()
        };
        let e = nan_pose.validate(&limits).unwrap_err().to_string();
        assert_eq!(
            e,
            "invalid parameter `poses`: poses[0].tx = NaN is not finite"
        );
    }

    #[test]
    fn a_spec_builds_the_geometry_of_the_flags_defaults() {
        let g = GeometrySpec::default()
            .build(DVec3::new(1.0, 2.0, 3.0), 0.0, geometry::SAD_DEFAULT_MM)
            .unwrap();
        assert_eq!(g, BeamGeometry::reference(DVec3::new(1.0, 2.0, 3.0)));
        let e = GeometrySpec {
            sid_mm: Some(f64::INFINITY),
            ..GeometrySpec::default()
        }
        .check(&Limits::default())
        .unwrap_err()
        .to_string();
        assert_eq!(e, "invalid parameter `sid_mm`: inf is not finite");
    }
}
