//! A baked light field as a whole: the metadata pinned in its store (parameterization, space,
//! frame, lattice, sample type, the CT it was baked from, how it was baked) and loading it back
//! with every check that keeps a wrong field from being rendered silently.

use std::path::Path;

use glam::{DMat4, DVec3};
use serde::{Deserialize, Serialize};

use super::layout_2pp::{Slab2ppConfig, Slab2ppLayout, Window};
use super::render_2pp::SampleData;
use super::space::ProjectionSpace;
use super::store::{self, SampleType};
use crate::error::{Error, Result};
use crate::geometry::BeamGeometry;
use crate::gpu::shaders::Sampling;
use crate::render::raymarch::TexelFormat;
use crate::volume::Volume;

/// The light-field frame (= the beam frame it was baked in) relative to the CT.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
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

/// What identifies the CT a field was baked from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CtMeta {
    pub content_hash: String,
    pub dims: [usize; 3],
    pub spacing_mm: [f64; 3],
    /// Column-major 4x4.
    pub world_from_voxel: [f64; 16],
}

impl CtMeta {
    /// Of a volume.
    pub fn of(vol: &Volume) -> Self {
        CtMeta {
            content_hash: vol.content_hash(),
            dims: vol.dims,
            spacing_mm: vol.spacing_mm,
            world_from_voxel: vol.world_from_voxel.to_cols_array(),
        }
    }
}

/// How the samples were made.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BakeMeta {
    pub step_vox: f32,
    pub sampling: String,
    pub texels: String,
}

/// Everything a field depends on, stored as the Zarr group's attributes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldMeta {
    /// `"2pp"`.
    pub parameterization: String,
    pub space: ProjectionSpace,
    pub frame: Frame,
    pub config: Slab2ppConfig,
    pub st_first: [i64; 2],
    pub st_count: [u32; 2],
    pub total_samples: u64,
    pub sample_type: String,
    /// mm per u16 step (1 for float types).
    pub scale: f32,
    pub ct: CtMeta,
    pub bake: BakeMeta,
}

impl FieldMeta {
    /// Metadata of a 2PP bake.
    pub fn for_2pp(
        layout: &Slab2ppLayout,
        frame: &Frame,
        ct: CtMeta,
        sample_type: SampleType,
        scale: f32,
        step_vox: f32,
        sampling: Sampling,
        texels: TexelFormat,
    ) -> Self {
        FieldMeta {
            parameterization: "2pp".into(),
            space: layout.space,
            frame: *frame,
            config: layout.config,
            st_first: layout.st_first,
            st_count: layout.st_count,
            total_samples: layout.total_samples,
            sample_type: sample_type.name().into(),
            scale,
            ct,
            bake: BakeMeta {
                step_vox,
                sampling: format!("{sampling:?}").to_lowercase(),
                texels: texels.name().into(),
            },
        }
    }
}

/// Checks that a render request fits a field: the same frame and source distance, a detector
/// whose pixel rays stay inside the field `fd`, a pose inside the space. Errors name the bound.
pub fn check_request(
    meta: &FieldMeta,
    geo: &BeamGeometry,
    pose: &crate::geometry::Pose,
) -> Result<()> {
    check_request_in(&meta.space, &meta.frame, geo, pose)
}

/// [`check_request`] for a field of any parameterization: only its space and frame matter.
pub fn check_request_in(
    sp: &ProjectionSpace,
    frame: &Frame,
    geo: &BeamGeometry,
    pose: &crate::geometry::Pose,
) -> Result<()> {
    if (geo.sad_mm - sp.d_si_mm).abs() > 1e-6 {
        return Err(Error::OutsideSpace(format!(
            "SAD {} mm differs from the field's d_si {} mm",
            geo.sad_mm, sp.d_si_mm
        )));
    }
    if !frame.matches(geo) {
        return Err(Error::OutsideSpace(format!(
            "gantry {} deg / isocenter {:?} mm differ from the field's frame (gantry {} deg, isocenter {:?} mm)",
            geo.gantry_deg,
            geo.isocenter_mm.to_array(),
            frame.gantry_deg,
            frame.isocenter_mm
        )));
    }
    // Pixel centres projected to the isocenter plane must lie in the field rectangle.
    let (p00, cs, rs) = geo.detector_grid_in_beam();
    let mag = geo.sad_mm / geo.sid_mm;
    let d = &geo.detector;
    for (r, c) in [
        (0.0, 0.0),
        (0.0, d.cols as f64 - 1.0),
        (d.rows as f64 - 1.0, 0.0),
        (d.rows as f64 - 1.0, d.cols as f64 - 1.0),
    ] {
        let p = (p00 + cs * c + rs * r) * mag;
        for a in 0..2 {
            let half = sp.field_mm[a] * 0.5;
            if p[a].abs() > half + 1e-9 {
                return Err(Error::OutsideSpace(format!(
                    "detector pixel ({r}, {c}) looks through {:.3} mm at the isocenter along {}, beyond the field's +-{half} mm",
                    p[a],
                    ["x", "y"][a]
                )));
            }
        }
    }
    sp.check_pose(pose).map_err(|v| Error::OutsideSpace(v.0))
}

/// A loaded 2PP field: metadata, layout and samples, ready to upload or render on the CPU.
pub struct LightField2pp {
    pub meta: FieldMeta,
    pub layout: Slab2ppLayout,
    pub samples: SampleData,
    pub bytes_on_disk: u64,
}

/// Reads only the metadata of a field (fast).
pub fn read_meta(path: &Path) -> Result<FieldMeta> {
    let attrs = store::read_attributes(path)?;
    // Another parameterization's attributes would fail below on a missing 2PP field: name it.
    match attrs.get("parameterization").and_then(|v| v.as_str()) {
        Some("2pp") => {}
        p => {
            return Err(Error::format(
                path,
                format!(
                    "parameterization `{}` is not a 2PP light field",
                    p.unwrap_or("(none)")
                ),
            ))
        }
    }
    serde_json::from_value(attrs)
        .map_err(|e| Error::format(path, format!("light-field attributes: {e}")))
}

/// Refuses a field baked from another CT than `ct` (when given).
pub fn check_ct(path: &Path, baked_hash: &str, ct: Option<&Volume>) -> Result<()> {
    if let Some(vol) = ct {
        let hash = vol.content_hash();
        if hash != baked_hash {
            return Err(Error::format(
                path,
                format!(
                    "baked from a CT with content hash {baked_hash}, but the CT given hashes to {hash}: \
                     re-bake the field for this CT"
                ),
            ));
        }
    }
    Ok(())
}

/// The windows of a stored field, checked: `n_windows` of them, in increasing offset order,
/// inside `total_samples`, with lattice origins that fit the GPU's i32.
pub fn decode_windows(
    path: &Path,
    stored: &store::StoredField,
    n_windows: usize,
    total_samples: u64,
) -> Result<Vec<Window>> {
    if stored.windows.len() != n_windows {
        return Err(Error::format(
            path,
            format!(
                "{} windows stored, {n_windows} expected from the attributes",
                stored.windows.len()
            ),
        ));
    }
    let mut windows = Vec::with_capacity(stored.windows.len());
    let mut prev_end = 0u64;
    for (n, w) in stored.windows.iter().enumerate() {
        let [offset, u0, v0, nu, nv] = *w;
        let ok = offset >= 0
            && nu >= 0
            && nv >= 0
            && (offset as u64) >= prev_end
            && (offset + nu * nv) as u64 <= total_samples
            && i32::try_from(u0).is_ok()
            && i32::try_from(v0).is_ok();
        if !ok {
            return Err(Error::format(
                path,
                format!("window {n} is malformed: {w:?}"),
            ));
        }
        let win = Window {
            offset: offset as u64,
            u0: u0 as i32,
            v0: v0 as i32,
            nu: nu as u32,
            nv: nv as u32,
        };
        prev_end = win.offset + win.len();
        windows.push(win);
    }
    Ok(windows)
}

/// The samples of a stored field, checked against the attributes' sample type and count.
pub fn decode_samples(
    path: &Path,
    stored: &store::StoredField,
    sample_type: &str,
    scale: f32,
    total_samples: u64,
) -> Result<SampleData> {
    if stored.sample_type.name() != sample_type {
        return Err(Error::format(
            path,
            "sample type differs between attributes and array",
        ));
    }
    let samples = SampleData::from_le_bytes(stored.sample_type, &stored.samples, scale);
    if samples.len() as u64 != total_samples {
        return Err(Error::format(
            path,
            format!("{} samples stored, {total_samples} expected", samples.len()),
        ));
    }
    Ok(samples)
}

impl LightField2pp {
    /// Opens a field; with `ct`, refuses it unless it was baked from that exact CT.
    pub fn open(path: &Path, ct: Option<&Volume>) -> Result<Self> {
        let meta = read_meta(path)?;
        if meta.parameterization != "2pp" {
            return Err(Error::format(
                path,
                format!(
                    "parameterization `{}` is not a 2PP light field",
                    meta.parameterization
                ),
            ));
        }
        check_ct(path, &meta.ct.content_hash, ct)?;
        let stored = store::open(path)?;
        let n_windows = meta.st_count[0] as usize * meta.st_count[1] as usize;
        let windows = decode_windows(path, &stored, n_windows, meta.total_samples)?;
        let samples = decode_samples(
            path,
            &stored,
            &meta.sample_type,
            meta.scale,
            meta.total_samples,
        )?;
        let layout = Slab2ppLayout {
            space: meta.space,
            config: meta.config,
            st_first: meta.st_first,
            st_count: meta.st_count,
            windows,
            total_samples: meta.total_samples,
            source_box: meta.space.source_box(),
            field_box: meta.space.field_box(),
            sigma: meta.space.sigma(),
        };
        Ok(LightField2pp {
            meta,
            layout,
            samples,
            bytes_on_disk: stored.bytes_on_disk,
        })
    }
}
