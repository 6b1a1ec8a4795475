//! The CT volume (`Volume`: HU as f32 on a regular grid placed in LPS millimetres) and its readers.
//!
//! Every reader converts its format's own geometry to one convention: voxel centre `(i, j, k)`
//! (i fastest in memory) sits at `world_from_voxel * (i, j, k, 1)` in DICOM patient coordinates
//! (LPS: +x left, +y posterior, +z superior), millimetres.

pub mod dicom;
pub mod labels;
pub mod metaimage;
pub mod nifti;
pub mod phantom;

use std::path::{Path, PathBuf};

use glam::{DMat3, DMat4, DVec3};

use crate::error::{Error, Result};
use crate::physics::{BoneFraction, HuCalibration};

/// Largest |HU| accepted: far beyond metal (~30000 on extended-scale CTs), short of f32 overflow
/// in any line integral.
pub const HU_LIMIT: f32 = 1.0e6;

/// A CT scan: Hounsfield units on a regular grid.
#[derive(Clone, Debug)]
pub struct Volume {
    /// Voxels along i, j, k (i fastest in `hu`).
    pub dims: [usize; 3],
    /// Spacing along i, j, k in mm (all > 0).
    pub spacing_mm: [f64; 3],
    /// Voxel index (i, j, k) -> LPS mm, including the direction cosines and the spacing.
    pub world_from_voxel: DMat4,
    /// Hounsfield units, `hu[i + nx * (j + ny * k)]`.
    pub hu: Vec<f32>,
    /// Where it was read from, for error messages.
    pub source: Option<PathBuf>,
    /// How its HU become the density the renderers integrate ([`Volume::density`]).
    pub calibration: HuCalibration,
    /// How that density splits into water and bone, for a beam through two materials.
    pub bone_fraction: BoneFraction,
}

impl Volume {
    /// This volume with its density averaged over `n x n` in-plane voxel blocks (written back as the HU
    /// whose water-equivalent density is the average, so the result is calibrated `Water`); the
    /// block centres keep the geometry exact.
    pub fn averaged_in_plane(&self, n: usize) -> Result<Volume> {
        let vol = self;
        if n <= 1 {
            return Ok(vol.clone());
        }
        let [nx, ny, nz] = vol.dims;
        let dims = [nx / n, ny / n, nz];
        if dims[0] == 0 || dims[1] == 0 {
            let reason = format!("{n}: the CT has only {nx}x{ny} voxels in-plane");
            return Err(Error::param("downsample", reason));
        }
        let mut hu = vec![0.0f32; dims[0] * dims[1] * nz];
        for k in 0..nz {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let mut acc = 0.0f64;
                    for dj in 0..n {
                        for di in 0..n {
                            acc += vol.density(vol.at(i * n + di, j * n + dj, k)) as f64;
                        }
                    }
                    let d = acc / (n * n) as f64;
                    hu[i + dims[0] * (j + dims[1] * k)] = ((d - 1.0) * 1000.0) as f32;
                }
            }
        }
        let half = (n as f64 - 1.0) * 0.5;
        let m = vol.world_from_voxel;
        let world_from_voxel = DMat4::from_cols(
            m.x_axis * n as f64,
            m.y_axis * n as f64,
            m.z_axis,
            m.transform_point3(DVec3::new(half, half, 0.0)).extend(1.0),
        );
        let out = Volume {
            dims,
            spacing_mm: [
                vol.spacing_mm[0] * n as f64,
                vol.spacing_mm[1] * n as f64,
                vol.spacing_mm[2],
            ],
            world_from_voxel,
            hu,
            source: vol.source.clone(),
            calibration: HuCalibration::Water,
            bone_fraction: Default::default(),
        };
        out.validate()?;
        Ok(out)
    }

    /// Builds a volume from an origin (LPS mm of voxel (0,0,0)), direction cosines (columns are the
    /// LPS unit vectors of the i, j, k axes) and spacing, then validates it.
    pub fn new(
        dims: [usize; 3],
        spacing_mm: [f64; 3],
        origin_mm: DVec3,
        direction: DMat3,
        hu: Vec<f32>,
        source: Option<PathBuf>,
    ) -> Result<Self> {
        let scaled = DMat3::from_cols(
            direction.x_axis * spacing_mm[0],
            direction.y_axis * spacing_mm[1],
            direction.z_axis * spacing_mm[2],
        );
        let v = Volume {
            dims,
            spacing_mm,
            world_from_voxel: DMat4::from_mat3_translation(scaled, origin_mm),
            hu,
            source,
            calibration: HuCalibration::Water,
            bone_fraction: BoneFraction::default(),
        };
        v.validate()?;
        Ok(v)
    }

    fn invalid(&self, reason: impl Into<String>) -> Error {
        Error::InvalidVolume {
            path: self.source.clone(),
            reason: reason.into(),
        }
    }

    /// Checks dims, spacing, geometry and voxel values; names the first problem found.
    pub fn validate(&self) -> Result<()> {
        if self.dims.contains(&0) {
            return Err(self.invalid(format!("a dimension is 0: {:?}", self.dims)));
        }
        let n = self.dims[0]
            .checked_mul(self.dims[1])
            .and_then(|v| v.checked_mul(self.dims[2]))
            .ok_or_else(|| self.invalid(format!("dimensions overflow: {:?}", self.dims)))?;
        if self.hu.len() != n {
            return Err(self.invalid(format!(
                "{} voxel values for dims {:?} ({} expected)",
                self.hu.len(),
                self.dims,
                n
            )));
        }
        for (axis, s) in self.spacing_mm.iter().enumerate() {
            if !s.is_finite() || *s <= 0.0 {
                return Err(self.invalid(format!(
                    "spacing along axis {axis} is {s} mm (must be finite and > 0)"
                )));
            }
        }
        let m = self.world_from_voxel;
        if !m.to_cols_array().iter().all(|v| v.is_finite()) {
            return Err(self.invalid("world_from_voxel has non-finite entries"));
        }
        let det = DMat3::from_mat4(m).determinant();
        if det.abs() < 1e-12 {
            return Err(self.invalid("world_from_voxel is singular (degenerate direction cosines)"));
        }
        if let Some(idx) = self.hu.iter().position(|v| !v.is_finite()) {
            let (i, j, k) = self.unravel(idx);
            return Err(self.invalid(format!(
                "voxel ({i}, {j}, {k}) is {} (NaN/inf voxels are refused)",
                self.hu[idx]
            )));
        }
        if let Some(idx) = self.hu.iter().position(|v| v.abs() > HU_LIMIT) {
            let (i, j, k) = self.unravel(idx);
            return Err(self.invalid(format!(
                "voxel ({i}, {j}, {k}) is {} HU, beyond the plausible range +-{HU_LIMIT}                  (is the data scaled or not in HU?)",
                self.hu[idx]
            )));
        }
        Ok(())
    }

    /// Linear index -> (i, j, k).
    pub fn unravel(&self, idx: usize) -> (usize, usize, usize) {
        let [nx, ny, _] = self.dims;
        (idx % nx, (idx / nx) % ny, idx / (nx * ny))
    }

    /// HU at voxel (i, j, k).
    #[inline]
    pub fn at(&self, i: usize, j: usize, k: usize) -> f32 {
        self.hu[i + self.dims[0] * (j + self.dims[1] * k)]
    }

    /// The directions (LPS) of the i, j, k axes: [`Volume::world_from_voxel`]'s columns divided
    /// by the spacing.
    pub fn axis_directions(&self) -> [DVec3; 3] {
        std::array::from_fn(|a| self.world_from_voxel.col(a).truncate() / self.spacing_mm[a])
    }

    /// Inverse of [`Volume::world_from_voxel`].
    pub fn voxel_from_world(&self) -> DMat4 {
        self.world_from_voxel.inverse()
    }

    /// LPS mm of the volume's centre (the centre of the voxel box, the default isocenter).
    pub fn center_mm(&self) -> DVec3 {
        let c = DVec3::from_array(self.dims.map(|d| (d as f64 - 1.0) * 0.5));
        self.world_from_voxel.transform_point3(c)
    }

    /// The 8 corners (LPS mm) of the voxel box `[-0.5, n - 0.5]^3`, which every renderer clips to.
    pub fn box_corners_mm(&self) -> [DVec3; 8] {
        box_corners_mm(self.dims, &self.world_from_voxel)
    }

    /// The density the renderers integrate for `hu` under this volume's calibration.
    #[inline]
    pub fn density(&self, hu: f32) -> f32 {
        self.calibration.density(hu)
    }

    /// This volume under another HU calibration (the voxels and geometry as they are).
    pub fn with_calibration(mut self, calibration: HuCalibration) -> Self {
        self.calibration = calibration;
        self
    }

    /// This volume with another split of its density into water and bone.
    pub fn with_bone_fraction(mut self, bone_fraction: BoneFraction) -> Self {
        self.bone_fraction = bone_fraction;
        self
    }

    /// A stable content hash (FNV-1a 64 over dims, geometry and voxel bits), hex; light fields pin it.
    pub fn content_hash(&self) -> String {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut feed = |bytes: &[u8]| {
            for b in bytes {
                h ^= *b as u64;
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        for d in self.dims {
            feed(&(d as u64).to_le_bytes());
        }
        for v in self.world_from_voxel.to_cols_array() {
            feed(&v.to_le_bytes());
        }
        feed(bytemuck::cast_slice(&self.hu));
        format!("{h:016x}")
    }
}

/// The 8 corners (LPS mm) of the voxel box `[-0.5, n - 0.5]^3` of a grid of `dims` voxels placed
/// by `world_from_voxel` (a [`Volume`]'s, or a light field's CT as its metadata records it).
/// Corner n: bit a of n picks the low or high face on axis a, so corners 0 and 7 span the
/// diagonal (`bake::wepl_upper_bound`).
pub fn box_corners_mm(dims: [usize; 3], world_from_voxel: &DMat4) -> [DVec3; 8] {
    std::array::from_fn(|n| {
        let at = |a: usize| {
            if n >> a & 1 == 0 {
                -0.5
            } else {
                dims[a] as f64 - 0.5
            }
        };
        world_from_voxel.transform_point3(DVec3::new(at(0), at(1), at(2)))
    })
}

/// Reads a CT from a path, choosing the reader by extension (`.nii`, `.nii.gz`, `.mha`, `.mhd`) or,
/// for a directory, as a DICOM series.
pub fn load(path: &Path) -> Result<Volume> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if path.is_dir() {
        dicom::read_series(path)
    } else if !path.exists() {
        Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory"),
        ))
    } else if name.ends_with(".nii") || name.ends_with(".nii.gz") {
        nifti::read(path)
    } else if name.ends_with(".mha") || name.ends_with(".mhd") {
        metaimage::read(path)
    } else {
        Err(Error::format(
            path,
            "unknown CT format: expected .nii, .nii.gz, .mha, .mhd or a DICOM series directory",
        ))
    }
}
