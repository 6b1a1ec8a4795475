//! HU calibration: how a voxel's Hounsfield units become the density (relative to water) that
//! every renderer integrates. The default is water-equivalent, `(1 + HU/1000)+`; a treatment
//! planning system's CT-to-density table (piecewise linear, clamped at its ends) replaces it,
//! from a CSV file of `hu,density_g_cm3` rows or by the name of a built-in table.

use std::path::Path;

use crate::error::{Error, Result};

/// A CT-to-density curve: the built-in water-equivalent model or a piecewise-linear table.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum HuCalibration {
    /// `(1 + HU/1000)+`, unbounded above: water-equivalent density.
    #[default]
    Water,
    /// A piecewise-linear table, clamped at its first and last points.
    Table(HuTable),
}

/// Points `(hu, density)` with strictly increasing HU, densities finite and >= 0 (g/cm³:
/// relative to water's 1).
#[derive(Clone, Debug, PartialEq)]
pub struct HuTable {
    /// The built-in name or the file it was read from.
    pub name: String,
    pub points: Vec<(f32, f32)>,
}

/// The built-in tables by name, with what each models.
pub const BUILT_IN: [(&str, &str); 2] = [
    ("water", "water-equivalent, (1 + HU/1000)+ (the default)"),
    (
        "bilinear",
        "water-equivalent up to 0 HU, 0.6 times as steep above (1.9 g/cm3 at 1500 HU), clamped \
         at 3071 HU",
    ),
];

impl HuTable {
    /// A table of `points`, checked: at least two, HU strictly increasing, all finite,
    /// densities >= 0. `name` names it in errors.
    pub fn new(name: impl Into<String>, points: Vec<(f32, f32)>) -> Result<Self> {
        let name = name.into();
        let bad = |reason: String| Error::param("hu-table", format!("{name}: {reason}"));
        if points.len() < 2 {
            return Err(bad(format!(
                "{} points: a table needs at least two (hu,density_g_cm3 rows)",
                points.len()
            )));
        }
        for (i, &(hu, rho)) in points.iter().enumerate() {
            if !(hu.is_finite() && rho.is_finite() && rho >= 0.0) {
                return Err(bad(format!(
                    "point {} ({hu}, {rho}): HU and density must be finite, density >= 0",
                    i + 1
                )));
            }
            if i > 0 && hu <= points[i - 1].0 {
                return Err(bad(format!(
                    "point {} (HU {hu}): HU must increase strictly from row to row",
                    i + 1
                )));
            }
        }
        Ok(HuTable { name, points })
    }

    /// Reads a CSV of `hu,density_g_cm3` rows (a header line of those names first; `#`
    /// comments and blank lines ignored).
    pub fn read_csv(path: &Path) -> Result<Self> {
        HuTable::new(
            path.display().to_string(),
            read_pairs(path, "hu,density_g_cm3")?,
        )
    }

    /// The density at `hu`: linear between the points, clamped beyond the first and last.
    pub fn density(&self, hu: f32) -> f32 {
        let p = &self.points;
        let i = p.partition_point(|&(h, _)| h <= hu);
        if i == 0 {
            return p[0].1;
        }
        if i == p.len() {
            return p[p.len() - 1].1;
        }
        let ((h0, d0), (h1, d1)) = (p[i - 1], p[i]);
        d0 + (d1 - d0) * ((hu - h0) / (h1 - h0))
    }
}

/// The rows of a two-column CSV of numbers whose first line is `header` (e.g.
/// `hu,density_g_cm3`; spaces ignored); `#` comments and blank lines are skipped. Errors name
/// the file and the line.
pub fn read_pairs(path: &Path, header: &str) -> Result<Vec<(f32, f32)>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_pairs(&text, header, path)
}

/// [`read_pairs`] of a CSV's `text`; `path` names it in errors.
pub fn parse_pairs(text: &str, header: &str, path: &Path) -> Result<Vec<(f32, f32)>> {
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let first = rows.next().map(|(_, l)| l.replace(' ', ""));
    if first.as_deref() != Some(header) {
        return Err(Error::format(
            path,
            format!("the first line must be the header `{header}`"),
        ));
    }
    rows.map(|(n, l)| {
        let cols: Vec<&str> = l.split(',').map(str::trim).collect();
        let parse = |s: &str| s.parse::<f32>().ok();
        match cols.as_slice() {
            [a, b] => parse(a).zip(parse(b)),
            _ => None,
        }
        .ok_or_else(|| Error::format(path, format!("line {n}: `{l}` is not two numbers {header}")))
    })
    .collect()
}

impl HuCalibration {
    /// `water`, `bilinear` or the path of a CSV table.
    pub fn parse(spec: &str) -> Result<Self> {
        match spec {
            "water" => Ok(HuCalibration::Water),
            "bilinear" => Ok(HuCalibration::Table(HuTable::new(
                "bilinear",
                vec![(-1000.0, 0.0), (0.0, 1.0), (3071.0, 1.0 + 0.0006 * 3071.0)],
            )?)),
            path if Path::new(path).exists() => {
                Ok(HuCalibration::Table(HuTable::read_csv(Path::new(path))?))
            }
            other => Err(Error::param(
                "hu-table",
                format!(
                    "`{other}` is neither a built-in table ({}) nor an existing CSV file",
                    BUILT_IN.map(|b| b.0).join(", ")
                ),
            )),
        }
    }

    /// The density every renderer integrates for `hu`.
    #[inline]
    pub fn density(&self, hu: f32) -> f32 {
        match self {
            HuCalibration::Water => super::water_density(hu),
            HuCalibration::Table(t) => t.density(hu),
        }
    }

    /// What a light field records of it, and compares: `water`, or `table:` and the FNV-1a
    /// digest of the points (so that the same points under another file name agree).
    pub fn digest(&self) -> String {
        match self {
            HuCalibration::Water => "water".into(),
            HuCalibration::Table(t) => format!("table:{:016x}", fnv1a(&t.points)),
        }
    }

    /// Its name: `water`, a built-in table's, or the CSV file's path.
    pub fn name(&self) -> &str {
        match self {
            HuCalibration::Water => "water",
            HuCalibration::Table(t) => &t.name,
        }
    }
}

/// How a voxel's density splits between the two basis materials: the fraction of it (by mass)
/// that is cortical bone, a piecewise-linear curve of HU clamped at its ends (the rest is water).
#[derive(Clone, Debug, PartialEq)]
pub struct BoneFraction {
    /// `(hu, fraction)` points, HU strictly increasing, fractions in [0, 1].
    pub table: HuTable,
}

/// The default bone-fraction curve, as its points: none up to 100 HU (air, lung, fat and soft
/// tissue are water), rising linearly to all bone at 1000 HU and above.
pub const BONE_FRACTION_DEFAULT: [(f32, f32); 2] = [(100.0, 0.0), (1000.0, 1.0)];

impl Default for BoneFraction {
    fn default() -> Self {
        BoneFraction {
            table: HuTable {
                name: "default".into(),
                points: BONE_FRACTION_DEFAULT.to_vec(),
            },
        }
    }
}

impl BoneFraction {
    /// `default`, or the path of a CSV file of `hu,bone_fraction` rows (piecewise linear,
    /// clamped at its ends, fractions in [0, 1]).
    pub fn parse(spec: &str) -> Result<Self> {
        if spec == "default" {
            return Ok(BoneFraction::default());
        }
        let path = Path::new(spec);
        if !path.exists() {
            return Err(Error::param(
                "bone-fraction",
                format!("`{spec}` is neither `default` nor an existing CSV file"),
            ));
        }
        BoneFraction::new(spec, read_pairs(path, "hu,bone_fraction")?)
    }

    /// A curve of `points` `(hu, fraction)`, checked: at least two, HU strictly increasing,
    /// fractions in [0, 1]. `name` names it in errors.
    pub fn new(name: &str, points: Vec<(f32, f32)>) -> Result<Self> {
        let bad = |reason: String| Error::param("bone-fraction", reason);
        let table = HuTable::new(name, points).map_err(|e| match e {
            Error::InvalidParameter { reason, .. } => bad(reason
                .replace("density_g_cm3", "bone_fraction")
                .replace("density", "fraction")),
            e => e,
        })?;
        if let Some(p) = table.points.iter().position(|p| p.1 > 1.0) {
            return Err(bad(format!(
                "{name}: point {} has fraction {} > 1",
                p + 1,
                table.points[p].1
            )));
        }
        Ok(BoneFraction { table })
    }

    /// The mass fraction of bone in a voxel of `hu`.
    #[inline]
    pub fn at(&self, hu: f32) -> f32 {
        self.table.density(hu)
    }

    /// The FNV-1a digest of its points, as [`HuCalibration::digest`] (`default` for the default).
    pub fn digest(&self) -> String {
        if self.table.points == BONE_FRACTION_DEFAULT {
            return "default".into();
        }
        format!("table:{:016x}", fnv1a(&self.table.points))
    }
}

fn fnv1a(points: &[(f32, f32)]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (a, b) in points {
        for byte in a.to_le_bytes().into_iter().chain(b.to_le_bytes()) {
            h ^= byte as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_interpolate_and_clamp() {
        let t = HuTable::new("t", vec![(-1000.0, 0.0), (0.0, 1.0), (1000.0, 1.5)]).unwrap();
        assert_eq!(t.density(-2000.0), 0.0);
        assert_eq!(t.density(-500.0), 0.5);
        assert_eq!(t.density(0.0), 1.0);
        assert_eq!(t.density(500.0), 1.25);
        assert_eq!(t.density(3000.0), 1.5);
        let b = HuCalibration::parse("bilinear").unwrap();
        assert!((b.density(1500.0) - 1.9).abs() < 1e-5);
        assert_eq!(b.density(-400.0), HuCalibration::Water.density(-400.0));
        assert!(
            (b.density(5000.0) - b.density(3071.0)).abs() < 1e-6,
            "clamped"
        );
        assert_eq!(HuCalibration::Water.digest(), "water");
        assert_ne!(b.digest(), HuCalibration::Water.digest());
    }

    #[test]
    fn bad_tables_are_refused_by_name() {
        let e = HuTable::new("t", vec![(0.0, 1.0)]).unwrap_err().to_string();
        assert!(e.contains("at least two"), "{e}");
        let e = HuTable::new("t", vec![(0.0, 1.0), (0.0, 2.0)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("point 2") && e.contains("increase"), "{e}");
        let e = HuTable::new("t", vec![(0.0, -1.0), (1.0, 2.0)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("density >= 0"), "{e}");
        let e = HuCalibration::parse("no-such-table")
            .unwrap_err()
            .to_string();
        assert!(e.contains("water, bilinear"), "{e}");
        let dir = std::env::temp_dir().join(format!("lfdrr-hu-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let csv = dir.join("t.csv");
        std::fs::write(&csv, "hu,density_g_cm3\n-1000,0\n0,1\n1000,abc\n").unwrap();
        let e = HuCalibration::parse(csv.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 4") && e.contains("1000,abc"), "{e}");
        std::fs::write(
            &csv,
            "# a comment\nhu, density_g_cm3\n-1000,0\n\n2000,2.1\n",
        )
        .unwrap();
        let t = HuCalibration::parse(csv.to_str().unwrap()).unwrap();
        assert!((t.density(1000.0) - 1.4).abs() < 1e-6);
        std::fs::write(&csv, "hu,rho\n0,1\n").unwrap();
        let e = HuCalibration::parse(csv.to_str().unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("header"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
