//! RT Plans written with dicom-object (not lfdrr's plan code), for the tests that read them.
#![allow(dead_code)]

use std::path::Path;

use dicom_core::value::{DataSetSequence, PrimitiveValue};
use dicom_core::{DataElement, Tag, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{FileMetaTableBuilder, InMemDicomObject};

fn st(tag: Tag, vr: VR, v: &str) -> DataElement<InMemDicomObject> {
    DataElement::new(tag, vr, PrimitiveValue::from(v))
}

/// One beam of a plan: number, name, gantry, couch angle, isocenter (LPS mm).
pub struct Beam {
    pub number: i32,
    pub name: &'static str,
    pub gantry: f64,
    pub couch: f64,
    pub iso: [f64; 3],
}

pub const PLAN_UID: &str = "2.25.1234567890123456789";

/// An RT Plan with `beams`, on frame of reference `frame`, patient setup `position`.
pub fn write_plan(path: &Path, frame: &str, position: &str, beams: &[Beam]) {
    let items: Vec<InMemDicomObject> = beams
        .iter()
        .map(|b| {
            let ds3 = b.iso.map(|v| v.to_string()).to_vec();
            let cp0 = InMemDicomObject::from_element_iter([
                st(tags::CONTROL_POINT_INDEX, VR::IS, "0"),
                st(tags::GANTRY_ANGLE, VR::DS, &b.gantry.to_string()),
                st(tags::GANTRY_ROTATION_DIRECTION, VR::CS, "NONE"),
                st(tags::BEAM_LIMITING_DEVICE_ANGLE, VR::DS, "10"),
                st(tags::PATIENT_SUPPORT_ANGLE, VR::DS, &b.couch.to_string()),
                st(tags::TABLE_TOP_ECCENTRIC_ANGLE, VR::DS, "0"),
                DataElement::new(
                    tags::ISOCENTER_POSITION,
                    VR::DS,
                    PrimitiveValue::Strs(ds3.into_iter().collect()),
                ),
            ]);
            let cp1 =
                InMemDicomObject::from_element_iter([st(tags::CONTROL_POINT_INDEX, VR::IS, "1")]);
            InMemDicomObject::from_element_iter([
                st(tags::BEAM_NUMBER, VR::IS, &b.number.to_string()),
                st(tags::BEAM_NAME, VR::LO, b.name),
                st(tags::BEAM_TYPE, VR::CS, "STATIC"),
                st(tags::RADIATION_TYPE, VR::CS, "PHOTON"),
                st(tags::TREATMENT_MACHINE_NAME, VR::SH, "TrueBeam1"),
                st(tags::SOURCE_AXIS_DISTANCE, VR::DS, "1000"),
                st(tags::REFERENCED_PATIENT_SETUP_NUMBER, VR::IS, "1"),
                st(tags::NUMBER_OF_CONTROL_POINTS, VR::IS, "2"),
                DataElement::new(
                    tags::CONTROL_POINT_SEQUENCE,
                    VR::SQ,
                    DataSetSequence::from(vec![cp0, cp1]),
                ),
            ])
        })
        .collect();
    let setup = InMemDicomObject::from_element_iter([
        st(tags::PATIENT_SETUP_NUMBER, VR::IS, "1"),
        st(tags::PATIENT_POSITION, VR::CS, position),
    ]);
    let obj = InMemDicomObject::from_element_iter([
        st(tags::SOP_CLASS_UID, VR::UI, uids::RT_PLAN_STORAGE),
        st(tags::SOP_INSTANCE_UID, VR::UI, PLAN_UID),
        st(tags::MODALITY, VR::CS, "RTPLAN"),
        st(tags::RT_PLAN_LABEL, VR::SH, "test plan"),
        st(tags::FRAME_OF_REFERENCE_UID, VR::UI, frame),
        st(tags::STUDY_INSTANCE_UID, VR::UI, "2.25.42"),
        DataElement::new(
            tags::PATIENT_SETUP_SEQUENCE,
            VR::SQ,
            DataSetSequence::from(vec![setup]),
        ),
        DataElement::new(tags::BEAM_SEQUENCE, VR::SQ, DataSetSequence::from(items)),
    ]);
    let file = obj
        .with_meta(FileMetaTableBuilder::new().transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN))
        .unwrap();
    file.write_to_file(path).unwrap();
}

/// An HFS plan on frame `frame` with beam 1 `AP` at gantry 0 and beam 2 `LAT` at gantry 90,
/// both about `iso` (LPS mm).
pub fn write_ap_lat_plan(path: &Path, frame: &str, iso: [f64; 3]) {
    let beam = |number, name, gantry| Beam {
        number,
        name,
        gantry,
        couch: 0.0,
        iso,
    };
    write_plan(
        path,
        frame,
        "HFS",
        &[beam(1, "AP", 0.0), beam(2, "LAT", 90.0)],
    );
}
