//! The automatic bake step (`lfdrr bake --step auto`, the default): half the lattice's finest
//! step in mm, as voxels along the field's rays, within 0.5..=2 voxels. GPU-less: the step is
//! computed here by hand from the voxel spacing and the rays of the reference space, and
//! compared with `bake::auto_step_vox`.

use glam::{DMat3, DVec3};
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::Frame;
use lfdrr::lightfield::bake::{
    auto_step_vox, mm_per_voxel_step, BakeStep, AUTO_STEP_MAX_VOX, AUTO_STEP_MIN_VOX,
};
use lfdrr::lightfield::layout::{DirGrid, DppConfig, DppLayout, Slab2ppConfig, Slab2ppLayout};
use lfdrr::volume::Volume;

fn volume(spacing_mm: [f64; 3]) -> Volume {
    Volume::new(
        [8, 8, 8],
        spacing_mm,
        DVec3::ZERO,
        DMat3::IDENTITY,
        vec![0.0; 512],
        None,
    )
    .unwrap()
}

fn frame(gantry_deg: f64) -> Frame {
    Frame {
        gantry_deg,
        isocenter_mm: [3.5, 3.5, 3.5],
    }
}

fn two_plane(st_step_mm: f64, uv_step_mm: f64) -> Slab2ppLayout {
    let config = Slab2ppConfig {
        z_st_mm: -70.0,
        z_uv_mm: 180.0,
        st_step_mm,
        uv_step_mm,
    };
    Slab2ppLayout::new(&ProjectionSpace::REFERENCE, config).unwrap()
}

/// mm per voxel of step along the reference space's corner ray through voxels of `spacing`
/// (LPS x, y, z) when the beam runs along `beam_axis` (the other two axes carry the field's
/// two half-widths; the field is square, so which carries which does not matter).
fn corner_mm_per_voxel(spacing: [f64; 3], beam_axis: usize) -> f64 {
    let sp = ProjectionSpace::REFERENCE;
    let (half, d) = (0.5 * sp.field_mm[0], sp.d_si_mm);
    let mut voxels = [half, half, half];
    voxels[beam_axis] = d;
    let in_voxels: f64 = (0..3).map(|a| (voxels[a] / spacing[a]).powi(2)).sum();
    (2.0 * half * half + d * d).sqrt() / in_voxels.sqrt()
}

#[test]
fn mm_per_voxel_step_follows_the_spacing_along_the_rays() {
    // Isotropic voxels: one voxel is one voxel size in every direction.
    let sp = ProjectionSpace::REFERENCE;
    for g in [0.0, 37.0, 90.0] {
        let v = mm_per_voxel_step(&volume([1.5; 3]), &frame(g), &sp);
        assert!((v - 1.5).abs() < 1e-12, "gantry {g}: {v}");
    }
    // The chest CT's voxels: at gantry 0 the beam runs along LPS y (AP), at 90 along x (LR);
    // both 0.703 mm, the corner rays lean toward the 2.5 mm slices.
    let chest = [0.703125, 0.703125, 2.5];
    for (g, axis) in [(0.0, 1), (90.0, 0)] {
        let v = mm_per_voxel_step(&volume(chest), &frame(g), &sp);
        let want = corner_mm_per_voxel(chest, axis);
        assert!((v - want).abs() < 1e-9, "gantry {g}: {v} against {want}");
        assert!(v > 0.703125 && v < 0.71, "{v}");
    }
}

#[test]
fn auto_step_is_half_the_finest_lattice_step_within_its_bounds() {
    let chest = volume([0.703125, 0.703125, 2.5]);
    let mm = corner_mm_per_voxel([0.703125, 0.703125, 2.5], 1);
    // The chest CT's 32 MiB field: st 2.03 mm, uv 4.05 mm -> 1.015 mm = 1.44 voxels.
    let s = auto_step_vox(&two_plane(2.03, 4.05), &chest, &frame(0.0));
    assert!((s as f64 - 0.5 * 2.03 / mm).abs() < 1e-5, "{s}");
    assert!((1.4..1.5).contains(&s), "{s}");
    // The finer of the two plane steps counts.
    let t = auto_step_vox(&two_plane(4.05, 2.03), &chest, &frame(0.0));
    assert_eq!(s, t);
    // A coarse lattice is capped at 2 voxels.
    let s = auto_step_vox(&two_plane(10.0, 10.0), &chest, &frame(0.0));
    assert_eq!(s, AUTO_STEP_MAX_VOX);
    // Coarse voxels under a finer lattice (the tests' 6 x 5 x 5 mm phantom, 2.5 mm lattice)
    // keep the ray-march's 0.5 voxels.
    let phantom = volume([6.0, 5.0, 5.0]);
    let s = auto_step_vox(&two_plane(2.5, 2.5), &phantom, &frame(0.0));
    assert_eq!(s, AUTO_STEP_MIN_VOX);
    assert_eq!(AUTO_STEP_MIN_VOX, lfdrr::render::raymarch::STEP_DEFAULT_VOX);
    // DPP: its positional step.
    let dpp = DppLayout::new(
        &ProjectionSpace::REFERENCE,
        DppConfig {
            grid: DirGrid::Spherical,
            dir_step_deg: 1.0,
            pos_step_mm: 2.0,
        },
    )
    .unwrap();
    let s = auto_step_vox(&dpp, &chest, &frame(0.0));
    assert!((s as f64 - 1.0 / mm).abs() < 1e-5, "{s}");
    // `--step` given: as given.
    assert_eq!(BakeStep::Voxels(0.7).voxels(&dpp, &chest, &frame(0.0)), 0.7);
    assert_eq!(BakeStep::Auto.voxels(&dpp, &chest, &frame(0.0)), s);
}

#[test]
fn bake_step_parses_auto_or_positive_voxels() {
    assert_eq!("auto".parse::<BakeStep>(), Ok(BakeStep::Auto));
    assert_eq!("1.5".parse::<BakeStep>(), Ok(BakeStep::Voxels(1.5)));
    for bad in ["0", "-1", "nan", "inf", "fine", ""] {
        let e = bad.parse::<BakeStep>().expect_err(bad);
        assert!(e.contains("auto") && e.contains(bad), "{bad}: {e}");
    }
}
