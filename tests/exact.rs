//! The exact renderer against truth that is not itself: analytic chord lengths of constant
//! volumes, an independent textbook Siddon (sorted parametric crossings, midpoint voxel lookup),
//! the ellipsoid phantom's analytic integrals, and the hard cases (grazing, axis-parallel,
//! missing, 1-voxel-thick, metal, anisotropic spacing).

mod common;

use common::{constant_volume, random_volume, Rng};
use glam::{DMat3, DVec3};
use lfdrr::geometry::{BeamGeometry, Pose};
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::VoxelRay;
use lfdrr::volume::phantom::Phantom;

/// A ray in world mm from `a` toward `b`.
fn ray(vol: &lfdrr::volume::Volume, a: DVec3, b: DVec3) -> VoxelRay {
    let v = vol.voxel_from_world();
    VoxelRay {
        origin: v.transform_point3(a),
        dir: v.transform_vector3(b - a),
        mm_per_t: (b - a).length(),
    }
}

/// Independent reference: all plane crossings per axis, merged and sorted, each segment's voxel
/// found from its midpoint (Siddon 1985 / Jacobs style, no incremental state).
fn siddon_reference(vol: &lfdrr::volume::Volume, r: &VoxelRay) -> f64 {
    let dims = vol.dims;
    let mut ts = Vec::new();
    let (mut tmin, mut tmax) = (f64::NEG_INFINITY, f64::INFINITY);
    for (a, &n) in dims.iter().enumerate() {
        let lo = -0.5;
        let hi = n as f64 - 0.5;
        if r.dir[a] == 0.0 {
            if r.origin[a] < lo || r.origin[a] >= hi {
                return 0.0;
            }
            continue;
        }
        let (t0, t1) = ((lo - r.origin[a]) / r.dir[a], (hi - r.origin[a]) / r.dir[a]);
        tmin = tmin.max(t0.min(t1));
        tmax = tmax.min(t0.max(t1));
        for k in 0..=n {
            ts.push((k as f64 - 0.5 - r.origin[a]) / r.dir[a]);
        }
    }
    if tmax <= tmin {
        return 0.0;
    }
    ts.retain(|t| *t > tmin && *t < tmax);
    ts.push(tmin);
    ts.push(tmax);
    ts.sort_by(|a, b| a.total_cmp(b));
    let mut acc = 0.0;
    for w in ts.windows(2) {
        let len = w[1] - w[0];
        if len <= 0.0 {
            continue;
        }
        let m = r.origin + r.dir * (0.5 * (w[0] + w[1]));
        let idx =
            [0, 1, 2].map(|a| ((m[a] + 0.5).floor() as i64).clamp(0, dims[a] as i64 - 1) as usize);
        acc += len * lfdrr::physics::water_density(vol.at(idx[0], idx[1], idx[2])) as f64;
    }
    acc * r.mm_per_t
}

#[test]
fn constant_box_chords_are_exact() {
    // 0 HU = density 1: the integral is the chord length through the box.
    let vol = constant_volume([20, 16, 10], [1.5, 2.0, 3.0], 0.0);
    let r = ExactRenderer::new(&vol);
    let half = DVec3::new(15.0, 16.0, 15.0); // box half extents: n * spacing / 2
    let mut rng = Rng(7);
    for _ in 0..2000 {
        let a = DVec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ) * 400.0;
        let b = DVec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        ) * half
            * 0.9;
        let got = r.integrate(&ray(&vol, a, b));
        // Analytic slab test in mm.
        let d = b - a;
        let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
        for k in 0..3 {
            let (ta, tb) = ((-half[k] - a[k]) / d[k], (half[k] - a[k]) / d[k]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        let want = (t1 - t0).max(0.0) * d.length();
        assert!((got - want).abs() < 1e-9 * want.max(1.0), "{got} vs {want}");
    }
}

#[test]
fn matches_independent_siddon_on_oblique_anisotropic_volume() {
    let dir = DMat3::from_rotation_z(0.3) * DMat3::from_rotation_x(-0.2);
    let dir = DMat3::from_cols(-dir.x_axis, dir.y_axis, dir.z_axis); // a flipped axis too
    let vol = random_volume(
        [17, 13, 7],
        [0.7, 0.7, 5.0],
        DVec3::new(5.0, -3.0, 12.0),
        dir,
        3,
    );
    let r = ExactRenderer::new(&vol);
    let c = vol.center_mm();
    let mut rng = Rng(11);
    let (mut num, mut den) = (0.0, 0.0);
    for _ in 0..5000 {
        let a = c + DVec3::new(
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
            rng.range(-1.0, 1.0),
        )
        .normalize()
            * 300.0;
        let b = c + DVec3::new(
            rng.range(-8.0, 8.0),
            rng.range(-8.0, 8.0),
            rng.range(-16.0, 16.0),
        );
        let vr = ray(&vol, a, b);
        let got = r.integrate(&vr);
        let want = siddon_reference(&vol, &vr);
        assert!(
            (got - want).abs() <= 1e-9 * want.abs().max(1.0),
            "{got} vs {want}"
        );
        num += (got - want).powi(2);
        den += want * want;
    }
    assert!((num / den).sqrt() < 1e-12);
}

#[test]
fn phantom_drr_converges_to_analytic() {
    let p = Phantom::thorax();
    let drr_error = |voxel_mm: f64| {
        let n = |extent: f64| (extent / voxel_mm).round() as usize;
        let vol = p
            .voxelize([n(320.0), n(224.0), n(256.0)], [voxel_mm; 3], 2)
            .unwrap();
        let mut geo = BeamGeometry::reference(vol.center_mm());
        geo.detector =
            lfdrr::geometry::Detector::from_field(96, 96, [300.0, 300.0], 1000.0, 1600.0).unwrap();
        let fan = geo.ray_fan(&Pose::new([4.0, -3.0, 2.0], [5.0, 0.0, -4.0]));
        let img = ExactRenderer::new(&vol).render(&fan);
        let truth: Vec<f32> = (0..fan.len())
            .map(|i| {
                let pix = fan.pixel_mm((i / 96) as f64, (i % 96) as f64);
                p.line_integral_mm(fan.source_mm, pix - fan.source_mm) as f32
            })
            .collect();
        let ag = lfdrr::metrics::compare(&img, &truth);
        eprintln!("exact vs analytic phantom at {voxel_mm} mm voxels: {ag:?}");
        ag
    };
    // The voxelized phantom converges to the analytic one: the error shrinks with the voxel
    // (partial-volume edges: about linearly; measured 5.3e-2, 2.7e-2, 1.35e-2 rel L2).
    let errors: Vec<_> = [8.0, 4.0, 2.0].into_iter().map(drr_error).collect();
    for w in errors.windows(2) {
        assert!(
            w[1].rel_l2 < 0.6 * w[0].rel_l2 && w[1].max_abs < w[0].max_abs,
            "no convergence: {w:?}"
        );
    }
    let ag = errors[2];
    assert!(ag.cc > 0.999, "{ag:?}");
    assert!(ag.rel_l2 < 0.02, "{ag:?}");
}

#[test]
fn hard_cases_are_finite_and_unbiased() {
    let vol = constant_volume([8, 8, 8], [1.0; 3], 0.0);
    let r = ExactRenderer::new(&vol);
    // The box spans [-4, 4] mm on each axis.
    // Miss: exactly 0.
    assert_eq!(
        r.integrate(&ray(
            &vol,
            DVec3::new(-100.0, 5.0, 0.0),
            DVec3::new(100.0, 5.0, 0.0)
        )),
        0.0
    );
    // Axis-parallel through the middle, and along an internal voxel face (x = 0 is a face).
    for y in [0.0, 0.5, -3.9, 1.0] {
        let v = r.integrate(&ray(
            &vol,
            DVec3::new(-100.0, y, 0.3),
            DVec3::new(100.0, y, 0.3),
        ));
        assert!((v - 8.0).abs() < 1e-12, "y={y}: {v}");
    }
    // Grazing the lower face (inside by the half-open rule) and the upper face (outside).
    let lo = r.integrate(&ray(
        &vol,
        DVec3::new(-100.0, -4.0, 0.0),
        DVec3::new(100.0, -4.0, 0.0),
    ));
    let hi = r.integrate(&ray(
        &vol,
        DVec3::new(-100.0, 4.0, 0.0),
        DVec3::new(100.0, 4.0, 0.0),
    ));
    assert!((lo - 8.0).abs() < 1e-12 && hi == 0.0, "{lo} {hi}");
    // Through an edge and a corner exactly: finite, zero (touching) or the exact chord.
    let corner = r.integrate(&ray(
        &vol,
        DVec3::new(-104.0, -104.0, -104.0),
        DVec3::new(4.0, 4.0, 4.0),
    ));
    assert!((corner - 8.0 * 3f64.sqrt()).abs() < 1e-9, "{corner}");
    let edge = r.integrate(&ray(
        &vol,
        DVec3::new(-4.0, -100.0, -4.0),
        DVec3::new(-4.0, 100.0, -4.0),
    ));
    assert!(
        edge.is_finite() && (edge == 0.0 || (edge - 8.0).abs() < 1e-12),
        "{edge}"
    );
    // Diagonal through voxel corners (ties in all three axes at every crossing).
    let diag = r.integrate(&ray(
        &vol,
        DVec3::new(-10.0, -10.0, -10.0),
        DVec3::new(10.0, 10.0, 10.0),
    ));
    assert!((diag - 8.0 * 3f64.sqrt()).abs() < 1e-9, "{diag}");

    // One voxel thick.
    let thin = constant_volume([10, 10, 1], [1.0, 1.0, 5.0], 0.0);
    let rt = ExactRenderer::new(&thin);
    let v = rt.integrate(&ray(
        &thin,
        DVec3::new(0.2, 0.1, -100.0),
        DVec3::new(0.2, 0.1, 100.0),
    ));
    assert!((v - 5.0).abs() < 1e-12, "{v}");

    // Metal: HU 3000 gives density 4, exactly.
    let metal = constant_volume([4, 4, 4], [1.0; 3], 3000.0);
    let v = ExactRenderer::new(&metal).integrate(&ray(
        &metal,
        DVec3::new(-50.0, 0.1, 0.1),
        DVec3::new(50.0, 0.1, 0.1),
    ));
    assert!((v - 16.0).abs() < 1e-9, "{v}");

    // f32 extremes within the accepted HU range: nothing NaN or infinite.
    for hu in [1.0e6f32, -1.0e6, f32::MIN_POSITIVE, -999.999_94] {
        let v = constant_volume([4, 4, 4], [1.0; 3], hu);
        let x = ExactRenderer::new(&v).integrate(&ray(
            &v,
            DVec3::new(-50.0, 0.3, 0.2),
            DVec3::new(50.0, 0.3, 0.2),
        ));
        assert!(x.is_finite() && x >= 0.0, "hu {hu}: {x}");
    }
}

#[test]
fn handedness_left_is_right_superior_is_top() {
    // A bright voxel at patient left (+x) and superior (+z) must land right of and above centre.
    let dims = [21, 21, 21];
    let mut vol = constant_volume(dims, [2.0; 3], -1000.0);
    let idx = |i: usize, j: usize, k: usize| i + 21 * (j + 21 * k);
    vol.hu[idx(16, 10, 10)] = 1000.0; // +x: left
    vol.hu[idx(10, 10, 17)] = 3000.0; // +z: superior
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector =
        lfdrr::geometry::Detector::from_field(41, 41, [82.0, 82.0], 1000.0, 1600.0).unwrap();
    let img = ExactRenderer::new(&vol).render(&geo.ray_fan(&Pose::IDENTITY));
    let argmax = |pred: &dyn Fn(f32) -> bool| {
        let i = img.iter().position(|v| pred(*v)).expect("a bright pixel");
        (i / 41, i % 41)
    };
    let (r_left, c_left) = argmax(&|v| v > 3.0 && v < 5.0);
    let (r_sup, c_sup) = argmax(&|v| v > 7.0);
    assert!(
        c_left > 20 && r_left == 20,
        "left voxel at row {r_left} col {c_left}"
    );
    assert!(
        r_sup < 20 && c_sup == 20,
        "superior voxel at row {r_sup} col {c_sup}"
    );
}

/// The traversal with its plane crossings computed as the walk goes (one division per step),
/// not ahead as the renderer computes them: the renderer must give the same sums, bit for bit.
fn siddon_dividing_as_it_goes(density: &[f32], dims: [usize; 3], ray: &VoxelRay) -> f64 {
    let Some((t_enter, t_exit)) = lfdrr::render::clip_to_box(ray.origin, ray.dir, dims) else {
        return 0.0;
    };
    let (o, d) = (ray.origin, ray.dir);
    let p = o + d * t_enter;
    let mut idx = [0i64; 3];
    let mut step = [0i64; 3];
    let mut t_next = [f64::INFINITY; 3];
    for a in 0..3 {
        let n = dims[a] as i64;
        let i = if d[a] < 0.0 {
            (p[a] + 0.5).ceil() as i64 - 1
        } else {
            (p[a] + 0.5).floor() as i64
        };
        idx[a] = i.clamp(0, n - 1);
        if d[a] > 0.0 {
            step[a] = 1;
            t_next[a] = (idx[a] as f64 + 0.5 - o[a]) / d[a];
        } else if d[a] < 0.0 {
            step[a] = -1;
            t_next[a] = (idx[a] as f64 - 0.5 - o[a]) / d[a];
        }
    }
    let [nx, ny, _] = dims;
    let (mut t, mut acc) = (t_enter, 0.0f64);
    loop {
        let a = if t_next[0] <= t_next[1] && t_next[0] <= t_next[2] {
            0
        } else if t_next[1] <= t_next[2] {
            1
        } else {
            2
        };
        let t_end = t_next[a].min(t_exit).max(t);
        let v = density[idx[0] as usize + nx * (idx[1] as usize + ny * idx[2] as usize)];
        acc += (t_end - t) * v as f64;
        t = t_end;
        if t >= t_exit {
            break;
        }
        idx[a] += step[a];
        if idx[a] < 0 || idx[a] >= dims[a] as i64 {
            break;
        }
        t_next[a] = if step[a] > 0 {
            (idx[a] as f64 + 0.5 - o[a]) / d[a]
        } else {
            (idx[a] as f64 - 0.5 - o[a]) / d[a]
        };
    }
    acc * ray.mm_per_t
}

#[test]
fn planes_computed_ahead_give_the_walks_sums_bit_for_bit() {
    let dir = DMat3::from_rotation_y(0.4) * DMat3::from_rotation_x(0.25);
    let vol = random_volume(
        [23, 17, 11],
        [1.3, 0.7, 2.9],
        DVec3::new(-4.0, 7.0, 2.0),
        DMat3::from_cols(dir.x_axis, -dir.y_axis, dir.z_axis),
        5,
    );
    let density = lfdrr::render::density_of(&vol);
    let mut planes = lfdrr::render::exact::Planes::default();
    let mut rng = Rng(99);
    let c = vol.box_corners_mm();
    let lo = c.iter().fold(DVec3::INFINITY, |m, p| m.min(*p));
    let hi = c.iter().fold(DVec3::NEG_INFINITY, |m, p| m.max(*p));
    let point = |rng: &mut Rng, pad: f64| {
        DVec3::new(
            rng.range(lo.x - pad, hi.x + pad),
            rng.range(lo.y - pad, hi.y + pad),
            rng.range(lo.z - pad, hi.z + pad),
        )
    };
    let (mut n, mut hit) = (0, 0);
    for i in 0..20000 {
        let a = point(&mut rng, 3.0);
        let mut b = point(&mut rng, 3.0);
        // Axis-parallel, in-plane and face-grazing lines too.
        match i % 8 {
            0 => b = DVec3::new(b.x, a.y, a.z),
            1 => b = DVec3::new(a.x, b.y, b.z),
            2 => {
                let v = vol.voxel_from_world();
                let mut pa = v.transform_point3(a);
                let mut pb = v.transform_point3(b);
                pa.y = 3.5;
                pb.y = 3.5;
                let w = v.inverse();
                let r = VoxelRay {
                    origin: pa,
                    dir: pb - pa,
                    mm_per_t: (w.transform_point3(pb) - w.transform_point3(pa)).length(),
                };
                let want = siddon_dividing_as_it_goes(&density, vol.dims, &r);
                let got = lfdrr::render::exact::siddon_with(&density, vol.dims, &r, &mut planes);
                assert_eq!(got.to_bits(), want.to_bits(), "grazing line {i}");
                continue;
            }
            _ => {}
        }
        let r = ray(&vol, a, b);
        let want = siddon_dividing_as_it_goes(&density, vol.dims, &r);
        let got = lfdrr::render::exact::siddon_with(&density, vol.dims, &r, &mut planes);
        assert_eq!(got.to_bits(), want.to_bits(), "line {i}: {got} vs {want}");
        n += 1;
        hit += usize::from(want > 0.0);
    }
    assert!(hit > n / 3, "{hit} of {n} lines cross the volume");
}
