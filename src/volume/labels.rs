//! Label maps on a CT's grid (integer structure ids, read by any CT reader): DRRs of chosen
//! structures only (`--labels LABELS --label N[,M..]`).
//!
//! - [`keep_labels`]: the CT with every voxel outside the chosen labels set to air
//!   ([`AIR_HU`], water-equivalent density exactly 0): its DRR is the structures' own.
//! - [`indicator`]: 0 HU (density exactly 1) inside the labels, air outside: the WEPL of its DRR
//!   is the structures' path length along each ray, in mm (`--quantity path-length`).
//!
//! Either is a [`Volume`] like any other: every renderer, the baker and the light fields take it
//! unchanged, and a field baked from it pins its content hash.

use super::Volume;
use crate::error::{Error, Result};

/// Hounsfield units of air: water-equivalent density `(1 + HU/1000)+` = 0 exactly.
pub const AIR_HU: f32 = -1000.0;

/// Largest difference (mm) between the CT's and the label map's voxel placement.
const GRID_TOLERANCE_MM: f64 = 1e-3;

/// Refuses a label map that is not on the CT's voxel grid (dims and placement).
pub fn check_same_grid(ct: &Volume, labels: &Volume) -> Result<()> {
    let name = |v: &Volume| {
        v.source
            .as_ref()
            .map_or_else(|| "(in memory)".into(), |p| p.display().to_string())
    };
    if ct.dims != labels.dims {
        return Err(Error::param(
            "labels",
            format!(
                "{} has {:?} voxels, the CT {} {:?}: the label map must be on the CT's grid \
                 (resample it first)",
                name(labels),
                labels.dims,
                name(ct),
                ct.dims
            ),
        ));
    }
    let d = (ct.world_from_voxel - labels.world_from_voxel)
        .to_cols_array()
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if d > GRID_TOLERANCE_MM {
        return Err(Error::param(
            "labels",
            format!(
                "{} places its voxels up to {d:.4} mm (per index) away from the CT's: the label \
                 map must be on the CT's grid",
                name(labels)
            ),
        ));
    }
    Ok(())
}

/// Parses label ids: `5`, `5,7,9`, ranges `10-20` (inclusive), or a mix (`1,10-12`).
pub fn parse_ids(s: &str) -> Result<Vec<i64>> {
    let bad = |p: &str, why: &str| Error::param("label", format!("`{s}`: `{p}` {why}"));
    let mut ids = Vec::new();
    for p in s.split(',').map(str::trim) {
        if p.is_empty() {
            return Err(bad(p, "is empty"));
        }
        let (a, b) = match p.get(1..).and_then(|rest| rest.find('-')) {
            Some(i) => (&p[..i + 1], &p[i + 2..]),
            None => (p, p),
        };
        let a: i64 = a.trim().parse().map_err(|_| bad(p, "is not an integer"))?;
        let b: i64 = b.trim().parse().map_err(|_| bad(p, "is not an integer"))?;
        if b < a || b - a > 100_000 {
            return Err(bad(p, "is not a range low-high of at most 100000 ids"));
        }
        ids.extend(a..=b);
    }
    ids.sort_unstable();
    ids.dedup();
    Ok(ids)
}

/// Which voxels of `labels` carry one of `ids` (labels must be whole numbers).
fn inside(labels: &Volume, ids: &[i64]) -> Result<Vec<bool>> {
    if ids.is_empty() {
        return Err(Error::param("label", "no label ids given"));
    }
    let mut present = vec![false; ids.len()];
    let mut out = Vec::with_capacity(labels.hu.len());
    for (n, &v) in labels.hu.iter().enumerate() {
        if v.fract() != 0.0 {
            return Err(Error::param(
                "labels",
                format!("voxel {n} holds {v}: a label map holds whole numbers (is this a CT?)"),
            ));
        }
        let hit = ids.binary_search(&(v as i64));
        if let Ok(i) = hit {
            present[i] = true;
        }
        out.push(hit.is_ok());
    }
    if !present.iter().any(|p| *p) {
        return Err(Error::param(
            "label",
            format!("none of the labels {ids:?} occurs in the label map"),
        ));
    }
    let missing: Vec<i64> = ids
        .iter()
        .zip(&present)
        .filter(|(_, p)| !**p)
        .map(|(i, _)| *i)
        .collect();
    if !missing.is_empty() {
        tracing::warn!("labels {missing:?} do not occur in the label map");
    }
    Ok(out)
}

/// The CT with every voxel outside labels `ids` of `labels` set to [`AIR_HU`].
pub fn keep_labels(ct: &Volume, labels: &Volume, ids: &[i64]) -> Result<Volume> {
    check_same_grid(ct, labels)?;
    let keep = inside(labels, ids)?;
    let mut out = ct.clone();
    for (v, k) in out.hu.iter_mut().zip(keep) {
        if !k {
            *v = AIR_HU;
        }
    }
    Ok(out)
}

/// 0 HU (density 1) inside labels `ids`, [`AIR_HU`] outside, on the label map's grid: the
/// WEPL of its DRR is the labels' path length (mm).
pub fn indicator(labels: &Volume, ids: &[i64]) -> Result<Volume> {
    let keep = inside(labels, ids)?;
    let mut out = labels
        .clone()
        .with_calibration(crate::physics::HuCalibration::Water);
    for (v, k) in out.hu.iter_mut().zip(keep) {
        *v = if k { 0.0 } else { AIR_HU };
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    fn vol(hu: Vec<f32>) -> Volume {
        Volume::new([2, 2, 1], [1.0; 3], DVec3::ZERO, DMat3::IDENTITY, hu, None).unwrap()
    }

    #[test]
    fn ids_and_masks() {
        assert_eq!(parse_ids("5").unwrap(), vec![5]);
        assert_eq!(parse_ids("3, 1,10-12,11").unwrap(), vec![1, 3, 10, 11, 12]);
        assert_eq!(parse_ids("-2--1").unwrap(), vec![-2, -1]);
        for bad in ["", "a", "5-3", "1,,2", "1-x"] {
            assert!(parse_ids(bad).is_err(), "{bad:?} accepted");
        }
        let ct = vol(vec![100.0, 200.0, 300.0, 400.0]);
        let labels = vol(vec![0.0, 7.0, 8.0, 7.0]);
        assert_eq!(
            keep_labels(&ct, &labels, &[7]).unwrap().hu,
            vec![AIR_HU, 200.0, AIR_HU, 400.0]
        );
        assert_eq!(
            indicator(&labels, &[7, 8]).unwrap().hu,
            vec![AIR_HU, 0.0, 0.0, 0.0]
        );
        assert!(keep_labels(&ct, &labels, &[9]).is_err());
        assert!(keep_labels(&ct, &ct, &[100]).is_ok());
        let frac = vol(vec![0.5, 7.0, 8.0, 7.0]);
        assert!(indicator(&frac, &[7])
            .unwrap_err()
            .to_string()
            .contains("whole numbers"));
        let other = Volume::new(
            [2, 2, 1],
            [2.0; 3],
            DVec3::ZERO,
            DMat3::IDENTITY,
            vec![7.0; 4],
            None,
        )
        .unwrap();
        assert!(keep_labels(&ct, &other, &[7])
            .unwrap_err()
            .to_string()
            .contains("grid"));
    }
}
