//! `lfdrr experiment registration` on the phantom (2 targets, 3 starts, a 32² detector): every
//! method registers every target from the same protocol starts, and the report's aggregates
//! (success counts, medians, moved-in starts, paired counts and differences) are those
//! recomputed here from its CSV.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::path::Path;

use common::{lfdrr, run_status as run};

/// One CSV row, by column name.
struct Row {
    method: String,
    views: usize,
    target: usize,
    start: usize,
    mtre_start: f64,
    clamped: bool,
    mtre: f64,
}

fn rows(csv: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(csv).unwrap();
    let mut lines = text.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Row {
                method: f[col("method")].into(),
                views: f[col("views")].parse().unwrap(),
                target: f[col("target")].parse().unwrap(),
                start: f[col("start")].parse().unwrap(),
                mtre_start: f[col("mtre_start_mm")].parse().unwrap(),
                clamped: f[col("start_clamped")].parse().unwrap(),
                mtre: f[col("mtre_mm")].parse().unwrap(),
            }
        })
        .collect()
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// The cells of the Markdown table row that starts with `| {first} | {second} |`, under the
/// heading `section`.
fn cells(md: &str, section: &str, first: &str, second: &str) -> Vec<String> {
    let body = md.split(section).nth(1).expect(section);
    let body = body.split("\n## ").next().unwrap();
    let line = (body.lines())
        .find(|l| l.starts_with(&format!("| {first} | {second} |")))
        .unwrap_or_else(|| panic!("no row {first} | {second} in {section}:\n{body}"));
    let cells: Vec<String> = line.split('|').map(|c| c.trim().to_string()).collect();
    cells[1..cells.len() - 1].to_vec()
}

#[test]
fn the_report_is_its_csv_aggregated() {
    let d = common::scratch("experiment", "registration");
    let vol = lfdrr::volume::phantom::Phantom::thorax()
        .voxelize([40, 30, 32], [8.0; 3], 1)
        .unwrap();
    let ct = d.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
    let (md, csv) = (d.join("r.md"), d.join("r.csv"));
    let (ok, err) = run(lfdrr()
        .args(["experiment", "registration", "--ct"])
        .arg(&ct)
        .args([
            "--downsample",
            "1",
            "--methods",
            "raymarch,2pp:2MiB",
            "--pixels",
            "32",
        ])
        .args(["--targets", "2", "--starts", "3", "--start-mtre-max", "12"])
        .args([
            "--views",
            "1",
            "--landscape-steps",
            "5",
            "--bootstrap",
            "200",
        ])
        .arg("--work-dir")
        .arg(d.join("work"))
        .arg("--out")
        .arg(&md)
        .arg("--csv")
        .arg(&csv)
        .arg("--landscapes-csv")
        .arg(d.join("l.csv"))
        .args(["--landscape-2d-steps", "5", "--landscape-poses", "1"])
        .arg("--landscapes-2d-csv")
        .arg(d.join("l2.csv")));
    assert!(ok, "{err}");
    let rows = rows(&csv);
    let md = std::fs::read_to_string(&md).unwrap();
    let methods = ["ray-march r16float h 0.5", "2PP 2 MiB"];
    assert_eq!(rows.len(), 2 * 2 * 3, "methods x targets x starts");
    // The protocol's starts: start k of 3 at initial mTRE (k + 0.5) / 3 x 12 mm, the same
    // starts for both methods.
    for r in &rows {
        let want = 12.0 * (r.start as f64 + 0.5) / 3.0;
        assert!(
            (r.mtre_start - want).abs() < 1e-3,
            "{} vs {want}",
            r.mtre_start
        );
        assert!(r.mtre.is_finite() && r.mtre >= 0.0);
    }
    for m in methods {
        let g: Vec<&Row> = rows
            .iter()
            .filter(|r| r.method == m && r.views == 1)
            .collect();
        assert_eq!(g.len(), 6, "{m}");
        let near: Vec<&&Row> = g.iter().filter(|r| r.mtre_start <= 10.0).collect();
        let ok1 = near.iter().filter(|r| r.mtre < 1.0).count();
        let ok2 = near.iter().filter(|r| r.mtre < 2.0).count();
        let c = cells(&md, "## Success and capture range", m, "1");
        assert_eq!(c[2], "6", "{m}: registrations");
        assert_eq!(c[3], format!("{ok1}/{}", near.len()), "{m}: < 1 mm");
        assert_eq!(c[4], format!("{ok2}/{}", near.len()), "{m}: < 2 mm");
        let finals: Vec<f64> = near.iter().map(|r| r.mtre).collect();
        let want: f64 = c[8].parse().unwrap();
        assert!((median(&finals) - want).abs() < 2e-3, "{m}: median {want}");
        let moved = g.iter().filter(|r| r.clamped).count();
        assert_eq!(c[13], moved.to_string(), "{m}: starts moved in");
    }
    // The field paired against the ray-march on the same targets and starts.
    let c = cells(
        &md,
        "## Paired against the ray-marches",
        methods[1],
        methods[0],
    );
    let pair = |a: &Row| {
        (rows.iter())
            .find(|b| b.method == methods[0] && b.target == a.target && b.start == a.start)
            .unwrap()
    };
    let pairs: Vec<(&Row, &Row)> = (rows.iter())
        .filter(|r| r.method == methods[1] && r.mtre_start <= 10.0)
        .map(|r| (r, pair(r)))
        .collect();
    assert_eq!(c[3], pairs.len().to_string());
    let diffs: Vec<f64> = pairs.iter().map(|(a, b)| a.mtre - b.mtre).collect();
    let med: f64 = c[4].split_whitespace().next().unwrap().parse().unwrap();
    assert!((median(&diffs) - med).abs() < 2e-3, "{med} vs {diffs:?}");
    let both = pairs
        .iter()
        .filter(|(a, b)| a.mtre < 1.0 && b.mtre < 1.0)
        .count();
    assert!(c[7].starts_with(&format!("{both} / ")), "{}", c[7]);
    // The 2-D slices: 4 pairs x 1 target x 2 measures per method, 5 x 5 points each.
    let slices = std::fs::read_to_string(d.join("l2.csv")).unwrap();
    assert_eq!(slices.lines().count(), 1 + 2 * 4 * 2 * 25);
    let c = cells(&md, "## 2-D similarity slices", methods[1], "gc");
    assert_eq!(c[2], "4", "slices");
    // Every line from the options: the detector, the levels and the space are stated.
    assert!(md.contains("Detector 32²"), "{md}");
    assert!(md.contains("pd_max [20.0, 20.0, 20.0] mm"), "{md}");
    assert!(md.contains("3 per target"), "{md}");
}
