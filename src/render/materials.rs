//! DRRs of a beam: the path-length images a beam needs (the WEPL for the water-equivalent
//! model; the water and bone path lengths `L_w`, `L_b` for an energy or a spectrum), each
//! rendered by a projector of that part of the density, then mapped to the output quantity by
//! [`BeamMap::images`].

use std::sync::Arc;

use rayon::prelude::*;

use crate::error::Result;
use crate::geometry::{BeamGeometry, Pose};
use crate::physics::beam::BeamMap;
use crate::physics::{Beam, Material, Quantity};
use crate::render::projector::Projector;
use crate::render::DensityPart;
use crate::volume::Volume;

/// One projector per density part a beam needs ([`super::DensityPart::for_beam`]): the whole
/// density's, or water's then bone's.
pub struct PartProjectors<P> {
    pub parts: Vec<P>,
}

impl<P: Projector> PartProjectors<P> {
    /// The path-length images of `poses`: one set (the WEPL) or two (`L_w`, `L_b`).
    pub fn path_lengths(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<Vec<f32>>> {
        self.parts.iter().map(|p| p.project(geo, poses)).collect()
    }

    /// The images of `quantity` under `map`, concatenated.
    pub fn render(
        &self,
        map: &BeamMap,
        quantity: Quantity,
        geo: &BeamGeometry,
        poses: &[Pose],
    ) -> Result<Vec<f32>> {
        let lengths = self.path_lengths(geo, poses)?;
        to_quantity(map, quantity, lengths)
    }
}

/// A beam's line integral `-ln(I / I0)` as a [`Projector`] of its own (what a registration
/// scores against an X-ray): its parts' path lengths mapped by `map` on the host.
pub struct BeamProjector<P> {
    pub parts: PartProjectors<P>,
    pub map: Arc<BeamMap>,
    /// The beam, for the projector's name ([`Beam::describe`]).
    pub label: String,
}

impl<P: Projector> BeamProjector<P> {
    /// The projector of `beam`'s line integral from `parts` (one per part
    /// [`DensityPart::for_beam`] lists, in its order).
    pub fn new(beam: &Beam, parts: Vec<P>, map: Arc<BeamMap>) -> Self {
        BeamProjector {
            parts: PartProjectors { parts },
            map,
            label: beam.describe(),
        }
    }
}

impl<P: Projector> Projector for BeamProjector<P> {
    fn name(&self) -> String {
        let first = self.parts.parts.first().map(|p| p.name());
        format!("{}, {}", first.unwrap_or_default(), self.label)
    }

    fn check(&self, geo: &BeamGeometry, pose: &Pose) -> Result<()> {
        self.parts.parts.iter().try_for_each(|p| p.check(geo, pose))
    }

    fn project(&self, geo: &BeamGeometry, poses: &[Pose]) -> Result<Vec<f32>> {
        self.parts
            .render(&self.map, Quantity::LineIntegral, geo, poses)
    }
}

/// The images of `quantity` from path-length images ([`PartProjectors::path_lengths`]).
pub fn to_quantity(map: &BeamMap, quantity: Quantity, lengths: Vec<Vec<f32>>) -> Result<Vec<f32>> {
    let mut it = lengths.into_iter();
    let first = it.next().unwrap_or_default();
    let bone = it.next().unwrap_or_default();
    map.images(quantity, first, &bone)
}

/// The longest water and bone path lengths a line through `vol` can have (mm·g/cm³): its box's
/// diagonal times the densest voxel of each part. A spectrum's table over this range serves
/// every DRR of the CT.
pub fn path_range(vol: &Volume) -> [f32; 2] {
    let c = vol.box_corners_mm();
    let diagonal_mm = (c.iter())
        .flat_map(|a| c.iter().map(move |b| (*a - *b).length()))
        .fold(0.0, f64::max);
    Material::ALL.map(|m| {
        let part = DensityPart::Of(m);
        let densest = (vol.hu.par_iter())
            .map(|&h| part.of(h, vol.density(h), &vol.bone_fraction))
            .reduce(|| 0.0, f32::max);
        (densest * diagonal_mm as f32).max(1.0)
    })
}

/// The map of `beam` for every DRR of `vol` ([`path_range`]; no table for one without a
/// spectrum).
pub fn beam_map(beam: &Beam, vol: &Volume) -> BeamMap {
    match beam {
        Beam::Poly(_) => beam.map_over(path_range(vol)),
        _ => beam.map_over([1.0; 2]),
    }
}
