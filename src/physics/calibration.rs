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
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut rows = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let header = rows.next().map(|(_, l)| l.replace(' ', ""));
        if header.as_deref() != Some("hu,density_g_cm3") {
            return Err(Error::format(
                path,
                "the first line must be the header `hu,density_g_cm3`",
            ));
        }
        let points = rows
            .map(|(n, l)| {
                let cols: Vec<&str> = l.split(',').map(str::trim).collect();
                let parse = |s: &str| s.parse::<f32>().ok();
                match cols.as_slice() {
                    [h, d] => parse(h).zip(parse(d)),
                    _ => None,
                }
                .ok_or_else(|| {
                    Error::format(
                        path,
                        format!("line {n}: `{l}` is not two numbers hu,density"),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        HuTable::new(path.display().to_string(), points)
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
            HuCalibration::Table(t) => {
                let mut h: u64 = 0xcbf2_9ce4_8422_2325;
                for (hu, rho) in &t.points {
                    for b in hu.to_le_bytes().into_iter().chain(rho.to_le_bytes()) {
                        h ^= b as u64;
                        h = h.wrapping_mul(0x0100_0000_01b3);
                    }
                }
                format!("table:{h:016x}")
            }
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
