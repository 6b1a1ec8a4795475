//! Absolute accuracy of every light field against the ray-march that baked it (the same kernel,
//! step and sampling): the ratio of image sums, the relative L2 error and the largest pixel
//! error, at the centre of the projection space and at its bounds (largest translations and
//! rotations). Correlation alone is blind to a gain or an offset; these are not.
//!
//! Tolerances are stated per parameterization from what these lattices give (printed by the
//! test): about twice the worst value seen over the poses, so a regression of the sampling or the
//! interpolation (or a dropped scale, a wrong plane, a shifted lattice) fails them.

mod common;

use common::gpu;
use lfdrr::geometry::space::ProjectionSpace;
use lfdrr::geometry::{BeamGeometry, Detector, Frame, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::field::AnyField;
use lfdrr::lightfield::layout::{DirGrid, DppConfig, DppLayout, Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession};
use lfdrr::render::projector::{Projector, Raymarch};
use lfdrr::render::raymarch::{GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::volume::phantom::Phantom;

/// The largest |sum ratio - 1|, relative L2 and max |d| (mm) a parameterization may show.
#[derive(Clone, Copy, Debug)]
struct Tolerance {
    sum: f64,
    rel_l2: f64,
    max_abs_mm: f64,
}

fn space() -> ProjectionSpace {
    ProjectionSpace {
        field_mm: [160.0, 160.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    }
}

/// The centre and the bounds of the space: each translation at its limit, a rotation of tau
/// about each axis, and a corner of everything at once (near-tau rotation about a diagonal).
fn poses(sp: &ProjectionSpace) -> Vec<Pose> {
    let [px, py, pz] = sp.pd_max_mm;
    let t = sp.tau_deg;
    // Three rotations of 0.55 tau compose to an angle just under tau.
    let d = 0.55 * t;
    vec![
        Pose::IDENTITY,
        Pose::new([0.0; 3], [px, 0.0, 0.0]),
        Pose::new([0.0; 3], [0.0, -py, 0.0]),
        Pose::new([0.0; 3], [0.0, 0.0, pz]),
        Pose::new([t, 0.0, 0.0], [0.0; 3]),
        Pose::new([0.0, -t, 0.0], [0.0; 3]),
        Pose::new([0.0, 0.0, t], [0.0; 3]),
        Pose::new([d, d, -d], [px, -py, pz]),
    ]
}

fn stats(lf: &[f32], rm: &[f32]) -> (f64, f64, f64) {
    let (mut s_lf, mut s_rm, mut d2, mut r2, mut max) = (0.0, 0.0, 0.0, 0.0, 0.0f64);
    for (a, b) in lf.iter().zip(rm) {
        let (a, b) = (*a as f64, *b as f64);
        s_lf += a;
        s_rm += b;
        d2 += (a - b) * (a - b);
        r2 += b * b;
        max = max.max((a - b).abs());
    }
    ((s_lf / s_rm - 1.0).abs(), (d2 / r2).sqrt(), max)
}

#[test]
fn every_light_field_matches_its_ray_march_in_absolute_terms() {
    let ctx = gpu();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let vol = Phantom::thorax()
        .voxelize([48, 40, 48], [6.0, 5.0, 5.0], 1)
        .unwrap();
    let sp = space();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(48, 48, sp.field_mm, sp.d_si_mm, 1600.0).unwrap();
    let frame = Frame::of(&geo);
    let gv = GpuVolume::upload(dev, q, &vol, TexelFormat::R32Float).unwrap();
    let ct = BakeCt::new(&vol, &gv, &frame);
    let dir = common::scratch("test-accuracy", "fields");
    let opts = BakeOptions::default();

    let p2 = dir.join("2pp.zarr");
    let l2 = Slab2ppLayout::new(
        &sp,
        Slab2ppConfig {
            z_st_mm: -40.0,
            z_uv_mm: 110.0,
            st_step_mm: 4.0,
            uv_step_mm: 4.0,
        },
    )
    .unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(dev, Sampling::Manual).unwrap();
    bake(dev, q, &baker, &ct, &l2, &p2, &opts).unwrap();
    let mut fields = vec![(
        "2pp",
        p2,
        // Worst seen on lavapipe: sum 4.3e-4, rel L2 6.7e-3, max |d| 5.5 mm (the phantom's
        // 5-6 mm voxels make sharp edges; WEPL up to ~300 mm).
        Tolerance {
            sum: 1e-3,
            rel_l2: 1.3e-2,
            max_abs_mm: 11.0,
        },
    )];
    let baker = GpuBaker::<DppLayout>::new(dev, Sampling::Manual).unwrap();
    for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
        let path = dir.join(format!("{}.zarr", grid.parameterization()));
        let l = DppLayout::new(
            &sp,
            DppConfig {
                grid,
                dir_step_deg: 1.0,
                pos_step_mm: 4.0,
            },
        )
        .unwrap();
        bake(dev, q, &baker, &ct, &l, &path, &opts).unwrap();
        // Worst seen on lavapipe (both grids): sum 3.2e-4, rel L2 7.0e-3, max |d| 6.9 mm.
        let tol = Tolerance {
            sum: 1e-3,
            rel_l2: 1.4e-2,
            max_abs_mm: 14.0,
        };
        fields.push((grid.parameterization(), path, tol));
    }

    let march = GpuRaymarcher::new(dev, Sampling::Manual).unwrap();
    let reference = Raymarch::new(dev, q, &march, &gv, opts.step_vox);
    let poses = poses(&sp);
    let rm = reference.project(&geo, &poses).unwrap();
    let n_px = geo.detector.len();
    let renderers = Renderers::default();
    for (name, path, tol) in &fields {
        let field = AnyField::open(path, Some(&vol)).unwrap();
        assert_eq!(field.common().parameterization, *name);
        let session =
            FieldSession::of_field(dev, q, field, None, &renderers, DeviceChoice::Gpu).unwrap();
        let lf = session.projector(dev, q).project(&geo, &poses).unwrap();
        let mut worst = (0.0f64, 0.0f64, 0.0f64);
        for (i, pose) in poses.iter().enumerate() {
            let (sum, rel_l2, max_abs) =
                stats(&lf[i * n_px..(i + 1) * n_px], &rm[i * n_px..(i + 1) * n_px]);
            eprintln!(
                "{name} at {pose}: |sum ratio - 1| {sum:.2e}, rel L2 {rel_l2:.2e}, max |d| {max_abs:.3} mm"
            );
            worst = (worst.0.max(sum), worst.1.max(rel_l2), worst.2.max(max_abs));
            assert!(
                sum <= tol.sum && rel_l2 <= tol.rel_l2 && max_abs <= tol.max_abs_mm,
                "{name} at {pose}: sum {sum:.2e}, rel L2 {rel_l2:.2e}, max |d| {max_abs:.3} mm \
                 beyond {tol:?}"
            );
        }
        eprintln!("{name}: worst over the poses {worst:?} (tolerance {tol:?})");
    }
}
