//! DRRs as DICOM RT Images (RT Image Storage, PS3.3 A.17): `--out drr.dcm` and the service's
//! `format: "dcm"`.
//!
//! Geometry, in the terms of the RT Image module (C.8.8.2): `RTImagePlane` NORMAL;
//! `RTImageSID` and `RadiationMachineSAD` (mm); `ImagePlanePixelSpacing` = the detector pitch
//! (row spacing first, as DICOM orders it); `XRayImageReceptorTranslation` = (principal offset
//! x, y, SAD - SID): the receptor's centre in the IEC gantry system; `RTImagePosition` = the centre
//! of the first (top-left) pixel in the IEC image-receptor system (x to the image's right, y up);
//! `GantryAngle`, and from a plan `BeamLimitingDeviceAngle`, `ReferencedBeamNumber` and the
//! plan's `ReferencedRTPlanSequence`. With a DICOM CT the image shares its Study, its
//! FrameOfReference and its patient; otherwise each is new.
//!
//! Pixels: RT Image allows no float pixel data, so values are stored as unsigned 16-bit with
//! `RescaleSlope` / `RescaleIntercept` mapping them back: `v = slope * q + intercept`, the range
//! of the image spread over 0..65535 (the error of a pixel is at most `slope / 2`, e.g. 0.004 mm
//! for a 500 mm WEPL range). A pixel that is NaN or infinite is refused.

use std::path::Path;

use dicom_core::value::{DataSetSequence, PrimitiveValue};
use dicom_core::{DataElement, Tag, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{FileMetaTableBuilder, InMemDicomObject};

use super::plan::PlanBeam;
use super::CtRefs;
use crate::error::{Error, Result};
use crate::geometry::{BeamGeometry, Pose};
use crate::output::write_atomic;
use crate::volume::dicom::{ds, ds_multi, uid_root};

/// What an RT Image says besides its pixels.
#[derive(Clone, Copy, Debug)]
pub struct RtImageInfo<'a> {
    pub geo: &'a BeamGeometry,
    /// The patient pose the DRR shows (beam frame): written in ImageComments.
    pub pose: Pose,
    /// The pixel quantity (`line-integral`, `wepl`, `intensity`) and its unit, for the
    /// description and the pixel-intensity relationship.
    pub quantity: &'a str,
    /// The beam the geometry came from, if any.
    pub beam: Option<&'a PlanBeam>,
    /// The CT's DICOM identity, if it was a DICOM series.
    pub ct: Option<&'a CtRefs>,
    /// How the DRR was rendered (`raymarch`, `exact`, `light field`...).
    pub method: &'a str,
}

/// The rescale that maps `data` onto 0..=65535: `(slope, intercept)` as written (after their
/// decimal-string rounding, so that the quantization uses exactly the stored values).
pub fn rescale_of(data: &[f32]) -> Result<(f64, f64)> {
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(Error::param(
            "image",
            format!(
                "pixel {i} is {}: an RT Image holds finite values only (was the pose outside the \
                 light field?)",
                data[i]
            ),
        ));
    }
    let (lo, hi) = data
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v as f64), b.max(v as f64))
        });
    if data.is_empty() {
        return Err(Error::param("image", "no pixels"));
    }
    // A value as its decimal string stores it.
    let stored = |v: f64| -> f64 { ds(v).parse().expect("ds writes a number") };
    let intercept = stored(lo);
    // The slope is rounded up so that the top of the range still fits 65535.
    let mut slope = if hi > lo {
        stored((hi - intercept) / 65535.0)
    } else {
        1.0
    };
    // Rounded up in steps larger than the decimal string's precision (~1e-9 relative at worst).
    for _ in 0..1000 {
        if intercept + slope * 65535.0 >= hi {
            break;
        }
        slope = stored(slope * (1.0 + 1e-7));
    }
    if slope <= 0.0 || !slope.is_finite() || intercept + slope * 65535.0 < hi {
        return Err(Error::param(
            "image",
            format!("value range [{lo}, {hi}] cannot be rescaled to 16 bits"),
        ));
    }
    Ok((slope, intercept))
}

/// The pixel-intensity relationship of a quantity: `(LOG, -1)` for line integrals and WEPL
/// (higher values, less intensity), `(LIN, +1)` for an intensity.
fn intensity_relationship(quantity: &str) -> (&'static str, i16) {
    if quantity.starts_with("intensity") {
        ("LIN", 1)
    } else {
        ("LOG", -1)
    }
}

fn strs(values: &[&str]) -> PrimitiveValue {
    PrimitiveValue::Strs(values.iter().map(|s| s.to_string()).collect())
}

/// The encoded RT Image file (DICOM Part 10, Explicit VR Little Endian) of one DRR.
pub fn rt_image_bytes(data: &[f32], info: &RtImageInfo) -> Result<Vec<u8>> {
    let d = &info.geo.detector;
    let (cols, rows) = (d.cols as usize, d.rows as usize);
    crate::output::check_len(data, cols, rows)?;
    if cols > u16::MAX as usize || rows > u16::MAX as usize {
        return Err(Error::param(
            "image",
            format!("{cols}x{rows} pixels: DICOM Rows/Columns are 16-bit"),
        ));
    }
    let (slope, intercept) = rescale_of(data)?;
    let mut pixels = Vec::with_capacity(data.len() * 2);
    for &v in data {
        let q = ((v as f64 - intercept) / slope).round().clamp(0.0, 65535.0) as u16;
        pixels.extend_from_slice(&q.to_le_bytes());
    }
    let ids = Identity::of(info);
    let mut elems = identity_elements(info, &ids);
    elems.extend(image_elements(info, slope, intercept));
    elems.extend(geometry_elements(info));
    if let Some(b) = info.beam {
        elems.extend(beam_elements(b));
    }
    elems.push(DataElement::new(
        tags::PIXEL_DATA,
        VR::OW,
        PrimitiveValue::from(pixels),
    ));
    let file = InMemDicomObject::from_element_iter(elems)
        .with_meta(
            FileMetaTableBuilder::new()
                .transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN)
                .media_storage_sop_class_uid(uids::RT_IMAGE_STORAGE)
                .media_storage_sop_instance_uid(&ids.instance),
        )
        .map_err(|e| Error::param("image", format!("cannot build the DICOM file meta: {e}")))?;
    let mut bytes = Vec::with_capacity(data.len() * 2 + 4096);
    file.write_all(&mut bytes)
        .map_err(|e| Error::param("image", format!("cannot encode the RT Image: {e}")))?;
    Ok(bytes)
}

/// A text element.
fn st(tag: Tag, vr: VR, v: &str) -> DataElement<InMemDicomObject> {
    DataElement::new(tag, vr, PrimitiveValue::from(v))
}

/// An unsigned short element.
fn us(tag: Tag, v: u16) -> DataElement<InMemDicomObject> {
    DataElement::new(tag, VR::US, PrimitiveValue::from(v))
}

/// A decimal-string element of several values.
fn dss(tag: Tag, v: &[f64]) -> DataElement<InMemDicomObject> {
    DataElement::new(tag, VR::DS, ds_multi(v))
}

/// The file's UIDs: the CT's study and frame of reference (else the plan's, else new ones), a
/// new series and instance.
struct Identity {
    study: String,
    frame: String,
    series: String,
    instance: String,
}

impl Identity {
    fn of(info: &RtImageInfo) -> Self {
        let root = uid_root();
        let (ct, beam) = (info.ct, info.beam);
        let from_ct = |f: fn(&CtRefs) -> &Option<String>| ct.and_then(|c| f(c).clone());
        let study = from_ct(|c| &c.study_instance_uid)
            .or_else(|| beam.and_then(|b| b.study_instance_uid.clone()))
            .unwrap_or_else(|| format!("{root}.1"));
        let frame = from_ct(|c| &c.frame_of_reference_uid)
            .or_else(|| beam.and_then(|b| b.frame_of_reference_uid.clone()))
            .unwrap_or_else(|| format!("{root}.3"));
        Identity {
            study,
            frame,
            series: format!("{root}.2"),
            instance: format!("{root}.4"),
        }
    }
}

/// The patient, study, series and instance modules: who and when, and how it was made.
fn identity_elements(info: &RtImageInfo, ids: &Identity) -> Vec<DataElement<InMemDicomObject>> {
    let geo = info.geo;
    let ct_text =
        |f: fn(&CtRefs) -> &Option<String>| info.ct.and_then(|c| f(c).clone()).unwrap_or_default();
    let now = now_da_tm();
    let ds_list = |v: &[f64]| v.iter().map(|v| ds(*v)).collect::<Vec<_>>().join(",");
    let comments = format!(
        "lfdrr {} DRR ({}); quantity {}; pose rx,ry,rz,tx,ty,tz = {} deg/mm (beam frame); \
         isocenter {} mm (LPS)",
        env!("CARGO_PKG_VERSION"),
        info.method,
        info.quantity,
        ds_list(&info.pose.to_array()),
        ds_list(&geo.isocenter_mm.to_array())
    );
    vec![
        st(tags::SPECIFIC_CHARACTER_SET, VR::CS, "ISO_IR 192"),
        DataElement::new(
            tags::IMAGE_TYPE,
            VR::CS,
            strs(&["DERIVED", "SECONDARY", "DRR"]),
        ),
        st(tags::SOP_CLASS_UID, VR::UI, uids::RT_IMAGE_STORAGE),
        st(tags::SOP_INSTANCE_UID, VR::UI, &ids.instance),
        st(tags::STUDY_DATE, VR::DA, &now.0),
        st(tags::STUDY_TIME, VR::TM, &now.1),
        st(tags::CONTENT_DATE, VR::DA, &now.0),
        st(tags::CONTENT_TIME, VR::TM, &now.1),
        st(tags::ACCESSION_NUMBER, VR::SH, ""),
        st(tags::MODALITY, VR::CS, "RTIMAGE"),
        st(tags::CONVERSION_TYPE, VR::CS, "WSD"),
        st(tags::MANUFACTURER, VR::LO, "lfdrr"),
        st(tags::REFERRING_PHYSICIAN_NAME, VR::PN, ""),
        st(tags::IMAGE_COMMENTS, VR::LT, &comments),
        st(tags::PATIENT_NAME, VR::PN, &ct_text(|c| &c.patient_name)),
        st(tags::PATIENT_ID, VR::LO, &ct_text(|c| &c.patient_id)),
        st(tags::PATIENT_BIRTH_DATE, VR::DA, ""),
        st(tags::PATIENT_SEX, VR::CS, ""),
        st(tags::SOFTWARE_VERSIONS, VR::LO, env!("CARGO_PKG_VERSION")),
        st(tags::STUDY_INSTANCE_UID, VR::UI, &ids.study),
        st(tags::SERIES_INSTANCE_UID, VR::UI, &ids.series),
        st(tags::STUDY_ID, VR::SH, &ct_text(|c| &c.study_id)),
        st(tags::SERIES_NUMBER, VR::IS, "1"),
        st(tags::OPERATORS_NAME, VR::PN, ""),
        st(tags::INSTANCE_NUMBER, VR::IS, "1"),
        st(tags::PATIENT_ORIENTATION, VR::CS, ""),
        st(tags::FRAME_OF_REFERENCE_UID, VR::UI, &ids.frame),
        st(tags::POSITION_REFERENCE_INDICATOR, VR::LO, ""),
    ]
}

/// The image pixel module and the pixels' meaning (rescale, intensity relationship, label).
fn image_elements(
    info: &RtImageInfo,
    slope: f64,
    intercept: f64,
) -> Vec<DataElement<InMemDicomObject>> {
    let d = &info.geo.detector;
    let label = match info.beam {
        Some(b) => format!("DRR {}", b.label()),
        None => format!("DRR G{}", ds(info.geo.gantry_deg)),
    };
    let label: String = label.chars().take(16).collect();
    let (rel, sign) = intensity_relationship(info.quantity);
    vec![
        us(tags::SAMPLES_PER_PIXEL, 1),
        st(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"),
        us(tags::ROWS, d.rows as u16),
        us(tags::COLUMNS, d.cols as u16),
        us(tags::BITS_ALLOCATED, 16),
        us(tags::BITS_STORED, 16),
        us(tags::HIGH_BIT, 15),
        us(tags::PIXEL_REPRESENTATION, 0),
        st(tags::PIXEL_INTENSITY_RELATIONSHIP, VR::CS, rel),
        DataElement::new(
            tags::PIXEL_INTENSITY_RELATIONSHIP_SIGN,
            VR::SS,
            PrimitiveValue::from(sign),
        ),
        st(tags::RESCALE_INTERCEPT, VR::DS, &ds(intercept)),
        st(tags::RESCALE_SLOPE, VR::DS, &ds(slope)),
        st(tags::RESCALE_TYPE, VR::LO, "US"),
        st(tags::RT_IMAGE_LABEL, VR::SH, &label),
        st(
            tags::RT_IMAGE_DESCRIPTION,
            VR::ST,
            &format!("Digitally reconstructed radiograph ({})", info.quantity),
        ),
    ]
}

/// The RT Image module's geometry: receptor translation, pixel spacing, the first pixel's
/// position, the machine's SAD, the SID and the gantry angle.
fn geometry_elements(info: &RtImageInfo) -> Vec<DataElement<InMemDicomObject>> {
    let geo = info.geo;
    let d = &geo.detector;
    let (cols, rows) = (d.cols as f64, d.rows as f64);
    let first_pixel = [
        d.principal_offset_mm[0] - (cols - 1.0) * 0.5 * d.pitch_mm[0],
        d.principal_offset_mm[1] + (rows - 1.0) * 0.5 * d.pitch_mm[1],
    ];
    // RTImagePosition is relative to the receptor's origin (its centre), which the translation
    // moves off the beam axis.
    let rt_image_position = [
        first_pixel[0] - d.principal_offset_mm[0],
        first_pixel[1] - d.principal_offset_mm[1],
    ];
    let machine = info.beam.and_then(|b| b.treatment_machine.clone());
    vec![
        st(tags::RT_IMAGE_PLANE, VR::CS, "NORMAL"),
        dss(
            tags::X_RAY_IMAGE_RECEPTOR_TRANSLATION,
            &[
                d.principal_offset_mm[0],
                d.principal_offset_mm[1],
                geo.sad_mm - geo.sid_mm,
            ],
        ),
        st(tags::X_RAY_IMAGE_RECEPTOR_ANGLE, VR::DS, "0"),
        dss(
            tags::IMAGE_PLANE_PIXEL_SPACING,
            &[d.pitch_mm[1], d.pitch_mm[0]],
        ),
        dss(tags::RT_IMAGE_POSITION, &rt_image_position),
        st(
            tags::RADIATION_MACHINE_NAME,
            VR::SH,
            &machine.unwrap_or_default(),
        ),
        st(tags::PRIMARY_DOSIMETER_UNIT, VR::CS, ""),
        st(tags::RADIATION_MACHINE_SAD, VR::DS, &ds(geo.sad_mm)),
        st(tags::RT_IMAGE_SID, VR::DS, &ds(geo.sid_mm)),
        st(
            tags::GANTRY_ANGLE,
            VR::DS,
            &ds(geo.gantry_deg.rem_euclid(360.0)),
        ),
    ]
}

/// The plan beam's references: collimator and couch angles, beam number, the RT Plan.
fn beam_elements(b: &PlanBeam) -> Vec<DataElement<InMemDicomObject>> {
    let mut elems = vec![
        st(
            tags::BEAM_LIMITING_DEVICE_ANGLE,
            VR::DS,
            &ds(b.collimator_deg.rem_euclid(360.0)),
        ),
        st(tags::PATIENT_SUPPORT_ANGLE, VR::DS, "0"),
        st(
            tags::REFERENCED_BEAM_NUMBER,
            VR::IS,
            &b.beam_number.to_string(),
        ),
    ];
    if !b.plan_sop_instance_uid.is_empty() {
        let item = InMemDicomObject::from_element_iter([
            st(
                tags::REFERENCED_SOP_CLASS_UID,
                VR::UI,
                uids::RT_PLAN_STORAGE,
            ),
            st(
                tags::REFERENCED_SOP_INSTANCE_UID,
                VR::UI,
                &b.plan_sop_instance_uid,
            ),
        ]);
        elems.push(DataElement::new(
            tags::REFERENCED_RT_PLAN_SEQUENCE,
            VR::SQ,
            DataSetSequence::from(vec![item]),
        ));
    }
    elems
}

/// Writes one DRR as an RT Image at `path` (atomically).
pub fn write_rt_image(path: &Path, data: &[f32], info: &RtImageInfo) -> Result<()> {
    write_atomic(path, &rt_image_bytes(data, info)?)
}

/// Today's date and time (UTC) as DICOM DA and TM strings.
fn now_da_tm() -> (String, String) {
    let now = chrono::Utc::now();
    (
        now.format("%Y%m%d").to_string(),
        now.format("%H%M%S").to_string(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rescale_covers_the_range_and_refuses_nan() {
        let data = [0.0f32, 123.456, 500.0, -3.5];
        let (s, i) = rescale_of(&data).unwrap();
        assert_eq!(i, -3.5);
        assert!(i + s * 65535.0 >= 500.0);
        for v in data {
            let q = ((v as f64 - i) / s).round();
            assert!((0.0..=65535.0).contains(&q));
            assert!((q * s + i - v as f64).abs() <= s / 2.0 + 1e-9);
        }
        // Ranges whose slope rounds down in its decimal string (a fixed-step round-up would
        // loop for ever on them).
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..2000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let lo = (x % 10_000) as f32 * 0.0137 - 50.0;
            let hi = lo + (x >> 40) as f32 * 1e-4 + 1e-3;
            let (s, i) = rescale_of(&[lo, hi]).unwrap();
            assert!(i + s * 65535.0 >= hi as f64, "[{lo}, {hi}]: {s} {i}");
            assert!(s <= (hi as f64 - i) / 65535.0 * 1.001, "[{lo}, {hi}]: {s}");
        }
        assert!(rescale_of(&[1.0, f32::NAN]).is_err());
        assert_eq!(rescale_of(&[7.0, 7.0]).unwrap(), (1.0, 7.0));
    }

    #[test]
    fn civil_date_is_plausible() {
        let (d, t) = now_da_tm();
        assert_eq!(d.len(), 8);
        assert!(d.as_str() >= "20250101", "{d}");
        assert_eq!(t.len(), 6);
    }
}
