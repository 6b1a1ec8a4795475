//! What a DRR pixel is: HU -> density (water-equivalent by default, or a CT-to-density table:
//! [`calibration`]), the density's split into water and bone ([`BoneFraction`]), the beam
//! ([`beam`]: water-equivalent, one energy, or a spectrum, with the materials' NIST attenuation
//! in [`attenuation`]), and the output quantities (DESIGN §1).

use std::str::FromStr;

pub mod attenuation;
pub mod beam;
pub mod calibration;

pub use attenuation::Material;
pub use beam::{Beam, DetectorResponse, Spectrum};
pub use calibration::{BoneFraction, HuCalibration};

/// Default linear attenuation of water, 1/mm.
pub const MU_WATER_DEFAULT: f64 = 0.02;

/// Water-equivalent density of a voxel: `(1 + HU/1000)+`. Air and below give 0.
#[inline]
pub fn water_density(hu: f32) -> f32 {
    (1.0 + hu / 1000.0).max(0.0)
}

/// What a DRR pixel holds; all are derived from the water-equivalent path length `W` (mm).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Quantity {
    /// `mu_water * W` (dimensionless): the default.
    #[default]
    LineIntegral,
    /// `W` in mm.
    Wepl,
    /// `exp(-mu_water * W)`.
    Intensity,
}

impl Quantity {
    /// Converts a water-equivalent path length (mm) to this quantity.
    #[inline]
    pub fn from_wepl(self, wepl_mm: f32, mu_water_per_mm: f32) -> f32 {
        match self {
            Quantity::LineIntegral => mu_water_per_mm * wepl_mm,
            Quantity::Wepl => wepl_mm,
            Quantity::Intensity => (-mu_water_per_mm * wepl_mm).exp(),
        }
    }

    /// Applies [`Quantity::from_wepl`] to a whole image (or a stack of them) in place, in
    /// parallel (rayon, chunks of 64 Ki pixels).
    pub fn apply(self, image_wepl_mm: &mut [f32], mu_water_per_mm: f32) {
        use rayon::prelude::*;
        if self != Quantity::Wepl {
            image_wepl_mm.par_chunks_mut(1 << 16).for_each(|c| {
                c.iter_mut()
                    .for_each(|v| *v = self.from_wepl(*v, mu_water_per_mm))
            });
        }
    }

    /// The CLI / API spelling.
    pub fn name(self) -> &'static str {
        match self {
            Quantity::LineIntegral => "line-integral",
            Quantity::Wepl => "wepl",
            Quantity::Intensity => "intensity",
        }
    }
}

impl FromStr for Quantity {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [Quantity::LineIntegral, Quantity::Wepl, Quantity::Intensity]
            .into_iter()
            .find(|q| q.name() == s)
            .ok_or_else(|| {
                format!("unknown quantity `{s}` (expected line-integral, wepl or intensity)")
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn density_clamps_air_and_below() {
        assert_eq!(water_density(-1000.0), 0.0);
        assert_eq!(water_density(-2048.0), 0.0);
        assert_eq!(water_density(0.0), 1.0);
        assert!((water_density(3000.0) - 4.0).abs() < 1e-6);
    }

    #[test]
    fn quantities() {
        let w = 100.0;
        assert!((Quantity::LineIntegral.from_wepl(w, 0.02) - 2.0).abs() < 1e-6);
        assert_eq!(Quantity::Wepl.from_wepl(w, 0.02), 100.0);
        assert!((Quantity::Intensity.from_wepl(w, 0.02) - (-2.0f32).exp()).abs() < 1e-6);
        assert_eq!("wepl".parse::<Quantity>().unwrap(), Quantity::Wepl);
        assert!("foo".parse::<Quantity>().is_err());
    }
}
