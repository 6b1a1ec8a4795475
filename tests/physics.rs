//! The beam through two materials against closed forms from chord lengths: a water cylinder in
//! air and a water slab with a bone block behind it, at one energy and of a spectrum with both
//! detector kinds. Every renderer's `-ln(I/I0)` is compared with the sum over the spectrum's
//! bins of `w exp(-mu_w L_w - mu_b L_b)` written out here from the NIST tables, with `L_w`, `L_b`
//! the analytic chords times the densities.

mod common;

use glam::{DMat3, DVec3};
use lfdrr::geometry::{BeamGeometry, Detector, Pose, RayFanCt};
use lfdrr::physics::{Beam, DetectorResponse, Material, Quantity, Spectrum};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::materials::{beam_map, PartProjectors};
use lfdrr::render::projector::Raymarch;
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::render::DensityPart;
use lfdrr::volume::Volume;

/// 64³ voxels of 2 mm centred at the origin.
const N: usize = 64;
const H_MM: f64 = 2.0;
/// HU of the bone block: density 2.5 under the water calibration, all bone (fraction 1 above
/// 1000 HU by default).
const BONE_HU: f32 = 1500.0;
const BONE_DENSITY: f64 = 2.5;
/// The water slab spans y in [-40, 8) mm, the bone block y in [16, 32) mm and x < 0.
const WATER_Y_MM: (f64, f64) = (-40.0, 8.0);
const BONE_Y_MM: (f64, f64) = (16.0, 32.0);
const CYLINDER_R_MM: f64 = 40.0;

fn grid(hu_at: impl Fn(DVec3) -> f32) -> Volume {
    let origin = DVec3::splat(-(N as f64 - 1.0) * 0.5 * H_MM);
    let mut hu = Vec::with_capacity(N * N * N);
    for k in 0..N {
        for j in 0..N {
            for i in 0..N {
                hu.push(hu_at(
                    origin + DVec3::new(i as f64, j as f64, k as f64) * H_MM,
                ));
            }
        }
    }
    Volume::new([N; 3], [H_MM; 3], origin, DMat3::IDENTITY, hu, None).unwrap()
}

/// A water slab and a bone block behind its left half, voxel-aligned.
fn slabs() -> Volume {
    let inside = |v: f64, (lo, hi): (f64, f64)| v >= lo && v < hi;
    grid(|p| {
        if inside(p.y, WATER_Y_MM) {
            0.0
        } else if inside(p.y, BONE_Y_MM) && p.x < 0.0 {
            BONE_HU
        } else {
            -1000.0
        }
    })
}

/// A water cylinder along z, its partial voxels given the fraction of their area inside (8x8
/// sub-samples), so that its density integrates to the analytic chord.
fn cylinder() -> Volume {
    grid(|p| {
        let mut inside = 0;
        for a in 0..8 {
            for b in 0..8 {
                let x = p.x + ((a as f64 + 0.5) / 8.0 - 0.5) * H_MM;
                let y = p.y + ((b as f64 + 0.5) / 8.0 - 0.5) * H_MM;
                inside += (x * x + y * y <= CYLINDER_R_MM * CYLINDER_R_MM) as i32;
            }
        }
        -1000.0 + 1000.0 * inside as f32 / 64.0
    })
}

/// Chord (mm) of the line `s + t d` through the box `[lo, hi]`.
fn box_chord(s: DVec3, d: DVec3, lo: DVec3, hi: DVec3) -> f64 {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for a in 0..3 {
        let (ta, tb) = ((lo[a] - s[a]) / d[a], (hi[a] - s[a]) / d[a]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
    }
    (t1 - t0).max(0.0) * d.length()
}

/// Chord (mm) of the line `s + t d` through the infinite cylinder `x² + y² <= r²`.
fn cylinder_chord(s: DVec3, d: DVec3, r: f64) -> f64 {
    let (a, b, c) = (
        d.x * d.x + d.y * d.y,
        s.x * d.x + s.y * d.y,
        s.x * s.x + s.y * s.y - r * r,
    );
    let disc = b * b - a * c;
    if disc <= 0.0 {
        return 0.0;
    }
    2.0 * disc.sqrt() / a * d.length()
}

/// `(L_w, L_b)` per pixel (mm·g/cm³) of `chords` (water chord, bone chord) along each ray.
fn path_lengths(fan: &RayFanCt, chords: impl Fn(DVec3, DVec3) -> (f64, f64)) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for r in 0..fan.rows {
        for c in 0..fan.cols {
            let p = fan.pixel_mm(r as f64, c as f64);
            let (w, b) = chords(fan.source_mm, p - fan.source_mm);
            out.push((w, b * BONE_DENSITY));
        }
    }
    out
}

/// `-ln(I/I0)` written out from the tables: one bin at `energy_kev`, or the spectrum's bins
/// weighted by fluence (times E for an energy-integrating detector).
fn closed_form(beam: &Beam, (l_w, l_b): (f64, f64)) -> f64 {
    let mu = |m: Material, e: f64| m.mass_attenuation(e) / 10.0;
    match beam {
        Beam::Mono { energy_kev: e } => {
            mu(Material::Water, *e) * l_w + mu(Material::Bone, *e) * l_b
        }
        Beam::Poly(p) => {
            let s = &p.spectrum;
            let weight = |e: f64, f: f64| match p.detector {
                DetectorResponse::EnergyIntegrating => f * e,
                DetectorResponse::PhotonCounting => f,
            };
            let (mut num, mut den) = (0.0, 0.0);
            for (&e, &f) in s.energies_kev.iter().zip(&s.fluence) {
                num += weight(e, f)
                    * (-mu(Material::Water, e) * l_w - mu(Material::Bone, e) * l_b).exp();
                den += weight(e, f);
            }
            -(num / den).ln()
        }
        Beam::WaterEquivalent { mu_water_per_mm } => mu_water_per_mm * l_w,
    }
}

fn beams() -> Vec<Beam> {
    let poly = |s: &str, d| Beam::new(0.02, None, Some(Spectrum::parse(s).unwrap()), Some(d));
    vec![
        Beam::new(0.02, Some(60.0), None, None).unwrap(),
        Beam::new(0.02, Some(30.0), None, None).unwrap(),
        poly("70kvp", DetectorResponse::EnergyIntegrating).unwrap(),
        poly("120kvp", DetectorResponse::PhotonCounting).unwrap(),
    ]
}

/// The reference geometry with an 80 mm field of 48x40 pixels: every ray crosses the slabs
/// inside the box.
fn geometry() -> BeamGeometry {
    let mut geo = BeamGeometry::reference(DVec3::ZERO);
    geo.detector = Detector::from_field(48, 40, [80.0, 80.0], 1000.0, 1600.0).unwrap();
    geo
}

struct Errors {
    rel_l2: f64,
    max_abs: f64,
}

fn compare(got: &[f32], want: &[f64]) -> Errors {
    compare_where(got, want, &vec![true; want.len()])
}

/// [`compare`] over the pixels `keep` marks.
fn compare_where(got: &[f32], want: &[f64], keep: &[bool]) -> Errors {
    let (mut d2, mut w2, mut max_abs) = (0.0, 0.0, 0.0f64);
    for ((&g, &w), _) in got.iter().zip(want).zip(keep).filter(|(_, &k)| k) {
        d2 += (g as f64 - w).powi(2);
        w2 += w * w;
        max_abs = max_abs.max((g as f64 - w).abs());
    }
    Errors {
        rel_l2: (d2 / w2).sqrt(),
        max_abs,
    }
}

/// Renders `vol` under each beam with `projectors(part)` and checks it against the closed
/// form: within `tol` (rel L2, max |d|) over all pixels, and within `interior_tol` over those
/// whose ray passes no closer than a voxel to the bone block's side (where trilinear
/// interpolation blurs the step that the closed form and the exact renderer keep sharp).
fn check_all<P: lfdrr::render::projector::Projector>(
    what: &str,
    vol: &Volume,
    lengths: &[(f64, f64)],
    projectors: impl Fn(DensityPart) -> P,
    tol: (f64, f64),
    interior_tol: (f64, f64),
) {
    let geo = geometry();
    let interior = away_from_the_block_side(&geo);
    for beam in beams() {
        let parts = PartProjectors {
            parts: DensityPart::for_beam(&beam)
                .into_iter()
                .map(&projectors)
                .collect(),
        };
        let map = beam_map(&beam, vol);
        let got = parts
            .render(&map, Quantity::LineIntegral, &geo, &[Pose::IDENTITY])
            .unwrap();
        let want: Vec<f64> = lengths.iter().map(|&l| closed_form(&beam, l)).collect();
        let (all, inner) = (compare(&got, &want), compare_where(&got, &want, &interior));
        eprintln!(
            "{what}, {}: rel L2 {:.2e}, max |d| {:.2e} (of values up to {:.3}); away from the \
             block's side: rel L2 {:.2e}, max |d| {:.2e}",
            beam.describe(),
            all.rel_l2,
            all.max_abs,
            want.iter().cloned().fold(0.0, f64::max),
            inner.rel_l2,
            inner.max_abs,
        );
        for (e, (rel, abs)) in [(all, tol), (inner, interior_tol)] {
            assert!(
                e.rel_l2 < rel && e.max_abs < abs,
                "{what}, {}: rel L2 {:e}, max |d| {:e}",
                beam.describe(),
                e.rel_l2,
                e.max_abs
            );
        }
    }
}

/// Pixels whose ray crosses the plane x = 0 farther than one voxel from the bone block.
fn away_from_the_block_side(geo: &BeamGeometry) -> Vec<bool> {
    let fan = geo.ray_fan(&Pose::IDENTITY);
    let mut keep = Vec::new();
    for r in 0..fan.rows {
        for c in 0..fan.cols {
            let (s, p) = (fan.source_mm, fan.pixel_mm(r as f64, c as f64));
            let d = p - s;
            let x_at = |y: f64| s.x + d.x * (y - s.y) / d.y;
            let (x0, x1) = (x_at(BONE_Y_MM.0), x_at(BONE_Y_MM.1));
            keep.push(x0.min(x1) > H_MM || x0.max(x1) < -H_MM);
        }
    }
    keep
}

fn slab_lengths() -> Vec<(f64, f64)> {
    let half = N as f64 * H_MM / 2.0;
    let fan = geometry().ray_fan(&Pose::IDENTITY);
    path_lengths(&fan, |s, d| {
        let water = box_chord(
            s,
            d,
            DVec3::new(-half, WATER_Y_MM.0, -half),
            DVec3::new(half, WATER_Y_MM.1, half),
        );
        let bone = box_chord(
            s,
            d,
            DVec3::new(-half, BONE_Y_MM.0, -half),
            DVec3::new(0.0, BONE_Y_MM.1, half),
        );
        (water, bone)
    })
}

fn cylinder_lengths() -> Vec<(f64, f64)> {
    let fan = geometry().ray_fan(&Pose::IDENTITY);
    path_lengths(&fan, |s, d| (cylinder_chord(s, d, CYLINDER_R_MM), 0.0))
}

#[test]
fn the_exact_renderer_matches_the_closed_forms() {
    let slabs = slabs();
    check_all(
        "slabs, exact",
        &slabs,
        &slab_lengths(),
        |p| ExactRenderer::of_part(&slabs, p),
        (1e-5, 1e-4),
        (1e-5, 1e-4),
    );
    let cyl = cylinder();
    check_all(
        "cylinder, exact",
        &cyl,
        &cylinder_lengths(),
        |p| ExactRenderer::of_part(&cyl, p),
        // The voxelised cylinder's partial voxels: its chords are right to about a voxel's
        // area fraction, 1 mm of water at most.
        (1e-2, 0.08),
        (1e-2, 0.08),
    );
}

#[test]
fn the_raymarch_matches_the_closed_forms() {
    let ctx = common::gpu();
    let march = GpuRaymarcher::new(
        &ctx.device,
        GpuRaymarcher::preferred_sampling(&ctx.device, TexelFormat::R32Float),
    )
    .unwrap();
    for (what, vol, lengths, tol, interior_tol) in [
        (
            "slabs, ray-march",
            slabs(),
            slab_lengths(),
            (2e-2, 0.5),
            (1e-4, 1e-3),
        ),
        (
            "cylinder, ray-march",
            cylinder(),
            cylinder_lengths(),
            (1e-2, 0.08),
            (1e-2, 0.08),
        ),
    ] {
        let volumes: Vec<(DensityPart, GpuVolume)> = [
            DensityPart::Whole,
            DensityPart::Of(Material::Water),
            DensityPart::Of(Material::Bone),
        ]
        .into_iter()
        .map(|p| {
            let g = GpuVolume::upload_part(
                &ctx.device,
                &ctx.queue,
                &vol,
                p,
                TexelFormat::R32Float,
                true,
            );
            (p, g.unwrap())
        })
        .collect();
        check_all(
            what,
            &vol,
            &lengths,
            |p| {
                Raymarch::new(
                    &ctx.device,
                    &ctx.queue,
                    &march,
                    &volumes.iter().find(|v| v.0 == p).unwrap().1,
                    0.5,
                )
            },
            tol,
            interior_tol,
        );
    }
}

#[test]
fn sixty_kev_through_water_is_the_water_model_at_its_attenuation() {
    let vol = cylinder();
    let geo = geometry();
    let render = |beam: &Beam| {
        PartProjectors {
            parts: DensityPart::for_beam(beam)
                .into_iter()
                .map(|p| ExactRenderer::of_part(&vol, p))
                .collect(),
        }
        .render(
            &beam_map(beam, &vol),
            Quantity::LineIntegral,
            &geo,
            &[Pose::IDENTITY],
        )
        .unwrap()
    };
    let mono = render(&Beam::new(0.02, Some(60.0), None, None).unwrap());
    let water = render(&Beam::new(0.02059, None, None, None).unwrap());
    let e = compare(&mono, &water.iter().map(|&v| v as f64).collect::<Vec<_>>());
    assert!(e.rel_l2 < 1e-6 && e.max_abs < 1e-5, "rel L2 {:e}", e.rel_l2);
    assert!(
        water.iter().cloned().fold(0.0, f32::max) > 1.5,
        "the rays see the cylinder"
    );
}

#[test]
fn beam_hardening_shows_through_the_cylinder() {
    // Effective attenuation per mm of water (line integral / chord) along the central row:
    // falling with the chord for a spectrum, constant at one energy.
    let vol = cylinder();
    let geo = geometry();
    let fan = geo.ray_fan(&Pose::IDENTITY);
    // The water each ray crosses, as the voxelised cylinder holds it.
    let chords = ExactRenderer::new(&vol).render(&fan);
    let row = fan.rows as usize / 2;
    let cols = fan.cols as usize;
    for (beam, hardens) in [
        (Beam::new(0.02, Some(70.0), None, None).unwrap(), false),
        (
            Beam::new(0.02, None, Some(Spectrum::parse("70kvp").unwrap()), None).unwrap(),
            true,
        ),
    ] {
        let parts = PartProjectors {
            parts: DensityPart::for_beam(&beam)
                .into_iter()
                .map(|p| ExactRenderer::of_part(&vol, p))
                .collect(),
        };
        let img = parts
            .render(
                &beam_map(&beam, &vol),
                Quantity::LineIntegral,
                &geo,
                &[Pose::IDENTITY],
            )
            .unwrap();
        // From the edge of the cylinder to its middle: chords grow.
        let mut mu_eff: Vec<(f64, f64)> = (0..cols)
            .map(|c| (chords[row * cols + c] as f64, img[row * cols + c] as f64))
            .filter(|(chord, _)| *chord > 20.0)
            .map(|(chord, li)| (chord, li / chord))
            .collect();
        mu_eff.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (thin, thick) = (mu_eff[0], mu_eff[mu_eff.len() - 1]);
        eprintln!(
            "{}: mu_eff {:.5} /mm at {:.1} mm, {:.5} /mm at {:.1} mm",
            beam.describe(),
            thin.1,
            thin.0,
            thick.1,
            thick.0
        );
        if hardens {
            assert!(thick.1 < thin.1 * 0.99, "{thin:?} {thick:?}");
        } else {
            assert!((thick.1 / thin.1 - 1.0).abs() < 1e-5, "{thin:?} {thick:?}");
        }
    }
}

/// `shaders/beam_map.wgsl` against its CPU twin (`BeamMap::images_of_pairs`): path lengths
/// over a grid of the table's range and beyond it, a water part rounded below 0 and a NaN
/// (a read outside a field), for one energy and two spectra, both quantities.
#[test]
fn the_gpu_beam_map_equals_its_cpu_twin() {
    use lfdrr::gpu::kernel::storage_init;
    use lfdrr::render::beam_map::GpuBeamMap;
    let ctx = common::gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let range = [300.0f32, 60.0];
    let mut pairs = Vec::new();
    for i in 0..230 {
        for j in 0..50 {
            let (w, b) = (i as f32 * 1.77, j as f32 * 1.43);
            pairs.extend([w + b, b]);
        }
    }
    pairs.extend([5.0, 5.5, f32::NAN, f32::NAN, 0.0, 0.0, 460.0, 90.0]);
    let total: Vec<f32> = pairs.iter().step_by(2).copied().collect();
    let bone: Vec<f32> = pairs.iter().skip(1).step_by(2).copied().collect();
    let n = total.len();
    let tb = storage_init(dev, "total", bytemuck::cast_slice(&total));
    let bb = storage_init(dev, "bone", bytemuck::cast_slice(&bone));
    let stage = GpuBeamMap::new(dev).unwrap();
    let mut beams = beams();
    beams.remove(1);
    for beam in &beams {
        let map = std::sync::Arc::new(beam.map_over(range));
        for quantity in [Quantity::LineIntegral, Quantity::Intensity] {
            let want = map.images_of_pairs(quantity, &pairs).unwrap();
            let got: Vec<f32> = stage.apply(dev, q, &map, quantity, &tb, &bb, n).unwrap();
            assert_eq!(got.len(), n);
            let mut worst = 0.0f64;
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                if w.is_nan() {
                    assert!(g.is_nan(), "pixel {i}: {g} for NaN");
                    continue;
                }
                let d = (*g as f64 - *w as f64).abs() / (w.abs() as f64).max(1.0);
                worst = worst.max(d);
            }
            eprintln!(
                "{} {quantity:?}: worst |GPU - CPU| {worst:.1e}",
                beam.describe()
            );
            assert!(worst < 2e-6, "{} {quantity:?}: {worst:e}", beam.describe());
        }
    }
    let water = std::sync::Arc::new(Beam::new(0.02, None, None, None).unwrap().map_over(range));
    let e = stage
        .apply::<Vec<f32>>(dev, q, &water, Quantity::LineIntegral, &tb, &bb, n)
        .unwrap_err()
        .to_string();
    assert!(e.contains("nothing to map"), "{e}");
}
