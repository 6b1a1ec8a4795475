//! A light field of either parameterization (2PP or DPP): the attributes every field shares
//! ([`CommonMeta`], readable from any store before knowing its kind), each kind's full
//! metadata ([`AnyMeta`]) and a loaded field of either kind ([`AnyField`]), chosen by the
//! store's `parameterization` attribute.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::field::{BakeMeta, CtMeta, FieldMeta, Frame, LightField2pp};
use super::field_dpp::{DppFieldMeta, LightFieldDpp};
use super::layout_dpp::DirGrid;
use super::render_2pp::SampleData;
use super::space::ProjectionSpace;
use super::store;
use crate::error::{Error, Result};
use crate::volume::Volume;

/// The attributes every light field has, whatever its parameterization (the names are those
/// of [`FieldMeta`] and [`DppFieldMeta`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CommonMeta {
    /// `"2pp"`, `"dpp"` or `"dpp-equal-area"`.
    pub parameterization: String,
    pub space: ProjectionSpace,
    pub frame: Frame,
    pub total_samples: u64,
    pub sample_type: String,
    /// mm per u16 step (1 for float types).
    pub scale: f32,
    pub ct: CtMeta,
    pub bake: BakeMeta,
}

/// The parameterizations this code renders.
pub const PARAMETERIZATIONS: [&str; 3] = ["2pp", "dpp", "dpp-equal-area"];

/// Reads the shared attributes of a field of any kind (fast); refuses an unknown
/// parameterization.
pub fn read_common_meta(path: &Path) -> Result<CommonMeta> {
    let attrs = store::read_attributes(path)?;
    let meta: CommonMeta = serde_json::from_value(attrs)
        .map_err(|e| Error::format(path, format!("light-field attributes: {e}")))?;
    if !PARAMETERIZATIONS.contains(&meta.parameterization.as_str()) {
        return Err(Error::format(
            path,
            format!(
                "parameterization `{}` is not one of {PARAMETERIZATIONS:?}",
                meta.parameterization
            ),
        ));
    }
    Ok(meta)
}

/// The full metadata of a field of either kind.
#[derive(Clone, Debug, PartialEq)]
pub enum AnyMeta {
    TwoPlane(FieldMeta),
    Dpp(DppFieldMeta),
}

impl AnyMeta {
    /// The shared part.
    pub fn common(&self) -> CommonMeta {
        macro_rules! common {
            ($m:expr) => {
                CommonMeta {
                    parameterization: $m.parameterization.clone(),
                    space: $m.space,
                    frame: $m.frame,
                    total_samples: $m.total_samples,
                    sample_type: $m.sample_type.clone(),
                    scale: $m.scale,
                    ct: $m.ct.clone(),
                    bake: $m.bake.clone(),
                }
            };
        }
        match self {
            AnyMeta::TwoPlane(m) => common!(m),
            AnyMeta::Dpp(m) => common!(m),
        }
    }
}

/// A loaded field of either kind.
pub enum AnyField {
    TwoPlane(LightField2pp),
    Dpp(LightFieldDpp),
}

impl AnyField {
    /// Opens the field at `path` as the kind its `parameterization` attribute names; with `ct`,
    /// refuses it unless it was baked from that exact CT.
    pub fn open(path: &Path, ct: Option<&Volume>) -> Result<Self> {
        let common = read_common_meta(path)?;
        if DirGrid::from_parameterization(&common.parameterization).is_some() {
            Ok(AnyField::Dpp(LightFieldDpp::open(path, ct)?))
        } else {
            Ok(AnyField::TwoPlane(LightField2pp::open(path, ct)?))
        }
    }

    /// Its full metadata.
    pub fn meta(&self) -> AnyMeta {
        match self {
            AnyField::TwoPlane(f) => AnyMeta::TwoPlane(f.meta.clone()),
            AnyField::Dpp(f) => AnyMeta::Dpp(f.meta.clone()),
        }
    }

    /// The flat sample array.
    pub fn samples(&self) -> &SampleData {
        match self {
            AnyField::TwoPlane(f) => &f.samples,
            AnyField::Dpp(f) => &f.samples,
        }
    }

    /// Length of the flat sample array (page padding included).
    pub fn total_samples(&self) -> u64 {
        match self {
            AnyField::TwoPlane(f) => f.layout.total_samples,
            AnyField::Dpp(f) => f.layout.total_samples,
        }
    }

    /// Size of the store's files.
    pub fn bytes_on_disk(&self) -> u64 {
        match self {
            AnyField::TwoPlane(f) => f.bytes_on_disk,
            AnyField::Dpp(f) => f.bytes_on_disk,
        }
    }
}
