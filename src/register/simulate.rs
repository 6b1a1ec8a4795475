//! Simulated kV X-rays, for registration studies whose X-ray is not the DRR itself.
//!
//! [`Exposure`] turns a DRR's water-equivalent path lengths into what a flat-panel detector
//! reads, `gain * Poisson(photons * exp(-mu_water * W)) + offset`. [`Simulation`] adds what a
//! real radiograph has and a DRR has not, each effect a parameter (0 turns it off), applied to
//! a line integral `-ln(I/I0)` (of any beam: a spectrum through water and bone for the
//! polychromatic look, a CT read under another HU calibration for a calibration mismatch), in
//! the order the photons meet them:
//!
//! 1. primary `P = photons * exp(-line integral)`, blurred by the focal spot's Gaussian PSF
//!    (`focal_blur_mm`, sigma as projected onto the detector);
//! 2. scatter `S`: the primary low-passed by a Gaussian of `scatter_width_mm`, scaled so that
//!    `mean(S) = scatter_to_primary * mean(P)`;
//! 3. quantum noise: `Poisson(P + S)` per pixel (none with `noise: false`);
//! 4. the detector's Gaussian PSF (`detector_blur_mm`: light spreading in the scintillator,
//!    after the noise, so that it correlates it);
//! 5. a flat field `F = 1 + flat_field * r` (`r` a smooth ramp and bowl in [-1, 1] over the
//!    detector: uneven gain the registration is not told), then `gain * F * counts + offset`.
//!
//! Blurs are separable Gaussians truncated at 4 sigma, edges replicated (a uniform image stays
//! uniform, and its sum is kept away from the edges).

use rayon::prelude::*;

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

/// A realistic X-ray from a line integral: the effects of the module's list, each off at 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Simulation {
    /// Expected photons per pixel with nothing in the beam (the dose).
    pub photons: f64,
    /// Draw quantum noise (Poisson); `false` gives the expected reading.
    pub noise: bool,
    /// Focal-spot blur at the detector, Gaussian sigma, mm.
    pub focal_blur_mm: f64,
    /// Detector blur, Gaussian sigma, mm.
    pub detector_blur_mm: f64,
    /// Mean scatter over mean primary.
    pub scatter_to_primary: f64,
    /// The scatter's low-pass, Gaussian sigma at the detector, mm.
    pub scatter_width_mm: f64,
    /// The flat field's amplitude: the gain varies by up to this fraction over the detector.
    pub flat_field: f64,
    /// Detector counts per photon.
    pub gain: f64,
    /// Detector counts with no photon.
    pub offset: f64,
    pub seed: u64,
}

impl Default for Simulation {
    /// 10^4 photons per pixel with noise, gain 1, offset 0, every other effect off.
    fn default() -> Self {
        Simulation {
            photons: 1e4,
            noise: true,
            focal_blur_mm: 0.0,
            detector_blur_mm: 0.0,
            scatter_to_primary: 0.0,
            scatter_width_mm: 50.0,
            flat_field: 0.0,
            gain: 1.0,
            offset: 0.0,
            seed: 0,
        }
    }
}

impl Simulation {
    /// What a kV flat panel behind a chest shows, as the registration study simulates it: a
    /// 0.5 mm focal spot halfway to the detector (0.25 mm projected: sigma 0.11 mm), a 0.15 mm
    /// scintillator blur, scatter half the primary (a chest without a grid) over 40 mm, a 5%
    /// flat field, 10^4 photons per pixel.
    pub fn realistic() -> Self {
        Simulation {
            focal_blur_mm: 0.11,
            detector_blur_mm: 0.15,
            scatter_to_primary: 0.5,
            scatter_width_mm: 40.0,
            flat_field: 0.05,
            ..Simulation::default()
        }
    }

    /// Refuses a setting out of range, by name.
    pub fn check(&self) -> crate::Result<()> {
        let positive = [("photons", self.photons), ("gain", self.gain)];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::Error::param(
                    name,
                    format!("{v} must be finite and > 0"),
                ));
            }
        }
        let at_least_0 = [
            ("offset", self.offset),
            ("focal_blur_mm", self.focal_blur_mm),
            ("detector_blur_mm", self.detector_blur_mm),
            ("scatter_to_primary", self.scatter_to_primary),
        ];
        for (name, v) in at_least_0 {
            if !(v.is_finite() && v >= 0.0) {
                return Err(crate::Error::param(
                    name,
                    format!("{v} must be finite and >= 0"),
                ));
            }
        }
        if !(self.scatter_width_mm.is_finite() && self.scatter_width_mm > 0.0) {
            return Err(crate::Error::param(
                "scatter_width_mm",
                format!("{} must be finite and > 0", self.scatter_width_mm),
            ));
        }
        if !(self.flat_field.is_finite() && (0.0..1.0).contains(&self.flat_field)) {
            return Err(crate::Error::param(
                "flat_field",
                format!("{} must be in [0, 1)", self.flat_field),
            ));
        }
        Ok(())
    }

    /// The reading of an unattenuated pixel at the detector's centre without scatter (what
    /// `-ln(reading / I0)` divides by when the I0 is known).
    pub fn i0(&self) -> f64 {
        self.gain * self.photons + self.offset
    }

    /// The detector's reading of a line-integral image (`cols x rows`, row-major, pixels of
    /// `pitch_mm` [column, row]). Refuses a line integral that is not finite.
    pub fn read(
        &self,
        line_integral: &[f32],
        cols: usize,
        rows: usize,
        pitch_mm: [f64; 2],
    ) -> crate::Result<Vec<f32>> {
        self.check()?;
        if line_integral.len() != cols * rows {
            return Err(crate::Error::param(
                "line_integral",
                format!("{} pixels for {cols}x{rows}", line_integral.len()),
            ));
        }
        if let Some(i) = line_integral.iter().position(|v| !v.is_finite()) {
            return Err(crate::Error::param(
                "line_integral",
                format!("pixel {i} is {}", line_integral[i]),
            ));
        }
        let sigma = |mm: f64| [mm / pitch_mm[0], mm / pitch_mm[1]];
        let mut primary: Vec<f64> = line_integral
            .par_iter()
            .map(|&l| self.photons * (-(l as f64)).exp())
            .collect();
        gaussian_blur(&mut primary, cols, rows, sigma(self.focal_blur_mm));
        let mut photons = primary.clone();
        if self.scatter_to_primary > 0.0 {
            let mut scatter = primary;
            gaussian_blur(&mut scatter, cols, rows, sigma(self.scatter_width_mm));
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
            let k = self.scatter_to_primary * mean(&photons) / mean(&scatter).max(1e-300);
            photons
                .iter_mut()
                .zip(&scatter)
                .for_each(|(p, s)| *p += k * s);
        }
        if self.noise {
            let mut rng = SplitMix(self.seed);
            photons.iter_mut().for_each(|p| *p = poisson(*p, &mut rng));
        }
        gaussian_blur(&mut photons, cols, rows, sigma(self.detector_blur_mm));
        Ok(photons
            .iter()
            .enumerate()
            .map(|(i, &n)| {
                let f = 1.0 + self.flat_field * flat_shape(i % cols, i / cols, cols, rows);
                (self.gain * f * n + self.offset) as f32
            })
            .collect())
    }
}

/// The flat field's shape at pixel (`col`, `row`): a diagonal ramp and a bowl, in [-1, 1].
pub fn flat_shape(col: usize, row: usize, cols: usize, rows: usize) -> f64 {
    let x = 2.0 * (col as f64 + 0.5) / cols as f64 - 1.0;
    let y = 2.0 * (row as f64 + 0.5) / rows as f64 - 1.0;
    0.5 * (0.6 * x - 0.4 * y) + 0.5 * (x * x + y * y - 1.0)
}

/// Blurs `image` (`cols x rows`, row-major) by a separable Gaussian of `sigma_px` [along a
/// row, along a column] pixels, truncated at 4 sigma, edges replicated; nothing for sigma 0.
pub fn gaussian_blur(image: &mut [f64], cols: usize, rows: usize, sigma_px: [f64; 2]) {
    if sigma_px[0] > 0.0 {
        let k = gaussian_kernel(sigma_px[0]);
        image
            .par_chunks_mut(cols)
            .for_each(|row| convolve_line(row, &k));
    }
    if sigma_px[1] > 0.0 {
        let k = gaussian_kernel(sigma_px[1]);
        let mut t = transpose(image, cols, rows);
        t.par_chunks_mut(rows)
            .for_each(|col| convolve_line(col, &k));
        image.copy_from_slice(&transpose(&t, rows, cols));
    }
}

/// The normalised taps of a Gaussian of `sigma` pixels, from -r to r (r = ceil(4 sigma)).
fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    let r = (4.0 * sigma).ceil() as i64;
    let taps: Vec<f64> = (-r..=r)
        .map(|i| (-0.5 * (i as f64 / sigma).powi(2)).exp())
        .collect();
    let sum: f64 = taps.iter().sum();
    taps.into_iter().map(|t| t / sum).collect()
}

/// `line` convolved with `kernel` (odd length, centred), edges replicated.
fn convolve_line(line: &mut [f64], kernel: &[f64]) {
    let n = line.len() as i64;
    let r = (kernel.len() / 2) as i64;
    let src = line.to_vec();
    for (i, out) in line.iter_mut().enumerate() {
        *out = (kernel.iter().enumerate())
            .map(|(k, w)| w * src[(i as i64 + k as i64 - r).clamp(0, n - 1) as usize])
            .sum();
    }
}

/// The transpose of a `cols x rows` row-major image.
fn transpose(image: &[f64], cols: usize, rows: usize) -> Vec<f64> {
    let mut t = vec![0.0; image.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = image[r * cols + c];
        }
    }
    t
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
    /// A line-integral image of constant value, `cols x rows`.
    fn flat(v: f32, cols: usize, rows: usize) -> Vec<f32> {
        vec![v; cols * rows]
    }

    #[test]
    fn quantum_noise_has_the_poisson_variance() {
        // 0.5 line integral: exp(-0.5) of 4000 photons; gain 2: variance 4 times the mean.
        let sim = Simulation {
            photons: 4000.0,
            gain: 2.0,
            offset: 50.0,
            seed: 3,
            ..Simulation::default()
        };
        let (cols, rows) = (128, 128);
        let r = sim
            .read(&flat(0.5, cols, rows), cols, rows, [0.5; 2])
            .unwrap();
        let n = r.len() as f64;
        let mean = r.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = r.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        let lambda = 4000.0 * (-0.5f64).exp();
        assert!((mean - (2.0 * lambda + 50.0)).abs() < 0.5, "mean {mean}");
        assert!(
            (var / (4.0 * lambda) - 1.0).abs() < 0.04,
            "variance {var} vs {}",
            4.0 * lambda
        );
    }

    #[test]
    fn a_blur_spreads_an_impulse_to_its_sigma_and_keeps_its_sum() {
        let (cols, rows) = (81, 61);
        let mut img = vec![0.0; cols * rows];
        img[30 * cols + 40] = 1.0;
        // 0.6 mm at 0.2 mm pitch across, 0.3 mm down: sigma 3 and 1.5 pixels.
        gaussian_blur(&mut img, cols, rows, [3.0, 1.5]);
        let sum: f64 = img.iter().sum();
        let moment = |axis: usize, centre: f64| {
            (img.iter().enumerate())
                .map(|(i, v)| {
                    let p = if axis == 0 { i % cols } else { i / cols };
                    v * (p as f64 - centre).powi(2)
                })
                .sum::<f64>()
                / sum
        };
        assert!((sum - 1.0).abs() < 1e-12, "sum {sum}");
        let (sx, sy) = (moment(0, 40.0).sqrt(), moment(1, 30.0).sqrt());
        assert!(
            (sx - 3.0).abs() < 0.01 && (sy - 1.5).abs() < 0.01,
            "sigma {sx}, {sy}"
        );
        // Through the simulator: focal and detector blurs add in quadrature (0.3 and 0.4 mm
        // at 0.1 mm pitch: 5 pixels). An impulse in intensity is a dip in the line integral:
        // measure the spread of the reading's deficit.
        let sim = Simulation {
            noise: false,
            focal_blur_mm: 0.3,
            detector_blur_mm: 0.4,
            ..Simulation::default()
        };
        let (cols, rows) = (101, 101);
        let mut li = flat(0.0, cols, rows);
        li[50 * cols + 50] = 1.0;
        let r = sim.read(&li, cols, rows, [0.1; 2]).unwrap();
        let deficit: Vec<f64> = r.iter().map(|&v| 1e4 - v as f64).collect();
        let total: f64 = deficit.iter().sum();
        let m2 = (deficit.iter().enumerate())
            .map(|(i, d)| d * ((i % cols) as f64 - 50.0).powi(2))
            .sum::<f64>()
            / total;
        assert!((m2.sqrt() - 5.0).abs() < 0.02, "sigma {} px", m2.sqrt());
        assert!(
            (total - 1e4 * (1.0 - (-1.0f64).exp())).abs() < 0.5,
            "deficit {total}"
        );
    }

    #[test]
    fn scatter_adds_its_fraction_and_the_flat_field_its_shape() {
        let (cols, rows) = (96, 64);
        // A bright half and a dark half: the scatter's low-pass carries light across.
        let li: Vec<f32> = (0..cols * rows)
            .map(|i| if i % cols < cols / 2 { 0.2 } else { 2.0 })
            .collect();
        let base = Simulation {
            noise: false,
            ..Simulation::default()
        };
        let primary = base.read(&li, cols, rows, [0.5; 2]).unwrap();
        let with = Simulation {
            scatter_to_primary: 0.3,
            scatter_width_mm: 10.0,
            ..base
        };
        let r = with.read(&li, cols, rows, [0.5; 2]).unwrap();
        let sum = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>();
        let spr = (sum(&r) - sum(&primary)) / sum(&primary);
        assert!((spr - 0.3).abs() < 1e-6, "scatter to primary {spr}");
        // Smooth: the scatter on the dark side next to the edge exceeds that far from it.
        let s = |c: usize| r[32 * cols + c] as f64 - primary[32 * cols + c] as f64;
        assert!(
            s(cols / 2) > 1.5 * s(cols - 1),
            "{} vs {}",
            s(cols / 2),
            s(cols - 1)
        );
        // The flat field: gain times 1 + a r, r the documented shape.
        let ff = Simulation {
            flat_field: 0.05,
            ..base
        };
        let r = ff.read(&li, cols, rows, [0.5; 2]).unwrap();
        for i in [0, 17 * cols + 5, cols * rows - 1] {
            let want =
                primary[i] as f64 * (1.0 + 0.05 * flat_shape(i % cols, i / cols, cols, rows));
            assert!((r[i] as f64 - want).abs() < 1e-3 * want, "pixel {i}");
        }
        let shape: Vec<f64> = (0..cols * rows)
            .map(|i| flat_shape(i % cols, i / cols, cols, rows))
            .collect();
        assert!(shape.iter().all(|v| (-1.0..=1.0).contains(v)));
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        for (sim, name) in [
            (
                Simulation {
                    photons: 0.0,
                    ..Simulation::default()
                },
                "photons",
            ),
            (
                Simulation {
                    focal_blur_mm: -1.0,
                    ..Simulation::default()
                },
                "focal_blur_mm",
            ),
            (
                Simulation {
                    scatter_width_mm: 0.0,
                    ..Simulation::default()
                },
                "scatter_width_mm",
            ),
            (
                Simulation {
                    flat_field: 1.0,
                    ..Simulation::default()
                },
                "flat_field",
            ),
        ] {
            let e = sim.read(&[0.0; 4], 2, 2, [1.0; 2]).unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
        }
        let e = Simulation::default()
            .read(&[0.0, f32::NAN, 0.0, 0.0], 2, 2, [1.0; 2])
            .unwrap_err()
            .to_string();
        assert!(e.contains("pixel 1 is NaN"), "{e}");
        assert!(Simulation::realistic().check().is_ok());
    }
}
