//! DRR renderers: the exact CPU reference (Siddon/Jacobs, f64) and the GPU ray-march with its
//! CPU twin, behind one [`projector::Projector`] interface that the light fields implement too.
//! All renderers produce path lengths of a density (mm·g/cm³; of the water-equivalent density
//! by default, the WEPL in mm), row-major, row 0 at the top; [`materials`] renders the water
//! and bone parts a beam through two materials needs, and [`crate::physics::Beam`] converts
//! them to the output quantity.

pub mod beam_map;
pub mod exact;
pub mod materials;
pub mod projector;
pub mod raymarch;

use glam::DVec3;

use crate::geometry::RayFanCt;
use crate::physics::{Beam, BoneFraction, Material};
use crate::volume::Volume;

/// The density of every voxel under the volume's HU calibration (water-equivalent,
/// `(1 + HU/1000)+`, by default): what every renderer integrates.
pub fn density_of(vol: &Volume) -> Vec<f32> {
    density_part(vol, DensityPart::Whole)
}

/// What a renderer integrates: the whole density (the water-equivalent model's), or one basis
/// material's part of it (g/cm³), split by the volume's bone-fraction curve of HU
/// ([`Volume::bone_fraction`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DensityPart {
    #[default]
    Whole,
    Of(Material),
}

impl DensityPart {
    /// The part of `density` (at `hu`, whose bone fraction `bone` gives) this integrates.
    #[inline]
    pub fn of(self, hu: f32, density: f32, bone: &BoneFraction) -> f32 {
        match self {
            DensityPart::Whole => density,
            DensityPart::Of(Material::Water) => density * (1.0 - bone.at(hu)),
            DensityPart::Of(Material::Bone) => density * bone.at(hu),
        }
    }

    /// The parts a beam needs: the whole density for the water-equivalent model, else water's
    /// and bone's.
    pub fn for_beam(beam: &Beam) -> Vec<DensityPart> {
        if beam.two_materials() {
            Material::ALL.map(DensityPart::Of).to_vec()
        } else {
            vec![DensityPart::Whole]
        }
    }
}

/// `part` of the density of every voxel of `vol`.
pub fn density_part(vol: &Volume, part: DensityPart) -> Vec<f32> {
    use rayon::prelude::*;
    vol.hu
        .par_iter()
        .map(|&h| part.of(h, vol.density(h), &vol.bone_fraction))
        .collect()
}

/// One ray in continuous voxel-index coordinates: `p(t) = origin + t * dir`, `t = 0` at the source
/// and `t = 1` at the pixel centre; `mm_per_t` converts a `t` interval to mm.
#[derive(Clone, Copy, Debug)]
pub struct VoxelRay {
    pub origin: DVec3,
    pub dir: DVec3,
    pub mm_per_t: f64,
}

/// The voxel-space ray of pixel (row, col) of `fan`.
pub fn voxel_ray(
    vol_voxel_from_world: &glam::DMat4,
    fan: &RayFanCt,
    row: u32,
    col: u32,
) -> VoxelRay {
    let pix = fan.pixel_mm(row as f64, col as f64);
    let d_world = pix - fan.source_mm;
    VoxelRay {
        origin: vol_voxel_from_world.transform_point3(fan.source_mm),
        dir: vol_voxel_from_world.transform_vector3(d_world),
        mm_per_t: d_world.length(),
    }
}

/// Clips the infinite line `origin + t dir` to the voxel box `[-0.5, n - 0.5]^3` (slab test);
/// `None` when it misses or only touches it. Axes with `dir == 0` constrain by position alone
/// (half-open: a line exactly on the lower face is inside, on the upper face outside).
pub fn clip_to_box(origin: DVec3, dir: DVec3, dims: [usize; 3]) -> Option<(f64, f64)> {
    let mut t0 = f64::NEG_INFINITY;
    let mut t1 = f64::INFINITY;
    for a in 0..3 {
        let lo = -0.5;
        let hi = dims[a] as f64 - 0.5;
        let (o, d) = (origin[a], dir[a]);
        if d == 0.0 {
            if o < lo || o >= hi {
                return None;
            }
        } else {
            let ta = (lo - o) / d;
            let tb = (hi - o) / d;
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
    }
    (t1 > t0 && t0.is_finite() && t1.is_finite()).then_some((t0, t1))
}

/// Refuses a fan whose source or detector lies inside the CT's box, or has part of the box
/// behind it: every renderer integrates the whole line through the box, so tissue behind the
/// source or beyond the detector would be counted. Checked at the box's 8 corners along the
/// beam axis: each must lie strictly between the source's plane and the detector's.
pub fn check_fan_clear_of_box(vol: &Volume, fan: &RayFanCt) -> crate::Result<()> {
    check_fan_clear_of(&vol.box_corners_mm(), fan)
}

/// [`check_fan_clear_of_box`] for a CT box given by its corners (LPS mm): a light field's CT,
/// known by its metadata ([`crate::lightfield::field::CtMeta::box_corners_mm`]).
pub fn check_fan_clear_of(corners_mm: &[DVec3; 8], fan: &RayFanCt) -> crate::Result<()> {
    let mut n = fan.col_step_mm.cross(fan.row_step_mm).normalize();
    let mut sid = (fan.pixel00_mm - fan.source_mm).dot(n);
    if sid < 0.0 {
        (n, sid) = (-n, -sid);
    }
    let mut nearest = (f64::INFINITY, DVec3::ZERO);
    let mut farthest = (f64::NEG_INFINITY, DVec3::ZERO);
    for &w in corners_mm {
        let d = (w - fan.source_mm).dot(n);
        if d < nearest.0 {
            nearest = (d, w);
        }
        if d > farthest.0 {
            farthest = (d, w);
        }
    }
    let at = |p: DVec3| format!("[{:.1}, {:.1}, {:.1}] mm", p.x, p.y, p.z);
    if nearest.0 <= 0.0 {
        return Err(crate::Error::param(
            "geometry",
            format!(
                "the source lies inside the CT's box, or the box extends behind it (its corner \
                 at {} is {:.1} mm behind the source): tissue behind the source would be \
                 counted; increase the SAD or move the isocenter",
                at(nearest.1),
                -nearest.0
            ),
        ));
    }
    if farthest.0 >= sid {
        return Err(crate::Error::param(
            "geometry",
            format!(
                "the detector lies inside the CT's box, or the box extends beyond it (its \
                 corner at {} is {:.1} mm past the detector): tissue beyond the detector would \
                 be counted; increase the SID",
                at(farthest.1),
                farthest.0 - sid
            ),
        ));
    }
    Ok(())
}
