//! Radiotherapy interoperability: beam geometry from a DICOM RT Plan ([`plan`]), DRRs written as
//! DICOM RT Images ([`rtimage`]), and what a DICOM CT series says about itself ([`CtRefs`]: the
//! UIDs an RT Image references and the patient position a plan is checked against).
//!
//! What lfdrr models (DESIGN §2): a head-first-supine patient, the gantry rotating about IEC
//! `Y_f`, the imager fixed to the gantry. Anything a plan states that would change the beam frame
//! beyond that (a couch rotation, a table-top pitch or roll, another patient position) is refused
//! with the attribute named, never silently ignored.

pub mod plan;
pub mod rtimage;

use std::path::{Path, PathBuf};

use dicom_dictionary_std::tags;
use dicom_object::{file::ReadPreamble, InMemDicomObject, OpenFileOptions};

use crate::error::{Error, Result};
use crate::volume::dicom::text;

/// What a DICOM CT series says about itself (from its first image file).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CtRefs {
    /// The file the attributes were read from.
    pub path: PathBuf,
    pub study_instance_uid: Option<String>,
    pub series_instance_uid: Option<String>,
    pub frame_of_reference_uid: Option<String>,
    /// PatientPosition (HFS, HFP, FFS, FFP, ...), when stated.
    pub patient_position: Option<String>,
    pub patient_name: Option<String>,
    pub patient_id: Option<String>,
    pub study_id: Option<String>,
}

/// The [`CtRefs`] of the CT at `path` when it is a DICOM series (a directory); `None` for the
/// formats that carry no DICOM identity (NIfTI, MetaImage).
pub fn ct_refs(path: &Path) -> Result<Option<CtRefs>> {
    if !path.is_dir() {
        return Ok(None);
    }
    for p in crate::volume::dicom::files_in(path)? {
        let Ok(file) = OpenFileOptions::new()
            .read_preamble(ReadPreamble::Auto)
            .read_until(tags::PIXEL_DATA)
            .open_file(&p)
        else {
            continue;
        };
        let obj: &InMemDicomObject = &file;
        if text(obj, tags::MODALITY).as_deref() != Some("CT") {
            continue;
        }
        let t = |tag| text(obj, tag).filter(|s| !s.is_empty());
        return Ok(Some(CtRefs {
            path: p.clone(),
            study_instance_uid: t(tags::STUDY_INSTANCE_UID),
            series_instance_uid: t(tags::SERIES_INSTANCE_UID),
            frame_of_reference_uid: t(tags::FRAME_OF_REFERENCE_UID),
            patient_position: t(tags::PATIENT_POSITION),
            patient_name: t(tags::PATIENT_NAME),
            patient_id: t(tags::PATIENT_ID),
            study_id: t(tags::STUDY_ID),
        }));
    }
    Err(Error::format(path, "no DICOM CT image in this directory"))
}

/// Refuses a patient position lfdrr does not model (`what` names where it was stated).
pub fn check_patient_position(position: Option<&str>, what: &str) -> Result<()> {
    match position.map(str::trim) {
        None | Some("") => {
            tracing::warn!("{what}: no PatientPosition; taken as head-first supine (HFS)");
            Ok(())
        }
        Some("HFS") => Ok(()),
        Some(p) => Err(Error::param(
            "plan",
            format!(
                "{what}: PatientPosition {p}: lfdrr models head-first supine (HFS) patients only \
                 (DESIGN §2); {p} would change the IEC fixed axes"
            ),
        )),
    }
}
