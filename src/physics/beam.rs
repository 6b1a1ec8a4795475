//! The X-ray beam a DRR simulates: the water-equivalent model (`mu_water * W`, one material at
//! one energy), a monoenergetic beam through the two basis materials, or a tube spectrum seen
//! by an energy-integrating or photon-counting detector:
//!
//! `I / I0 = sum_E w(E) exp(-mu_w(E) L_w - mu_b(E) L_b)`, `w(E) = S(E) D(E) / sum S D`,
//!
//! where `L_w` and `L_b` are the path lengths (mm·g/cm³) of the water and bone parts of the
//! density along the ray and `mu_m(E)` is material `m`'s mass attenuation over 10 (per mm per
//! g/cm³). The line integral is `-ln(I / I0)`: beam hardening included.

use std::path::Path;
use std::sync::Arc;

use rayon::prelude::*;

use super::attenuation::{Material, ENERGY_RANGE_KEV};
use super::Quantity;
use crate::error::{Error, Result};

/// The spectra lfdrr ships (`data/spectra/`, written by `tools/make_spectra.py` with spekpy):
/// name, CSV text.
const BUILT_IN_SPECTRA: [(&str, &str); 2] = [
    ("70kvp", include_str!("../../data/spectra/70kvp.csv")),
    ("120kvp", include_str!("../../data/spectra/120kvp.csv")),
];

/// The most bins a spectrum may have: its line-integral table costs a sum over the bins at
/// each of its 512² points.
pub const MAX_BINS: usize = 2000;

/// An X-ray tube's spectrum: fluence per energy bin (any unit; only its shape matters).
#[derive(Clone, Debug, PartialEq)]
pub struct Spectrum {
    /// The built-in name or the file it was read from.
    pub name: String,
    /// Bin energies, keV, strictly increasing, within 1-150 keV.
    pub energies_kev: Vec<f64>,
    /// Fluence of each bin, finite and >= 0, not all 0.
    pub fluence: Vec<f64>,
}

impl Spectrum {
    /// A spectrum of `energies_kev` and `fluence`, checked; `name` names it in errors.
    pub fn new(name: impl Into<String>, energies_kev: Vec<f64>, fluence: Vec<f64>) -> Result<Self> {
        let name = name.into();
        let bad = |reason: String| Error::param("spectrum", format!("{name}: {reason}"));
        if energies_kev.is_empty() || energies_kev.len() != fluence.len() {
            return Err(bad(format!(
                "{} energies and {} fluences: give one fluence per energy, at least one",
                energies_kev.len(),
                fluence.len()
            )));
        }
        if energies_kev.len() > MAX_BINS {
            return Err(bad(format!(
                "{} bins: at most {MAX_BINS} (0.1 keV bins over 1-150 keV need 1490)",
                energies_kev.len()
            )));
        }
        let (lo, hi) = ENERGY_RANGE_KEV;
        for (i, (&e, &f)) in energies_kev.iter().zip(&fluence).enumerate() {
            if !(e.is_finite() && (lo..=hi).contains(&e)) {
                return Err(bad(format!(
                    "bin {} at {e} keV: energies must lie within {lo}-{hi} keV (the attenuation \
                     tables' range)",
                    i + 1
                )));
            }
            if i > 0 && e <= energies_kev[i - 1] {
                return Err(bad(format!(
                    "bin {} at {e} keV: energies must increase strictly",
                    i + 1
                )));
            }
            if !(f.is_finite() && f >= 0.0) {
                return Err(bad(format!(
                    "bin {} at {e} keV: fluence {f} must be finite and >= 0",
                    i + 1
                )));
            }
        }
        if fluence.iter().all(|&f| f == 0.0) {
            return Err(bad("every fluence is 0".into()));
        }
        Ok(Spectrum {
            name,
            energies_kev,
            fluence,
        })
    }

    /// A built-in spectrum's name (`70kvp`, `120kvp`) or the path of a CSV of
    /// `energy_kev,fluence` rows (a header line first; `#` comments ignored).
    pub fn parse(spec: &str) -> Result<Self> {
        if let Some((name, text)) = BUILT_IN_SPECTRA.iter().find(|b| b.0 == spec) {
            return Spectrum::from_csv_text(name, text, Path::new(name));
        }
        let path = Path::new(spec);
        if !path.exists() {
            return Err(Error::param(
                "spectrum",
                format!(
                    "`{spec}` is neither a built-in spectrum ({}) nor an existing CSV file",
                    Spectrum::built_in_names().join(", ")
                ),
            ));
        }
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Spectrum::from_csv_text(spec, &text, path)
    }

    /// The built-in spectrum `name`; refused naming the built-ins and `loaded` (a service's own
    /// spectra), not as a file path.
    pub fn parse_built_in(name: &str, loaded: &[Spectrum]) -> Result<Self> {
        if let Some((n, text)) = BUILT_IN_SPECTRA.iter().find(|b| b.0 == name) {
            return Spectrum::from_csv_text(n, text, Path::new(n));
        }
        let mut names: Vec<&str> = loaded.iter().map(|s| s.name.as_str()).collect();
        names.extend(Spectrum::built_in_names());
        Err(Error::param(
            "spectrum",
            format!(
                "`{name}` is not a spectrum of this service ({})",
                names.join(", ")
            ),
        ))
    }

    /// The names of the built-in spectra.
    pub fn built_in_names() -> Vec<&'static str> {
        BUILT_IN_SPECTRA.iter().map(|b| b.0).collect()
    }

    fn from_csv_text(name: &str, text: &str, path: &Path) -> Result<Self> {
        let rows = super::calibration::parse_pairs(text, "energy_kev,fluence", path)?;
        let (e, f) = rows.iter().map(|&(e, f)| (e as f64, f as f64)).unzip();
        Spectrum::new(name, e, f)
    }

    /// Mean energy weighted by fluence, keV.
    pub fn mean_kev(&self) -> f64 {
        let s: f64 = self.fluence.iter().sum();
        self.energies_kev
            .iter()
            .zip(&self.fluence)
            .map(|(e, f)| e * f)
            .sum::<f64>()
            / s
    }
}

/// How the detector weighs a photon of energy E.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DetectorResponse {
    /// Signal proportional to the energy deposited: weight E (flat panels, film).
    #[default]
    EnergyIntegrating,
    /// Every photon counts once: weight 1.
    PhotonCounting,
}

impl DetectorResponse {
    pub const ALL: [DetectorResponse; 2] = [
        DetectorResponse::EnergyIntegrating,
        DetectorResponse::PhotonCounting,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DetectorResponse::EnergyIntegrating => "energy-integrating",
            DetectorResponse::PhotonCounting => "photon-counting",
        }
    }

    fn weight(self, energy_kev: f64) -> f64 {
        match self {
            DetectorResponse::EnergyIntegrating => energy_kev,
            DetectorResponse::PhotonCounting => 1.0,
        }
    }
}

crate::display_by_name!(DetectorResponse);

impl std::str::FromStr for DetectorResponse {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        crate::request::one_of(
            "detector",
            s,
            &DetectorResponse::ALL,
            DetectorResponse::name,
        )
    }
}

/// The beam a DRR simulates.
#[derive(Clone, Debug, PartialEq)]
pub enum Beam {
    /// `mu_water * W`: the water-equivalent model, one material at one energy (the default).
    WaterEquivalent { mu_water_per_mm: f64 },
    /// One energy through water and bone: `mu_w(E) L_w + mu_b(E) L_b`.
    Mono { energy_kev: f64 },
    /// A spectrum through water and bone, seen by `detector`.
    Poly(Arc<Polychromatic>),
}

/// A spectrum and a detector, reduced to what a pixel needs: per bin its normalised weight
/// `S D / sum S D` and both materials' attenuation per mm·g/cm³.
#[derive(Clone, Debug, PartialEq)]
pub struct Polychromatic {
    pub spectrum: Spectrum,
    pub detector: DetectorResponse,
    /// `(weight, mu_w per mm·g/cm³, mu_b per mm·g/cm³)` of each bin with a weight > 0.
    bins: Vec<(f64, f64, f64)>,
}

impl Polychromatic {
    pub fn new(spectrum: Spectrum, detector: DetectorResponse) -> Self {
        let total: f64 = spectrum
            .energies_kev
            .iter()
            .zip(&spectrum.fluence)
            .map(|(&e, &f)| f * detector.weight(e))
            .sum();
        let bins = spectrum
            .energies_kev
            .iter()
            .zip(&spectrum.fluence)
            .filter(|(_, &f)| f > 0.0)
            .map(|(&e, &f)| {
                (
                    f * detector.weight(e) / total,
                    Material::Water.per_mm_g_cm3(e),
                    Material::Bone.per_mm_g_cm3(e),
                )
            })
            .collect();
        Polychromatic {
            spectrum,
            detector,
            bins,
        }
    }

    /// `-ln(I / I0)` for path lengths `l_w`, `l_b` (mm·g/cm³), computed stably (log-sum-exp).
    pub fn line_integral(&self, l_w: f64, l_b: f64) -> f64 {
        let a = |&(_, mw, mb): &(f64, f64, f64)| mw * l_w + mb * l_b;
        let a_min = self.bins.iter().map(a).fold(f64::INFINITY, f64::min);
        let s: f64 = self
            .bins
            .iter()
            .map(|b| b.0 * (-(a(b) - a_min)).exp())
            .sum();
        a_min - s.ln()
    }
}

impl Beam {
    /// The beam of a request: `energy_kev` or `spectrum` (not both) through water and bone,
    /// else the water-equivalent model at `mu_water`. `detector` weighs a spectrum only.
    pub fn new(
        mu_water_per_mm: f64,
        energy_kev: Option<f64>,
        spectrum: Option<Spectrum>,
        detector: Option<DetectorResponse>,
    ) -> Result<Self> {
        match (energy_kev, spectrum) {
            (Some(_), Some(_)) => Err(Error::param(
                "energy",
                "give an energy (monoenergetic) or a spectrum (polychromatic), not both",
            )),
            (Some(e), None) => {
                let (lo, hi) = ENERGY_RANGE_KEV;
                if detector.is_some() {
                    return Err(Error::param(
                        "detector",
                        "a detector weighs a spectrum's energies: give a spectrum",
                    ));
                }
                if !(e.is_finite() && (lo..=hi).contains(&e)) {
                    return Err(Error::param(
                        "energy",
                        format!("{e} keV: within {lo}-{hi} keV (the attenuation tables' range)"),
                    ));
                }
                Ok(Beam::Mono { energy_kev: e })
            }
            (None, Some(s)) => Ok(Beam::Poly(Arc::new(Polychromatic::new(
                s,
                detector.unwrap_or_default(),
            )))),
            (None, None) if detector.is_some() => Err(Error::param(
                "detector",
                "a detector weighs a spectrum's energies: give a spectrum",
            )),
            (None, None) => Ok(Beam::WaterEquivalent {
                mu_water_per_mm: crate::request::mu_water(mu_water_per_mm)?,
            }),
        }
    }

    /// Whether it needs the water and bone path lengths (else the water-equivalent one).
    pub fn two_materials(&self) -> bool {
        !matches!(self, Beam::WaterEquivalent { .. })
    }

    /// For logs and file metadata: `water-equivalent (mu_water 0.02 /mm)`, `60 keV`,
    /// `120kvp (energy-integrating)`.
    pub fn describe(&self) -> String {
        match self {
            Beam::WaterEquivalent { mu_water_per_mm } => {
                format!("water-equivalent (mu_water {mu_water_per_mm} /mm)")
            }
            Beam::Mono { energy_kev } => format!("{energy_kev} keV (water and bone)"),
            Beam::Poly(p) => format!(
                "{} spectrum, {} detector (water and bone)",
                p.spectrum.name, p.detector
            ),
        }
    }

    /// Refuses a quantity this beam cannot give: a WEPL is the water-equivalent model's.
    pub fn check_quantity(&self, quantity: Quantity) -> Result<()> {
        if self.two_materials() && quantity == Quantity::Wepl {
            return Err(wepl_refused());
        }
        Ok(())
    }

    /// `-ln(I / I0)` of a ray with water and bone path lengths `l_w`, `l_b` (mm·g/cm³); for
    /// the water-equivalent beam, `l_w` is the WEPL and `l_b` is ignored.
    pub fn line_integral(&self, l_w: f64, l_b: f64) -> f64 {
        match self {
            Beam::WaterEquivalent { mu_water_per_mm } => mu_water_per_mm * l_w,
            Beam::Mono { energy_kev } => {
                Material::Water.per_mm_g_cm3(*energy_kev) * l_w
                    + Material::Bone.per_mm_g_cm3(*energy_kev) * l_b
            }
            Beam::Poly(p) => p.line_integral(l_w, l_b),
        }
    }

    /// What maps path lengths to pixels, for paths up to `range` (mm·g/cm³ of water and bone;
    /// a spectrum's table, longer paths extrapolated).
    pub fn map_over(&self, range: [f32; 2]) -> BeamMap {
        match self {
            Beam::WaterEquivalent { mu_water_per_mm } => {
                BeamMap::WaterEquivalent(*mu_water_per_mm as f32)
            }
            Beam::Mono { energy_kev } => {
                BeamMap::Linear(Material::ALL.map(|m| m.per_mm_g_cm3(*energy_kev) as f32))
            }
            Beam::Poly(p) => BeamMap::Table(LineIntegralLut::over(p, range)),
        }
    }
}

/// A [`Beam`] made ready to map path-length images to pixels, built once per beam and range.
#[derive(Clone, Debug, PartialEq)]
pub enum BeamMap {
    /// `mu_water` (1/mm) times the WEPL.
    WaterEquivalent(f32),
    /// Water's and bone's attenuation per mm·g/cm³ at one energy.
    Linear([f32; 2]),
    /// A spectrum's line integral, tabulated.
    Table(LineIntegralLut),
}

impl BeamMap {
    /// Whether it maps water and bone path lengths (else a WEPL).
    pub fn two_materials(&self) -> bool {
        !matches!(self, BeamMap::WaterEquivalent(_))
    }

    /// The images of `quantity` from path-length images: `water` (the WEPL for the
    /// water-equivalent map, `L_w` otherwise) and `bone` (`L_b`; empty for the water-equivalent
    /// map).
    pub fn images(&self, quantity: Quantity, water: Vec<f32>, bone: &[f32]) -> Result<Vec<f32>> {
        let mut out = water;
        if let BeamMap::WaterEquivalent(mu) = self {
            quantity.apply(&mut out, *mu);
            return Ok(out);
        }
        if quantity == Quantity::Wepl {
            return Err(wepl_refused());
        }
        map_pairs(&mut out, bone, |w, b| self.line_integral(w, b));
        Ok(of_line_integrals(quantity, out))
    }

    /// The line integral of `w` and `b` mm·g/cm³ of water and bone (a map of two materials).
    fn line_integral(&self, w: f32, b: f32) -> f32 {
        match self {
            BeamMap::Linear([mw, mb]) => mw * w + mb * b,
            BeamMap::Table(lut) => lut.eval(w, b),
            BeamMap::WaterEquivalent(_) => unreachable!("a map of two materials"),
        }
    }
}

/// Line integrals as `quantity` (line-integral or intensity).
fn of_line_integrals(quantity: Quantity, mut out: Vec<f32>) -> Vec<f32> {
    if quantity == Quantity::Intensity {
        out.par_iter_mut().for_each(|v| *v = (-*v).exp());
    }
    out
}

/// The refusal of a WEPL from a beam through two materials.
pub(crate) fn wepl_refused() -> Error {
    Error::param(
        "quantity",
        "wepl is the water-equivalent path length: with an energy or a spectrum give \
         line-integral or intensity",
    )
}

impl BeamMap {
    /// The images of `quantity` from interleaved `[total, bone]` path lengths per pixel (a
    /// two-material field's channels as the CPU renderer gives them: the water part is their
    /// difference, at least 0).
    pub fn images_of_pairs(&self, quantity: Quantity, pairs: &[f32]) -> Result<Vec<f32>> {
        if let BeamMap::WaterEquivalent(_) = self {
            let total: Vec<f32> = pairs.iter().step_by(2).copied().collect();
            return self.images(quantity, total, &[]);
        }
        if quantity == Quantity::Wepl {
            return Err(wepl_refused());
        }
        let mut out = vec![0.0f32; pairs.len() / 2];
        map_interleaved(&mut out, pairs, |w, b| self.line_integral(w, b));
        Ok(of_line_integrals(quantity, out))
    }
}

/// The maps of the beams rendered over one range of path lengths (a CT's or a field's): a
/// spectrum's table (about 0.1 s to build, 1 MiB) is kept for the last
/// [`BeamMaps::SPECTRA_KEPT`] spectra; the other maps cost nothing to make.
#[derive(Debug)]
pub struct BeamMaps {
    range: [f32; 2],
    tables: std::sync::Mutex<Vec<(Beam, Arc<BeamMap>)>>,
}

impl Default for BeamMaps {
    /// Maps over 1 mm·g/cm³ of each material (what a field of one material has).
    fn default() -> Self {
        BeamMaps::over([1.0; 2])
    }
}

impl BeamMaps {
    /// Spectra whose tables are kept.
    pub const SPECTRA_KEPT: usize = 4;

    /// Maps over `range` (mm·g/cm³ of water and bone; at least 1 each).
    pub fn over(range: [f32; 2]) -> Self {
        BeamMaps {
            range: range.map(|r| r.max(1.0)),
            tables: Default::default(),
        }
    }

    /// The map of `beam`, a spectrum's table reused when it was built before.
    pub fn get(&self, beam: &Beam) -> Arc<BeamMap> {
        if !matches!(beam, Beam::Poly(_)) {
            return Arc::new(beam.map_over(self.range));
        }
        let mut tables = self.tables.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(i) = tables.iter().position(|(b, _)| b == beam) {
            let hit = tables.remove(i);
            let map = hit.1.clone();
            tables.push(hit);
            return map;
        }
        let map = Arc::new(beam.map_over(self.range));
        if tables.len() == Self::SPECTRA_KEPT {
            tables.remove(0);
        }
        tables.push((beam.clone(), map.clone()));
        map
    }
}

/// The water part of a line's path from its whole and bone parts: their difference, at least 0
/// (f16 rounding may make it slightly negative); NaN stays NaN.
#[inline]
pub fn water_part(total: f32, bone: f32) -> f32 {
    let w = total - bone;
    if w < 0.0 {
        0.0
    } else {
        w
    }
}

/// `out[i] = f(water, bone)` of the interleaved `[total, bone]` pair `i` ([`water_part`]), in
/// parallel.
fn map_interleaved(out: &mut [f32], pairs: &[f32], f: impl Fn(f32, f32) -> f32 + Sync) {
    out.par_chunks_mut(1 << 14)
        .zip(pairs.par_chunks(2 << 14))
        .for_each(|(o, p)| {
            for (o, p) in o.iter_mut().zip(p.chunks_exact(2)) {
                *o = f(water_part(p[0], p[1]), p[1]);
            }
        });
}

/// `water[i] = f(water[i], bone[i])`, in parallel.
fn map_pairs(water: &mut [f32], bone: &[f32], f: impl Fn(f32, f32) -> f32 + Sync) {
    assert_eq!(water.len(), bone.len(), "one bone path length per pixel");
    water
        .par_chunks_mut(1 << 14)
        .zip(bone.par_chunks(1 << 14))
        .for_each(|(w, b)| w.iter_mut().zip(b).for_each(|(w, &b)| *w = f(*w, b)));
}

/// A polychromatic beam's line integral `-ln(I/I0)` as its first-order part (the
/// spectrum-weighted mean attenuations times the path lengths) plus the rest (beam hardening:
/// zero at zero path, smooth), the rest tabulated on a grid of `(L_w, L_b)` and interpolated
/// bilinearly: the same table the GPU reads. Along each axis the grid is regular in
/// `u = sqrt(L / range)`, denser at short paths where the spectrum hardens fastest; beyond
/// `range` it extrapolates linearly in `L` from its last cell. Its error against direct
/// evaluation is tested (below 1e-4 of the value and 1e-4 absolute, 512² points). Evaluating
/// it costs two square roots and four loads per pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct LineIntegralLut {
    /// The largest `L_w` and `L_b` tabulated, mm·g/cm³.
    pub range: [f32; 2],
    /// The first-order attenuation per mm·g/cm³ of water and bone: `sum_E w mu_m(E)`.
    pub mean_mu: [f32; 2],
    /// `values[iw + SIDE * ib]`: the line integral less its first-order part.
    pub values: Vec<f32>,
}

impl LineIntegralLut {
    /// Points along each axis.
    pub const SIDE: usize = 512;

    /// The path length of grid point `i` on an axis of `range`.
    fn node(i: usize, range: f32) -> f32 {
        let u = i as f32 / (Self::SIDE - 1) as f32;
        range * u * u
    }

    /// The table of `beam` over `[0, range[0]] x [0, range[1]]` (mm·g/cm³).
    pub fn over(beam: &Polychromatic, range: [f32; 2]) -> Self {
        let n = Self::SIDE;
        let mean_mu = [
            beam.bins.iter().map(|b| b.0 * b.1).sum::<f64>() as f32,
            beam.bins.iter().map(|b| b.0 * b.2).sum::<f64>() as f32,
        ];
        let values = (0..n * n)
            .into_par_iter()
            .map(|k| {
                let (lw, lb) = (Self::node(k % n, range[0]), Self::node(k / n, range[1]));
                let first = mean_mu[0] as f64 * lw as f64 + mean_mu[1] as f64 * lb as f64;
                (beam.line_integral(lw as f64, lb as f64) - first) as f32
            })
            .collect();
        LineIntegralLut {
            range,
            mean_mu,
            values,
        }
    }

    /// The cell of `l` on an axis of `range` and the fraction across it (> 1 beyond `range`).
    #[inline(always)]
    fn axis(l: f32, range: f32) -> (usize, f32) {
        let last = (Self::SIDE - 1) as f32;
        let u = (l.max(0.0) / range).sqrt() * last;
        if u < last {
            let i = u as usize;
            (i, u - i as f32)
        } else {
            let l0 = Self::node(Self::SIDE - 2, range);
            (Self::SIDE - 2, (l - l0) / (range - l0))
        }
    }

    /// The interpolated line integral at `(l_w, l_b)`.
    #[inline]
    pub fn eval(&self, l_w: f32, l_b: f32) -> f32 {
        let n = Self::SIDE;
        let (iw, fw) = Self::axis(l_w, self.range[0]);
        let (ib, fb) = Self::axis(l_b, self.range[1]);
        // The cell's four values: one bounds check for the two rows.
        let v = &self.values[iw + n * ib..iw + n * ib + n + 2];
        let lo = v[0] + fw * (v[1] - v[0]);
        let hi = v[n] + fw * (v[n + 1] - v[n]);
        self.mean_mu[0] * l_w + self.mean_mu[1] * l_b + (lo + fb * (hi - lo))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poly(name: &str, d: DetectorResponse) -> Polychromatic {
        Polychromatic::new(Spectrum::parse(name).unwrap(), d)
    }

    #[test]
    fn built_in_spectra_read_and_bad_ones_are_refused() {
        let s = Spectrum::parse("120kvp").unwrap();
        assert!(s.energies_kev.len() > 100 && *s.energies_kev.last().unwrap() < 120.0);
        let mean = s.mean_kev();
        assert!((50.0..70.0).contains(&mean), "120 kVp mean {mean} keV");
        let e = Spectrum::parse("80kvp").unwrap_err().to_string();
        assert!(e.contains("70kvp, 120kvp"), "{e}");
        let e = Spectrum::new("s", vec![10.0, 200.0], vec![1.0, 1.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("bin 2 at 200 keV") && e.contains("1-150"), "{e}");
        let e = Spectrum::new("s", vec![10.0, 20.0], vec![0.0, 0.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("every fluence is 0"), "{e}");
        let e = Spectrum::new("s", vec![20.0, 10.0], vec![1.0, 1.0])
            .unwrap_err()
            .to_string();
        assert!(e.contains("increase"), "{e}");
        let many: Vec<f64> = (0..2001).map(|i| 1.0 + i as f64 * 0.07).collect();
        let e = Spectrum::new("s", many.clone(), vec![1.0; 2001])
            .unwrap_err()
            .to_string();
        assert!(e.contains("2001 bins: at most 2000"), "{e}");
    }

    #[test]
    fn a_one_bin_spectrum_is_monoenergetic() {
        let one = Polychromatic::new(
            Spectrum::new("60", vec![60.0], vec![3.0]).unwrap(),
            DetectorResponse::EnergyIntegrating,
        );
        let mono = Beam::Mono { energy_kev: 60.0 };
        for (w, b) in [(0.0, 0.0), (100.0, 0.0), (250.0, 40.0), (0.0, 30.0)] {
            let want = mono.line_integral(w, b);
            assert!((one.line_integral(w, b) - want).abs() < 1e-12 * want.max(1.0));
        }
        assert!((mono.line_integral(100.0, 0.0) - 2.059).abs() < 1e-12);
    }

    #[test]
    fn beam_hardening_lowers_the_effective_attenuation() {
        for d in DetectorResponse::ALL {
            let p = poly("120kvp", d);
            let mu_eff: Vec<f64> = [1.0, 50.0, 200.0, 400.0]
                .iter()
                .map(|&t| p.line_integral(t, 0.0) / t)
                .collect();
            assert!(mu_eff.windows(2).all(|w| w[1] < w[0]), "{d}: {mu_eff:?}");
        }
        let mono = Beam::Mono { energy_kev: 70.0 };
        let a = mono.line_integral(10.0, 0.0) / 10.0;
        let b = mono.line_integral(400.0, 0.0) / 400.0;
        assert!((a - b).abs() < 1e-15);
        // A photon-counting detector weighs low energies more: more attenuation.
        let (ei, pc) = (
            poly("70kvp", DetectorResponse::EnergyIntegrating),
            poly("70kvp", DetectorResponse::PhotonCounting),
        );
        assert!(pc.line_integral(100.0, 10.0) > ei.line_integral(100.0, 10.0));
    }

    #[test]
    fn the_lut_matches_direct_evaluation() {
        let p = poly("70kvp", DetectorResponse::EnergyIntegrating);
        let lut = LineIntegralLut::over(&p, [600.0, 150.0]);
        let (mut worst_rel, mut worst_abs) = (0.0f64, 0.0f64);
        for i in 0..200 {
            for j in 0..50 {
                let (w, b) = (i as f64 * 3.01 + 0.3, j as f64 * 3.0 + 0.1);
                let want = p.line_integral(w, b);
                let d = (lut.eval(w as f32, b as f32) as f64 - want).abs();
                worst_rel = worst_rel.max(d / want);
                worst_abs = worst_abs.max(d);
            }
        }
        eprintln!("LUT error against the direct sum: rel {worst_rel:.2e}, abs {worst_abs:.2e}");
        assert!(
            worst_rel < 1e-4 && worst_abs < 1e-4,
            "LUT error: rel {worst_rel:e}, abs {worst_abs:e}"
        );
        // Beyond its range it extrapolates, and stays close (the curve is nearly linear).
        let want = p.line_integral(700.0, 160.0);
        assert!((lut.eval(700.0, 160.0) as f64 - want).abs() / want < 1e-2);
    }

    #[test]
    fn beams_are_checked() {
        let e = Beam::new(
            0.02,
            Some(60.0),
            Some(Spectrum::parse("70kvp").unwrap()),
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("not both"), "{e}");
        let e = Beam::new(0.02, Some(200.0), None, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("200 keV"), "{e}");
        let e = Beam::new(0.02, None, None, Some(DetectorResponse::PhotonCounting))
            .unwrap_err()
            .to_string();
        assert!(e.contains("give a spectrum"), "{e}");
        let b = Beam::new(0.02, Some(60.0), None, None).unwrap();
        let e = b.check_quantity(Quantity::Wepl).unwrap_err().to_string();
        assert!(e.contains("line-integral or intensity"), "{e}");
        assert!(!Beam::new(0.02, None, None, None).unwrap().two_materials());
    }
}
