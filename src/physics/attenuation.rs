//! Mass attenuation coefficients of the two basis materials, water and cortical bone, from 1 to
//! 150 keV.
//!
//! Source: J. H. Hubbell and S. M. Seltzer, *Tables of X-Ray Mass Attenuation Coefficients and
//! Mass Energy-Absorption Coefficients* (NIST Standard Reference Database 126, computed with
//! XCOM), Table 4: "Water, Liquid" and "Bone, Cortical (ICRU-44)", total attenuation with
//! coherent scattering, cm²/g, every tabulated energy from 1 to 150 keV. At an absorption edge
//! the table lists the edge energy twice (below and above the edge). Between the points
//! [`Material::mass_attenuation`] interpolates a natural cubic spline of `ln(mu/rho)` against
//! `ln E` over each stretch between edges (XCOM's own interpolation is log-log cubic): within
//! 0.15% of xraydb's independent tabulation from 10 to 150 keV, where straight log-log lines
//! between these points are up to 4% off (between 20 and 30 keV).

/// A basis material of the two-material model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Material {
    /// Liquid water (H 11.19%, O 88.81% by mass; 1.00 g/cm³).
    Water,
    /// Cortical bone, ICRU Report 44 (H 3.4, C 15.5, N 4.2, O 43.5, Na 0.1, Mg 0.2, P 10.3,
    /// S 0.3, Ca 22.5% by mass; 1.92 g/cm³).
    Bone,
}

/// Lowest and highest tabulated energy, keV.
pub const ENERGY_RANGE_KEV: (f64, f64) = (1.0, 150.0);

/// `(energy keV, mu/rho cm²/g)`, NIST SRD 126, "Water, Liquid".
const WATER: [(f64, f64); 18] = [
    (1.0, 4078.0),
    (1.5, 1376.0),
    (2.0, 617.3),
    (3.0, 192.9),
    (4.0, 82.78),
    (5.0, 42.58),
    (6.0, 24.64),
    (8.0, 10.37),
    (10.0, 5.329),
    (15.0, 1.673),
    (20.0, 0.8096),
    (30.0, 0.3756),
    (40.0, 0.2683),
    (50.0, 0.2269),
    (60.0, 0.2059),
    (80.0, 0.1837),
    (100.0, 0.1707),
    (150.0, 0.1505),
];

/// `(energy keV, mu/rho cm²/g)`, NIST SRD 126, "Bone, Cortical (ICRU-44)"; edges of Na (K,
/// 1.072), Mg (K, 1.305), P (K, 2.145), S (K, 2.472) and Ca (K, 4.038 keV) listed twice.
const BONE: [(f64, f64); 31] = [
    (1.0, 3781.0),
    (1.035, 3452.0),
    (1.072, 3150.0),
    (1.072, 3156.0),
    (1.183, 2434.0),
    (1.305, 1873.0),
    (1.305, 1883.0),
    (1.5, 1295.0),
    (2.0, 586.9),
    (2.145, 482.4),
    (2.145, 711.4),
    (2.303, 591.6),
    (2.472, 490.7),
    (2.472, 496.2),
    (3.0, 295.8),
    (4.0, 133.1),
    (4.038, 129.6),
    (4.038, 333.2),
    (5.0, 191.7),
    (6.0, 117.1),
    (8.0, 53.23),
    (10.0, 28.51),
    (15.0, 9.032),
    (20.0, 4.001),
    (30.0, 1.331),
    (40.0, 0.6655),
    (50.0, 0.4242),
    (60.0, 0.3148),
    (80.0, 0.2229),
    (100.0, 0.1855),
    (150.0, 0.1480),
];

impl Material {
    /// Both basis materials, water first.
    pub const ALL: [Material; 2] = [Material::Water, Material::Bone];

    /// The spelling every front end uses.
    pub fn name(self) -> &'static str {
        match self {
            Material::Water => "water",
            Material::Bone => "bone",
        }
    }

    /// Its density, g/cm³ (NIST SRD 126).
    pub fn density_g_cm3(self) -> f64 {
        match self {
            Material::Water => 1.0,
            Material::Bone => 1.92,
        }
    }

    /// The NIST table, `(energy keV, mu/rho cm²/g)`, energies non-decreasing (an edge twice).
    pub fn table(self) -> &'static [(f64, f64)] {
        match self {
            Material::Water => &WATER,
            Material::Bone => &BONE,
        }
    }

    /// `mu/rho` in cm²/g at `energy_kev` (within [`ENERGY_RANGE_KEV`]; clamped to it beyond):
    /// the log-log cubic spline through the tabulated points of the stretch between edges that
    /// holds it; exactly at an edge, the value above it.
    pub fn mass_attenuation(self, energy_kev: f64) -> f64 {
        let e = energy_kev.clamp(ENERGY_RANGE_KEV.0, ENERGY_RANGE_KEV.1);
        let splines = self.splines();
        // The last stretch that starts at or below e: above an edge at the edge itself.
        let k = splines
            .partition_point(|s| s.ln_e[0] <= e.ln())
            .saturating_sub(1);
        splines[k].eval(e.ln()).exp()
    }

    /// Its table's stretches between edges, each a spline (built once).
    fn splines(self) -> &'static [LogLogSpline] {
        static WATER_SPLINES: std::sync::OnceLock<Vec<LogLogSpline>> = std::sync::OnceLock::new();
        static BONE_SPLINES: std::sync::OnceLock<Vec<LogLogSpline>> = std::sync::OnceLock::new();
        let cell = match self {
            Material::Water => &WATER_SPLINES,
            Material::Bone => &BONE_SPLINES,
        };
        cell.get_or_init(|| {
            let t = self.table();
            let mut out = Vec::new();
            let mut start = 0;
            for i in 1..=t.len() {
                if i == t.len() || t[i].0 == t[i - 1].0 {
                    out.push(LogLogSpline::natural(&t[start..i]));
                    start = i;
                }
            }
            out
        })
    }

    /// Its linear attenuation per mm at `energy_kev` for a partial density of 1 g/cm³
    /// (`mu/rho / 10`): what one mm·g/cm³ of path attenuates.
    pub fn per_mm_g_cm3(self, energy_kev: f64) -> f64 {
        self.mass_attenuation(energy_kev) / 10.0
    }
}

/// A natural cubic spline of `ln(mu/rho)` against `ln E` through one stretch of a table.
struct LogLogSpline {
    ln_e: Vec<f64>,
    ln_mu: Vec<f64>,
    /// Second derivatives at the points (0 at both ends).
    second: Vec<f64>,
}

impl LogLogSpline {
    fn natural(points: &[(f64, f64)]) -> Self {
        let x: Vec<f64> = points.iter().map(|p| p.0.ln()).collect();
        let y: Vec<f64> = points.iter().map(|p| p.1.ln()).collect();
        let n = x.len();
        let mut second = vec![0.0; n];
        if n > 2 {
            // The tridiagonal system of the interior second derivatives (Thomas algorithm).
            let mut diag = vec![0.0; n];
            let mut rhs = vec![0.0; n];
            for i in 1..n - 1 {
                let (h0, h1) = (x[i] - x[i - 1], x[i + 1] - x[i]);
                diag[i] = 2.0 * (h0 + h1);
                rhs[i] = 6.0 * ((y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0);
                if i > 1 {
                    let w = h0 / diag[i - 1];
                    diag[i] -= w * h0;
                    rhs[i] -= w * rhs[i - 1];
                }
            }
            for i in (1..n - 1).rev() {
                let h1 = x[i + 1] - x[i];
                second[i] = (rhs[i] - h1 * second[i + 1]) / diag[i];
            }
        }
        LogLogSpline {
            ln_e: x,
            ln_mu: y,
            second,
        }
    }

    fn eval(&self, ln_e: f64) -> f64 {
        let (x, y, m) = (&self.ln_e, &self.ln_mu, &self.second);
        if x.len() == 1 {
            return y[0];
        }
        let i = x.partition_point(|&v| v <= ln_e).clamp(1, x.len() - 1);
        let h = x[i] - x[i - 1];
        let (a, b) = ((x[i] - ln_e) / h, (ln_e - x[i - 1]) / h);
        if a == 0.0 {
            return y[i];
        }
        if b == 0.0 {
            return y[i - 1];
        }
        a * y[i - 1]
            + b * y[i]
            + ((a * a * a - a) * m[i - 1] + (b * b * b - b) * m[i]) * h * h / 6.0
    }
}

/// The materials a light field stores, as a front end spells them: `water` (one: the
/// water-equivalent model's path length) or `water,bone` (two).
pub fn parse_materials(spec: &str) -> crate::Result<Vec<Material>> {
    let list = spec
        .split(',')
        .map(|m| m.trim().parse::<Material>())
        .collect::<crate::Result<Vec<_>>>()?;
    if list != [Material::Water] && list != Material::ALL {
        return Err(crate::Error::param(
            "materials",
            format!("`{spec}`: a field stores water (one material) or water,bone (two)"),
        ));
    }
    Ok(list)
}

impl std::fmt::Display for Material {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Material {
    type Err = crate::Error;
    fn from_str(s: &str) -> crate::Result<Self> {
        crate::request::one_of("material", s, &Material::ALL, Material::name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tabulated_points_are_returned_and_edges_jump() {
        for m in Material::ALL {
            for w in m.table().windows(2) {
                assert!(w[1].0 >= w[0].0, "{m}: energies non-decreasing");
                if w[1].0 != w[0].0 {
                    let got = m.mass_attenuation(w[0].0);
                    // At a point followed by a duplicate (an edge) the value above is returned.
                    assert!((got / w[0].1 - 1.0).abs() < 1e-12, "{m} at {}", w[0].0);
                }
            }
        }
        let close = |a: f64, b: f64| (a / b - 1.0).abs() < 1e-12;
        assert!(close(Material::Water.mass_attenuation(60.0), 0.2059));
        assert!(close(Material::Bone.mass_attenuation(4.038), 333.2));
        assert!(Material::Bone.mass_attenuation(4.0379) < 130.0);
    }

    #[test]
    fn interpolation_is_a_log_log_spline_and_clamped() {
        // Between 60 and 80 keV water falls close to a power law through the two points.
        let (m0, m1) = (0.2059f64, 0.1837f64);
        let line = (m0.ln() + (70f64 / 60.0).ln() / (80f64 / 60.0).ln() * (m1 / m0).ln()).exp();
        let got = Material::Water.mass_attenuation(70.0);
        assert!(
            (got / line - 1.0).abs() < 5e-3 && got < m0 && got > m1,
            "{got} {line}"
        );
        let close = |a: f64, b: f64| (a / b - 1.0).abs() < 1e-12;
        assert!(close(Material::Water.mass_attenuation(200.0), 0.1505));
        assert!(close(Material::Water.mass_attenuation(0.5), 4078.0));
        // Bone attenuates relatively more at low energy.
        let ratio = |e| Material::Bone.mass_attenuation(e) / Material::Water.mass_attenuation(e);
        assert!(
            ratio(30.0) > 3.0 && ratio(100.0) < 1.1,
            "{} {}",
            ratio(30.0),
            ratio(100.0)
        );
        assert_eq!("bone".parse::<Material>().unwrap(), Material::Bone);
        let e = "iron".parse::<Material>().unwrap_err().to_string();
        assert!(e.contains("water or bone"), "{e}");
    }
}
