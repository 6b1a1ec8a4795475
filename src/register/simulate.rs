//! Simulated kV X-rays: a DRR's water-equivalent path lengths turned into what a flat-panel
//! detector reads, `gain * Poisson(photons * exp(-mu_water * W)) + offset`, for registration
//! studies whose X-ray is not the DRR itself.

use crate::geometry::space::SplitMix;

/// A detector's reading of one exposure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exposure {
    /// Expected photons per pixel with nothing in the beam.
    pub photons: f64,
    /// Detector counts per photon.
    pub gain: f64,
    /// Detector counts with no photon (dark offset).
    pub offset: f64,
    /// Linear attenuation of water, 1/mm.
    pub mu_water: f64,
}

impl Exposure {
    /// Refuses a photon count or gain that is not finite and > 0, an offset that is not finite
    /// and >= 0, or a `mu_water` that is not finite and > 0.
    pub fn check(&self) -> crate::Result<()> {
        for (name, v) in [("photons", self.photons), ("gain", self.gain)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::Error::param(
                    name,
                    format!("{v} must be finite and > 0"),
                ));
            }
        }
        if !(self.offset.is_finite() && self.offset >= 0.0) {
            return Err(crate::Error::param(
                "offset",
                format!("{} must be finite and >= 0", self.offset),
            ));
        }
        crate::request::mu_water(self.mu_water).map(drop)
    }

    /// The reading of an unattenuated pixel (the I0 that turns a reading into a line integral).
    pub fn i0(&self) -> f64 {
        self.gain * self.photons + self.offset
    }

    /// The reading of each pixel of a WEPL image (mm), drawn from `rng` pixel after pixel.
    pub fn read(&self, wepl_mm: &[f32], rng: &mut SplitMix) -> Vec<f32> {
        wepl_mm
            .iter()
            .map(|&w| {
                let counts = poisson(self.photons * (-(self.mu_water * w as f64)).exp(), rng);
                (self.gain * counts + self.offset) as f32
            })
            .collect()
    }
}

/// A Poisson draw of mean `lambda` (Knuth below 30, a rounded normal above), at least 1: a
/// detector reading 0 would make the line integral infinite.
pub fn poisson(lambda: f64, rng: &mut SplitMix) -> f64 {
    let k = if lambda < 30.0 {
        let l = (-lambda).exp();
        let (mut k, mut p) = (0.0, 1.0);
        loop {
            p *= rng.next_f64();
            if p <= l {
                break k;
            }
            k += 1.0;
        }
    } else {
        let (u1, u2) = (rng.next_f64().max(1e-300), rng.next_f64());
        let z = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
        (lambda + lambda.sqrt() * z).round()
    };
    k.max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_have_the_poisson_mean_and_variance() {
        let mut rng = SplitMix(7);
        // Knuth's draw below 30, the rounded normal above; both where a draw of 0 (raised to
        // 1) is too rare to move the moments.
        for lambda in [12.0, 25.0, 400.0] {
            let n = 20_000;
            let v: Vec<f64> = (0..n).map(|_| poisson(lambda, &mut rng)).collect();
            let mean = v.iter().sum::<f64>() / n as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
            assert!(
                (mean - lambda).abs() < 4.0 * (lambda / n as f64).sqrt() + 0.01,
                "{mean}"
            );
            assert!(
                (var / lambda - 1.0).abs() < 0.06,
                "lambda {lambda}: variance {var}"
            );
        }
    }

    #[test]
    fn an_empty_beam_reads_i0_on_average() {
        let e = Exposure {
            photons: 1e4,
            gain: 0.5,
            offset: 100.0,
            mu_water: 0.02,
        };
        let r = e.read(&vec![0.0; 4096], &mut SplitMix(1));
        let mean = r.iter().map(|&v| v as f64).sum::<f64>() / r.len() as f64;
        assert!((mean - e.i0()).abs() < 2.0, "{mean} vs {}", e.i0());
        // Behind 100 mm of water: exp(-2) of the photons.
        let r = e.read(&vec![100.0; 4096], &mut SplitMix(2));
        let mean = r.iter().map(|&v| v as f64).sum::<f64>() / r.len() as f64;
        let want = 0.5 * 1e4 * (-2.0f64).exp() + 100.0;
        assert!((mean - want).abs() < 2.0, "{mean} vs {want}");
    }
}
