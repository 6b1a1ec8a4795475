//! A treatment beam of a DICOM RT Plan as lfdrr's beam geometry: `--plan RP.dcm --beam 1|NAME`.
//!
//! From the beam: `SourceAxisDistance` (SAD), and from its first control point `GantryAngle`,
//! `BeamLimitingDeviceAngle` (collimator: recorded, it does not move the imager),
//! `PatientSupportAngle`, `TableTopEccentricAngle`, `TableTopPitchAngle`, `TableTopRollAngle`
//! (any non-zero couch or table-top rotation is refused: not modelled) and `IsocenterPosition`
//! (LPS mm, the CT's frame). The plan's `FrameOfReferenceUID` must be the CT's, and the patient
//! position (the plan's patient setup and the CT's `PatientPosition`) head-first supine.
//! An arc (the gantry moving over the control points) is rendered at its first control point.

use std::path::{Path, PathBuf};

use dicom_dictionary_std::{tags, uids};
use dicom_object::{file::ReadPreamble, InMemDicomObject, OpenFileOptions};
use glam::DVec3;

use super::{check_patient_position, CtRefs};
use crate::error::{Error, Result};
use crate::geometry::BeamGeometry;
use crate::volume::dicom::{numbers, opt_number, text};

/// Angles (degrees, modulo 360) within this of 0 count as 0.
const ANGLE_TOLERANCE_DEG: f64 = 0.01;

/// One beam of an RT Plan, as lfdrr uses it.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanBeam {
    pub plan_path: PathBuf,
    /// The plan's SOPInstanceUID (an RT Image references it).
    pub plan_sop_instance_uid: String,
    pub plan_label: Option<String>,
    /// The plan's FrameOfReferenceUID (checked against the CT's).
    pub frame_of_reference_uid: Option<String>,
    pub study_instance_uid: Option<String>,
    pub beam_number: i32,
    pub beam_name: Option<String>,
    pub treatment_machine: Option<String>,
    /// SourceAxisDistance, mm.
    pub sad_mm: f64,
    /// GantryAngle of the first control point, degrees (IEC 61217).
    pub gantry_deg: f64,
    /// BeamLimitingDeviceAngle of the first control point, degrees (0 when absent).
    pub collimator_deg: f64,
    /// IsocenterPosition of the first control point, LPS mm.
    pub isocenter_mm: DVec3,
    /// The patient position the plan's setup for this beam states, if any.
    pub patient_position: Option<String>,
}

impl PlanBeam {
    /// `number (name)` for messages.
    pub fn label(&self) -> String {
        match &self.beam_name {
            Some(n) => format!("beam {} ({n})", self.beam_number),
            None => format!("beam {}", self.beam_number),
        }
    }

    /// Refuses a CT this plan was not made on (FrameOfReferenceUID), or a patient position lfdrr
    /// does not model. `ct` is `None` for a CT without DICOM identity (NIfTI, MetaImage): the
    /// frame cannot be checked, which is logged.
    pub fn check_ct(&self, ct: Option<&CtRefs>) -> Result<()> {
        let Some(ct) = ct else {
            tracing::warn!(
                "{}: the CT is not a DICOM series, so the plan's FrameOfReferenceUID cannot be \
                 checked against it; make sure the plan was made on this CT",
                self.plan_path.display()
            );
            return Ok(());
        };
        match (&self.frame_of_reference_uid, &ct.frame_of_reference_uid) {
            (Some(p), Some(c)) if p != c => {
                return Err(Error::param(
                    "plan",
                    format!(
                        "{}: FrameOfReferenceUID {p}, but the CT ({}) has {c}: the plan was made \
                         on another CT (or another registration of it)",
                        self.plan_path.display(),
                        ct.path.display()
                    ),
                ))
            }
            (Some(_), Some(_)) => {}
            _ => tracing::warn!(
                "{}: FrameOfReferenceUID missing in the plan or the CT: not checked",
                self.plan_path.display()
            ),
        }
        check_patient_position(
            ct.patient_position.as_deref(),
            &format!("CT {}", ct.path.display()),
        )
    }

    /// `geo` with this beam's SAD, gantry angle and isocenter (the detector and SID untouched).
    pub fn apply(&self, geo: &mut BeamGeometry) -> Result<()> {
        geo.sad_mm = self.sad_mm;
        geo.gantry_deg = self.gantry_deg;
        geo.isocenter_mm = self.isocenter_mm;
        geo.validate()
    }
}

fn is_zero_angle(a: f64) -> bool {
    let d = a.rem_euclid(360.0);
    d.min(360.0 - d) <= ANGLE_TOLERANCE_DEG
}

/// Reads beam `beam` (its BeamNumber, or its BeamName) of the RT Plan at `path`.
pub fn read_plan_beam(path: &Path, beam: &str) -> Result<PlanBeam> {
    let file = open_plan(path)?;
    let obj: &InMemDicomObject = &file;
    let item = find_beam(path, obj, beam)?;
    let label = describe_beam(item);
    let beam_err = |why: &str| Error::format(path, format!("beam {label}: {why}"));
    let beam_number: i32 = text(item, tags::BEAM_NUMBER)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| beam_err("BeamNumber is not an integer"))?;
    let sad_mm = opt_number(path, item, tags::SOURCE_AXIS_DISTANCE, "SourceAxisDistance")?
        .ok_or_else(|| beam_err("no SourceAxisDistance (300A,00B4)"))?;
    if sad_mm <= 0.0 {
        return Err(beam_err(&format!(
            "SourceAxisDistance {sad_mm} mm must be > 0"
        )));
    }
    let cps = item
        .get(tags::CONTROL_POINT_SEQUENCE)
        .and_then(|e| e.items())
        .filter(|c| !c.is_empty())
        .ok_or_else(|| beam_err("no ControlPointSequence (300A,0111)"))?;
    let cp0 = &cps[0];
    let gantry_deg = opt_number(path, cp0, tags::GANTRY_ANGLE, "GantryAngle")?
        .ok_or_else(|| beam_err("the first control point has no GantryAngle (300A,011E)"))?;
    let collimator_deg = opt_number(
        path,
        cp0,
        tags::BEAM_LIMITING_DEVICE_ANGLE,
        "BeamLimitingDeviceAngle",
    )?
    .unwrap_or(0.0);
    check_couch(path, cp0, &label)?;
    let no_iso = "the first control point has no valid IsocenterPosition (300A,012C): three \
                  numbers, LPS mm";
    let iso = numbers(path, cp0, tags::ISOCENTER_POSITION, "IsocenterPosition", 3)
        .map_err(|_| beam_err(no_iso))?;
    if let Some(last) = cps.last() {
        if let Some(g) = opt_number(path, last, tags::GANTRY_ANGLE, "GantryAngle")? {
            if !is_zero_angle(g - gantry_deg) {
                tracing::warn!(
                    "{}: beam {label} is an arc (gantry {gantry_deg} -> {g} deg): the DRR is made \
                     at its first control point",
                    path.display()
                );
            }
        }
    }
    let patient_position = patient_position(obj, item);
    if let Some(p) = &patient_position {
        check_patient_position(Some(p), &format!("{} beam {label}", path.display()))?;
    }
    let t = |tag| text(obj, tag).filter(|s| !s.is_empty());
    Ok(PlanBeam {
        plan_path: path.to_path_buf(),
        plan_sop_instance_uid: t(tags::SOP_INSTANCE_UID).unwrap_or_default(),
        plan_label: t(tags::RT_PLAN_LABEL),
        frame_of_reference_uid: t(tags::FRAME_OF_REFERENCE_UID),
        study_instance_uid: t(tags::STUDY_INSTANCE_UID),
        beam_number,
        beam_name: text(item, tags::BEAM_NAME).filter(|s| !s.is_empty()),
        treatment_machine: text(item, tags::TREATMENT_MACHINE_NAME).filter(|s| !s.is_empty()),
        sad_mm,
        gantry_deg,
        collimator_deg,
        isocenter_mm: DVec3::new(iso[0], iso[1], iso[2]),
        patient_position,
    })
}

/// The DICOM file at `path`, refused unless it is an RT Plan.
fn open_plan(path: &Path) -> Result<dicom_object::DefaultDicomObject> {
    let file = OpenFileOptions::new()
        .read_preamble(ReadPreamble::Auto)
        .open_file(path)
        .map_err(|e| match std::fs::metadata(path) {
            Err(io) => Error::io(path, io),
            Ok(_) => Error::format(path, format!("not a readable DICOM file: {e}")),
        })?;
    let obj: &InMemDicomObject = &file;
    let sop_class = text(obj, tags::SOP_CLASS_UID).unwrap_or_default();
    let modality = text(obj, tags::MODALITY).unwrap_or_default();
    if sop_class != uids::RT_PLAN_STORAGE && modality != "RTPLAN" {
        return Err(Error::format(
            path,
            format!(
                "not an RT Plan (SOPClassUID `{sop_class}`, Modality `{modality}`; expected {} / \
                 RTPLAN)",
                uids::RT_PLAN_STORAGE
            ),
        ));
    }
    Ok(file)
}

/// A beam as errors name it: `1 (AP)`, or its number alone.
fn describe_beam(b: &InMemDicomObject) -> String {
    let n = text(b, tags::BEAM_NUMBER).unwrap_or_else(|| "?".into());
    match text(b, tags::BEAM_NAME).filter(|s| !s.is_empty()) {
        Some(name) => format!("{n} ({name})"),
        None => n,
    }
}

/// The BeamSequence item whose BeamNumber, else BeamName, is `beam`; refused naming the
/// plan's beams.
fn find_beam<'o>(
    path: &Path,
    obj: &'o InMemDicomObject,
    beam: &str,
) -> Result<&'o InMemDicomObject> {
    let beams = obj
        .get(tags::BEAM_SEQUENCE)
        .and_then(|e| e.items())
        .ok_or_else(|| {
            Error::format(
                path,
                "no BeamSequence (300A,00B0): an ion plan or an empty plan is not read",
            )
        })?;
    let wanted = beam.trim();
    let by = |tag| {
        beams
            .iter()
            .find(|b| text(b, tag).as_deref() == Some(wanted))
    };
    by(tags::BEAM_NUMBER)
        .or_else(|| by(tags::BEAM_NAME))
        .ok_or_else(|| {
            Error::param(
                "beam",
                format!(
                    "`{wanted}` is neither a BeamNumber nor a BeamName of {}; its beams: {}",
                    path.display(),
                    beams
                        .iter()
                        .map(describe_beam)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })
}

/// Refuses a couch or table-top rotation at the first control point `cp0` (lfdrr's beam frame
/// turns about the gantry axis only).
fn check_couch(path: &Path, cp0: &InMemDicomObject, label: &str) -> Result<()> {
    for (tag, name, what) in [
        (
            tags::PATIENT_SUPPORT_ANGLE,
            "PatientSupportAngle",
            "a couch rotation",
        ),
        (
            tags::TABLE_TOP_ECCENTRIC_ANGLE,
            "TableTopEccentricAngle",
            "a table-top eccentric rotation",
        ),
        (
            tags::TABLE_TOP_PITCH_ANGLE,
            "TableTopPitchAngle",
            "a table-top pitch",
        ),
        (
            tags::TABLE_TOP_ROLL_ANGLE,
            "TableTopRollAngle",
            "a table-top roll",
        ),
    ] {
        let a = opt_number(path, cp0, tag, name)?.unwrap_or(0.0);
        if !is_zero_angle(a) {
            return Err(Error::param(
                "plan",
                format!(
                    "{}: beam {label}: {name} {a} deg: {what} is not modelled (lfdrr's beam frame \
                     turns about the gantry axis only)",
                    path.display()
                ),
            ));
        }
    }
    Ok(())
}

/// The PatientPosition of the patient setup the beam `item` refers to (the plan's only or
/// first one when it names none), if the plan has one.
fn patient_position(obj: &InMemDicomObject, item: &InMemDicomObject) -> Option<String> {
    let setup_number = text(item, tags::REFERENCED_PATIENT_SETUP_NUMBER);
    obj.get(tags::PATIENT_SETUP_SEQUENCE)
        .and_then(|e| e.items())
        .and_then(|setups| {
            setups
                .iter()
                .find(|s| {
                    setup_number.is_none() || text(s, tags::PATIENT_SETUP_NUMBER) == setup_number
                })
                .and_then(|s| text(s, tags::PATIENT_POSITION))
        })
        .filter(|s| !s.is_empty())
}
