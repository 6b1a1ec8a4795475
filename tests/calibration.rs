//! HU calibration against arithmetic done another way: a table that is twice the water model
//! over the CT's HU range doubles every exact DRR; a table's DRR is the water model's DRR of a
//! CT whose HU were mapped through the table by hand; and a table read from CSV is the one
//! given as points.

use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::physics::calibration::{HuCalibration, HuTable};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::volume::phantom::Phantom;
use lfdrr::volume::Volume;

fn phantom() -> Volume {
    Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 2)
        .unwrap()
}

fn drr(vol: &Volume) -> Vec<f32> {
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(48, 40, [320.0, 280.0], 1000.0, 1600.0).unwrap();
    ExactRenderer::new(vol).render(&geo.ray_fan(&Pose::new([3.0, -2.0, 5.0], [4.0, 1.0, -3.0])))
}

fn sum(v: &[f32]) -> f64 {
    v.iter().map(|&x| x as f64).sum()
}

#[test]
fn a_table_twice_water_doubles_every_drr() {
    let vol = phantom();
    let (lo, hi) = vol
        .hu
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &v| (l.min(v), h.max(v)));
    assert!(lo >= -1000.0 && hi <= 3000.0, "{lo} {hi}");
    let twice = HuTable::new("twice", vec![(-1000.0, 0.0), (3000.0, 8.0)]).unwrap();
    let water = drr(&vol);
    let doubled = drr(&vol.clone().with_calibration(HuCalibration::Table(twice)));
    assert!(sum(&water) > 1000.0, "the DRR sees the phantom");
    let max_d = water
        .iter()
        .zip(&doubled)
        .map(|(w, d)| (d - 2.0 * w).abs())
        .fold(0.0f32, f32::max);
    assert!((sum(&doubled) / sum(&water) - 2.0).abs() < 1e-6, "sums");
    assert!(max_d < 1e-3, "max |d| {max_d} mm");
}

#[test]
fn a_tables_drr_is_the_water_drr_of_the_mapped_ct() {
    let vol = phantom();
    let bilinear = HuCalibration::parse("bilinear").unwrap();
    let table = drr(&vol.clone().with_calibration(bilinear.clone()));
    // The same densities written as water-equivalent HU by hand.
    let mut mapped = vol.clone();
    for h in &mut mapped.hu {
        *h = (bilinear.density(*h) - 1.0) * 1000.0;
    }
    let by_hand = drr(&mapped);
    let rel = (table
        .iter()
        .zip(&by_hand)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum::<f64>()
        / by_hand.iter().map(|&b| (b as f64).powi(2)).sum::<f64>())
    .sqrt();
    let max_d = table
        .iter()
        .zip(&by_hand)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        rel < 1e-6 && max_d < 1e-3,
        "rel L2 {rel:e}, max |d| {max_d} mm"
    );
    // Above 0 HU the bilinear curve is less steep than the water model: its DRR is below it.
    assert!(sum(&table) < sum(&drr(&vol)));
}

#[test]
fn a_csv_table_is_its_points_and_fields_record_its_digest() {
    let dir = std::env::temp_dir().join(format!("lfdrr-calibration-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("tps.csv");
    std::fs::write(
        &csv,
        "hu,density_g_cm3\n-1000,0.001\n-100,0.93\n0,1.0\n100,1.07\n1500,1.9\n",
    )
    .unwrap();
    let read = HuCalibration::parse(csv.to_str().unwrap()).unwrap();
    let points = vec![
        (-1000.0, 0.001),
        (-100.0, 0.93),
        (0.0, 1.0),
        (100.0, 1.07),
        (1500.0, 1.9),
    ];
    let given = HuCalibration::Table(HuTable::new("given", points).unwrap());
    assert_eq!(
        read.digest(),
        given.digest(),
        "the digest is of the points, not the name"
    );
    let vol = phantom().with_calibration(read);
    let meta = lfdrr::lightfield::field::CtMeta::of(&vol);
    assert_eq!(meta.hu_calibration, given.digest());
    // A field of that CT refuses it under the water model, naming both calibrations.
    let why = lfdrr::lightfield::field::ct_mismatch(&meta, Some(&phantom())).unwrap();
    assert!(
        why.contains("HU calibration") && why.contains("water"),
        "{why}"
    );
    assert!(lfdrr::lightfield::field::ct_mismatch(&meta, Some(&vol)).is_none());
    // A water field's metadata is written as before (no key), and reads back as water.
    let water = lfdrr::lightfield::field::CtMeta::of(&phantom());
    let json = serde_json::to_value(&water).unwrap();
    assert!(json.get("hu_calibration").is_none(), "{json}");
    let back: lfdrr::lightfield::field::CtMeta = serde_json::from_value(json).unwrap();
    assert_eq!(back.hu_calibration, "water");
    std::fs::remove_dir_all(&dir).unwrap();
}
