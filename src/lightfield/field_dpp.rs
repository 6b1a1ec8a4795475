//! A baked DPP light field as a whole: the metadata pinned in its store (parameterization
//! `"dpp"` or `"dpp-equal-area"`, space, frame, direction lattice, plane, resolutions, sample
//! type, the CT it was baked from, how it was baked) and loading it back with the same checks as
//! a 2PP field (`field.rs`): the CT's content hash, the sample type, every window, the sample
//! count. The store itself (windows, blocks, paged samples) is the 2PP's.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::field::{check_ct, decode_samples, decode_windows, BakeMeta, CtMeta, Frame};
use super::layout_dpp::{DirGrid, DppConfig, DppLayout, PLANE_Z_MM};
use super::render_2pp::SampleData;
use super::space::ProjectionSpace;
use super::store::{self, SampleType};
use crate::error::{Error, Result};
use crate::gpu::shaders::Sampling;
use crate::render::raymarch::TexelFormat;
use crate::volume::Volume;

/// Everything a DPP field depends on, stored as the Zarr group's attributes. The fields shared
/// with the 2PP's [`FieldMeta`](super::field::FieldMeta) have the same names.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DppFieldMeta {
    /// `"dpp"` or `"dpp-equal-area"` (the same as `config.grid`).
    pub parameterization: String,
    pub space: ProjectionSpace,
    pub frame: Frame,
    /// Direction grid, directional step, positional step.
    pub config: DppConfig,
    /// The plane P along z_b, mm (the isocenter: 0).
    pub plane_z_mm: f64,
    /// First global direction lattice index along φ and w, and the direction counts.
    pub dir_first: [i64; 2],
    pub dir_count: [u32; 2],
    pub total_samples: u64,
    pub sample_type: String,
    /// mm per u16 step (1 for float types).
    pub scale: f32,
    pub ct: CtMeta,
    pub bake: BakeMeta,
}

impl DppFieldMeta {
    /// Metadata of a DPP bake.
    pub fn for_dpp(
        layout: &DppLayout,
        frame: &Frame,
        ct: CtMeta,
        sample_type: SampleType,
        scale: f32,
        step_vox: f32,
        sampling: Sampling,
        texels: TexelFormat,
    ) -> Self {
        DppFieldMeta {
            parameterization: layout.config.grid.parameterization().into(),
            space: layout.space,
            frame: *frame,
            config: layout.config,
            plane_z_mm: PLANE_Z_MM,
            dir_first: layout.dir_first,
            dir_count: layout.dir_count,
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

/// A loaded DPP field: metadata, layout and samples, ready to upload or render on the CPU.
pub struct LightFieldDpp {
    pub meta: DppFieldMeta,
    pub layout: DppLayout,
    pub samples: SampleData,
    pub bytes_on_disk: u64,
}

/// Reads only the metadata of a DPP field (fast).
pub fn read_meta_dpp(path: &Path) -> Result<DppFieldMeta> {
    let attrs = store::read_attributes(path)?;
    let p = attrs
        .get("parameterization")
        .and_then(|v| v.as_str())
        .unwrap_or("(none)");
    if DirGrid::from_parameterization(p).is_none() {
        return Err(Error::format(
            path,
            format!("parameterization `{p}` is not a DPP light field"),
        ));
    }
    serde_json::from_value(attrs)
        .map_err(|e| Error::format(path, format!("DPP light-field attributes: {e}")))
}

impl LightFieldDpp {
    /// Opens a DPP field; with `ct`, refuses it unless it was baked from that exact CT. The
    /// direction lattice is recomputed from the space and config and must match the stored one.
    pub fn open(path: &Path, ct: Option<&Volume>) -> Result<Self> {
        let meta = read_meta_dpp(path)?;
        if meta.parameterization != meta.config.grid.parameterization() {
            return Err(Error::format(
                path,
                format!(
                    "parameterization `{}` disagrees with the direction grid `{}`",
                    meta.parameterization,
                    meta.config.grid.parameterization()
                ),
            ));
        }
        if meta.plane_z_mm != PLANE_Z_MM {
            return Err(Error::format(
                path,
                format!(
                    "plane P at z = {} mm; this code places it at {PLANE_Z_MM} mm",
                    meta.plane_z_mm
                ),
            ));
        }
        check_ct(path, &meta.ct.content_hash, ct)?;
        let stored = store::open(path)?;
        let n_windows = meta.dir_count[0] as usize * meta.dir_count[1] as usize;
        let windows = decode_windows(path, &stored, n_windows, meta.total_samples)?;
        let samples = decode_samples(
            path,
            &stored,
            &meta.sample_type,
            meta.scale,
            meta.total_samples,
        )?;
        let layout = DppLayout::with_windows(&meta.space, meta.config, windows, meta.total_samples)
            .map_err(|e| Error::format(path, format!("DPP layout of the attributes: {e}")))?;
        if layout.dir_first != meta.dir_first || layout.dir_count != meta.dir_count {
            return Err(Error::format(
                path,
                format!(
                    "direction lattice {:?} x {:?} in the attributes, {:?} x {:?} from its \
                     space and config",
                    meta.dir_first, meta.dir_count, layout.dir_first, layout.dir_count
                ),
            ));
        }
        Ok(LightFieldDpp {
            meta,
            layout,
            samples,
            bytes_on_disk: stored.bytes_on_disk,
        })
    }
}
