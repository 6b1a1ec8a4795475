//! 2PP automatic configuration (thesis §5.2): eps1 against brute force, its zeros and scaling, the
//! planner's budget and ordering, and the thesis's finding on the reference space. No GPU.

use std::time::Instant;

use glam::{DMat3, DVec3};
use lfdrr::geometry::space::{Line, ProjectionSpace, SplitMix};
use lfdrr::geometry::BeamGeometry;
use lfdrr::lightfield::layout::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::plan::{
    ct_z_range_beam, eps1_2pp, eps1_lattice, eps1_stats, format_candidates, lattice_line, plan_2pp,
    PlanOptions,
};
use lfdrr::volume::Volume;

const MIB: u64 = 1024 * 1024;

/// The chest CT's z_b extent (HFS, gantry 0, isocenter at the volume centre): its
/// anterior-posterior extent, 512 x 0.703125 mm = 360 mm, centred on the isocenter. Read once from
/// ../shared/data/chest_ct.nii.gz through `ct_z_range_beam` (see `chest_ct_z_range_from_file`).
const CHEST_Z_RANGE: [f64; 2] = [-180.0, 180.0];

fn config() -> Slab2ppConfig {
    Slab2ppConfig {
        z_st_mm: 0.0,
        z_uv_mm: 250.0,
        st_step_mm: 2.0,
        uv_step_mm: 2.5,
    }
}

/// eps1 by a fine midpoint Riemann sum of the lateral distance between the line and the stored
/// ray through the nearest lattice points.
fn eps1_brute(c: &Slab2ppConfig, line: &Line, z: [f64; 2], n: usize) -> f64 {
    let round = |x: f64, h: f64| (x / h).round() * h;
    let st = line.at_z(c.z_st_mm);
    let uv = line.at_z(c.z_uv_mm);
    let approx = lattice_line(
        c,
        [round(st[0], c.st_step_mm), round(st[1], c.st_step_mm)],
        [round(uv[0], c.uv_step_mm), round(uv[1], c.uv_step_mm)],
    );
    let h = (z[1] - z[0]) / n as f64;
    (0..n)
        .map(|i| {
            let zi = z[0] + (i as f64 + 0.5) * h;
            let (p, q) = (line.at_z(zi), approx.at_z(zi));
            (p[0] - q[0]).hypot(p[1] - q[1]) * h
        })
        .sum()
}

#[test]
fn ct_z_range_is_the_box_extent_along_the_beam() {
    // The chest CT's grid (512 x 512 x 133 at 0.703 x 0.703 x 2.5 mm) emulated by a tiny grid of
    // the same extent; HFS gantry 0 puts z_b along the CT's anterior direction (-y LPS).
    let (dims, spacing) = ([8, 8, 2], [64.0 * 0.703125, 64.0 * 0.703125, 133.0 * 1.25]);
    let origin = DVec3::new(-157.5, -180.0 + 22.5, 40.0);
    let vol = Volume::new(dims, spacing, origin, DMat3::IDENTITY, vec![0.0; 128], None).unwrap();
    let z = ct_z_range_beam(
        &vol,
        &BeamGeometry::reference(vol.center_mm()).ct_from_beam(),
    );
    assert!(
        (z[0] + 180.0).abs() < 1e-9 && (z[1] - 180.0).abs() < 1e-9,
        "{z:?}"
    );
    // Off-centre isocenter shifts it; gantry 90 reads the lateral extent instead.
    let mut g = BeamGeometry::reference(vol.center_mm() + DVec3::new(0.0, -30.0, 0.0));
    let z = ct_z_range_beam(&vol, &g.ct_from_beam());
    assert!(
        (z[0] + 210.0).abs() < 1e-9 && (z[1] - 150.0).abs() < 1e-9,
        "{z:?}"
    );
    g.gantry_deg = 90.0;
    let z = ct_z_range_beam(&vol, &g.ct_from_beam());
    assert!((z[1] - z[0] - 360.0).abs() < 1e-9, "{z:?}");
}

/// Reads the real CT (a few seconds): the hard-coded range above comes from here.
#[test]
#[ignore = "reads the 34 MB chest CT; run with --ignored to re-derive CHEST_Z_RANGE"]
fn chest_ct_z_range_from_file() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/chest_ct.nii.gz");
    let vol = lfdrr::volume::load(&path).unwrap();
    let z = ct_z_range_beam(
        &vol,
        &BeamGeometry::reference(vol.center_mm()).ct_from_beam(),
    );
    eprintln!(
        "chest CT {:?} {:?}: z_b range {z:?}",
        vol.dims, vol.spacing_mm
    );
    assert!((z[0] - CHEST_Z_RANGE[0]).abs() < 1e-6 && (z[1] - CHEST_Z_RANGE[1]).abs() < 1e-6);
}

#[test]
fn eps1_is_zero_for_lattice_rays() {
    let sp = ProjectionSpace::REFERENCE;
    let c = config();
    let layout = Slab2ppLayout::new(&sp, c).unwrap();
    for (i, j, k, l) in [(0, 0, 0, 0), (3, 7, -5, 12), (40, 11, 20, -30)] {
        let line = layout.sample_line(i, j, k, l);
        assert!(eps1_2pp(&layout, &line, CHEST_Z_RANGE) < 1e-9);
        assert!(eps1_lattice(&c, &line, CHEST_Z_RANGE) < 1e-9);
    }
    // A ray off the lattice is not.
    let line = lattice_line(&c, [0.7, -0.3], [1.1, 0.4]);
    assert!(eps1_lattice(&c, &line, CHEST_Z_RANGE) > 1.0);
}

#[test]
fn eps1_matches_brute_force_and_the_layout() {
    let sp = ProjectionSpace::REFERENCE;
    let mut rng = SplitMix(7);
    let configs = [
        config(),
        Slab2ppConfig {
            z_st_mm: 180.0,
            z_uv_mm: -70.0,
            st_step_mm: 1.3,
            uv_step_mm: 3.1,
        },
        Slab2ppConfig {
            z_st_mm: -180.0,
            z_uv_mm: 320.0,
            st_step_mm: 4.0,
            uv_step_mm: 2.0,
        },
    ];
    for c in configs {
        let layout = Slab2ppLayout::new(&sp, c).unwrap();
        for _ in 0..40 {
            let line = sp.sample_ray(&mut rng).2;
            let e = eps1_lattice(&c, &line, CHEST_Z_RANGE);
            let b = eps1_brute(&c, &line, CHEST_Z_RANGE, 100_000);
            assert!((e - b).abs() <= 1e-6 * b + 1e-9, "{c:?}: {e} vs brute {b}");
            let el = eps1_2pp(&layout, &line, CHEST_Z_RANGE);
            assert!((e - el).abs() <= 1e-9 * e + 1e-12, "{e} vs layout {el}");
        }
    }
}

#[test]
fn eps1_shrinks_with_the_steps() {
    let sp = ProjectionSpace::REFERENCE;
    let c = config();
    let mut last = f64::INFINITY;
    for scale in [2.0, 1.0, 0.5, 0.25] {
        let cs = Slab2ppConfig {
            st_step_mm: c.st_step_mm * scale,
            uv_step_mm: c.uv_step_mm * scale,
            ..c
        };
        let s = eps1_stats::<Slab2ppLayout>(&cs, &sp, CHEST_Z_RANGE, 4000, 3);
        assert_eq!(s.n, 4000);
        assert!(s.p99_mm2 >= s.mean_mm2);
        assert!((s.mean_dev_mm * 360.0 - s.mean_mm2).abs() < 1e-9 * s.mean_mm2);
        // Linear in the steps: halving them halves eps1 (to sampling noise).
        if last.is_finite() {
            let r = last / s.mean_mm2;
            assert!((r - 2.0).abs() < 0.15, "scale {scale}: ratio {r}");
        }
        last = s.mean_mm2;
    }
}

#[test]
fn planner_respects_the_budget_and_sorts() {
    let sp = ProjectionSpace::REFERENCE;
    let opts = PlanOptions {
        n_rays: 1000,
        ratios: vec![0.5, 1.0, 2.0],
        separations_mm: vec![100.0, 250.0],
        anchors: vec![0.0, 1.0],
        ..PlanOptions::default()
    };
    let budget = 64 * MIB;
    let t = Instant::now();
    let cands = plan_2pp(&sp, CHEST_Z_RANGE, budget, 4, &opts).unwrap();
    eprintln!(
        "small plan: {} candidates in {:?}",
        cands.len(),
        t.elapsed()
    );
    assert!(!cands.is_empty());
    for c in &cands {
        assert!(c.bytes <= budget && c.bytes == c.samples * 4, "{c:?}");
        // Each is (nearly) the finest that fits: 1% finer steps no longer do.
        let finer = Slab2ppConfig {
            st_step_mm: c.config.st_step_mm * 0.99,
            uv_step_mm: c.config.uv_step_mm * 0.99,
            ..c.config
        };
        let n = Slab2ppLayout::new(&sp, finer)
            .map(|l| l.total_samples)
            .unwrap_or(u64::MAX);
        assert!(n * 4 > budget, "{:?} could be finer", c.config);
        let layout = Slab2ppLayout::new(&sp, c.config).unwrap();
        assert_eq!(layout.total_samples, c.samples);
    }
    assert!(cands
        .windows(2)
        .all(|w| w[0].eps1.mean_mm2 <= w[1].eps1.mean_mm2));
    // A budget nothing fits is refused, naming it.
    let e = plan_2pp(&sp, CHEST_Z_RANGE, 1000, 2, &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("budget"), "{e}");
    let table = format_candidates(&cands, CHEST_Z_RANGE, 5);
    assert!(table.lines().count() == 3 + 5 + 2, "{table}");
}

#[test]
fn thesis_finding_on_reference_space() {
    let sp = ProjectionSpace::REFERENCE;
    let budget = 512 * MIB;
    let t = Instant::now();
    let cands = plan_2pp(&sp, CHEST_Z_RANGE, budget, 2, &PlanOptions::default()).unwrap();
    eprintln!(
        "reference space, chest CT z {CHEST_Z_RANGE:?}, 512 MiB at 2 B/sample: {} candidates in {:?}",
        cands.len(),
        t.elapsed()
    );
    eprintln!("{}", format_candidates(&cands, CHEST_Z_RANGE, 25));
    // The thesis's configuration (one plane at the CT centre, the other 250 mm in front, 1:1).
    let mut thesis_vs_best = None;
    for (rank, c) in cands.iter().enumerate() {
        let cf = &c.config;
        let planes = [cf.z_st_mm, cf.z_uv_mm];
        if (planes == [0.0, 250.0] || planes == [250.0, 0.0]) && (c.ratio() - 1.0).abs() < 1e-9 {
            eprintln!(
                "thesis config st {:+} uv {:+} 1:1: rank {} of {}, eps1 {:.2} ± {:.2} mm², \
                 mean deviation {:.4} mm ({:+.1}% vs the best)",
                cf.z_st_mm,
                cf.z_uv_mm,
                rank + 1,
                cands.len(),
                c.eps1.mean_mm2,
                c.eps1.sem_mm2,
                c.eps1.mean_dev_mm,
                100.0 * (c.eps1.mean_mm2 / cands[0].eps1.mean_mm2 - 1.0)
            );
            thesis_vs_best = Some(c.eps1.mean_mm2 / cands[0].eps1.mean_mm2);
        }
    }
    let best = &cands[0];
    assert!(best.bytes <= budget);
    assert!(best.eps1.mean_dev_mm < 1.0, "{best:?}");
    // The recorded finding (docs/DESIGN.md §10): the best planes straddle the CT centre about
    // 200 mm apart at a 1:1 ratio, mean deviation about 0.47 mm, and the thesis layout is about
    // 25% worse in eps1.
    let centre = 0.5 * (CHEST_Z_RANGE[0] + CHEST_Z_RANGE[1]);
    let (a, b) = (best.config.z_st_mm - centre, best.config.z_uv_mm - centre);
    assert!(
        a * b < 0.0,
        "the best planes do not straddle the centre: {best:?}"
    );
    let sep = (a - b).abs();
    assert!(
        (150.0..=250.0).contains(&sep),
        "separation {sep} mm: {best:?}"
    );
    assert!(
        (0.75..=1.5).contains(&best.ratio()),
        "ratio {}: {best:?}",
        best.ratio()
    );
    assert!(
        (0.40..=0.55).contains(&best.eps1.mean_dev_mm),
        "mean deviation {} mm: {best:?}",
        best.eps1.mean_dev_mm
    );
    let worse = thesis_vs_best.expect("the thesis configuration is among the candidates");
    assert!(
        (1.10..=1.45).contains(&worse),
        "the thesis layout is {:.0}% worse than the best, recorded ~25%",
        100.0 * (worse - 1.0)
    );
}
