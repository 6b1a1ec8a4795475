//! The GPU ray-march (hardware and manual trilinear) against its CPU twin, analytic chords, the
//! exact renderer, and the hard cases; every test prints the adapter it ran on.

mod common;

use common::{constant_volume, gpu, Rng};
use glam::DVec3;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::metrics::compare;
use lfdrr::render::density_of;
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::raymarch::{raymarch_cpu, FanParams, GpuRaymarcher, GpuVolume, TexelFormat};
use lfdrr::volume::phantom::Phantom;
use lfdrr::volume::Volume;

fn small_geo(vol: &Volume, px: u32, field: f64) -> BeamGeometry {
    let mut g = BeamGeometry::reference(vol.center_mm());
    g.detector = Detector::from_field(px, px, [field, field], g.sad_mm, g.sid_mm).unwrap();
    g
}

fn samplings(ctx: &lfdrr::gpu::GpuContext) -> Vec<Sampling> {
    let mut s = vec![Sampling::Manual];
    if ctx.float32_filterable() {
        s.push(Sampling::Hardware);
    } else {
        // Skipped only where the adapter cannot: a device created without a feature its adapter
        // has would skip the hardware path silently.
        assert!(
            !ctx.adapter
                .features()
                .contains(wgpu::Features::FLOAT32_FILTERABLE),
            "the adapter offers FLOAT32_FILTERABLE but the device lacks it: the hardware \
             r32float path would go untested"
        );
        eprintln!("adapter lacks FLOAT32_FILTERABLE: hardware r32float path not testable here");
    }
    s
}

#[test]
fn gpu_matches_cpu_twin() {
    let ctx = gpu();
    let vol = Phantom::thorax()
        .with_metal(DVec3::new(-20.0, 30.0, -10.0), 5.0)
        .voxelize([64, 48, 56], [5.0, 4.5, 4.6], 1)
        .unwrap();
    let geo = small_geo(&vol, 48, 320.0);
    let fans: Vec<_> = [
        Pose::IDENTITY,
        Pose::new([7.0, -4.0, 3.0], [12.0, -8.0, 15.0]),
    ]
    .iter()
    .map(|p| FanParams::new(&vol.voxel_from_world(), &geo.ray_fan(p)))
    .collect();
    let density = density_of(&vol);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
    for sampling in samplings(&ctx) {
        let rm = GpuRaymarcher::new(&ctx.device, sampling).unwrap();
        for step in [1.0f32, 0.5, 0.25] {
            let got = rm
                .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &fans, [48, 48], step)
                .unwrap();
            for (i, fan) in fans.iter().enumerate() {
                let cpu = raymarch_cpu(&density, vol.dims, fan, 48, 48, step);
                let g = &got[i * 48 * 48..(i + 1) * 48 * 48];
                let ag = compare(g, &cpu);
                let peak = cpu.iter().cloned().fold(0.0f32, f32::max) as f64;
                assert!(
                    ag.max_abs < 2e-3 * peak,
                    "{sampling:?} h={step} fan {i}: {ag:?}"
                );
                assert!(g.iter().all(|v| v.is_finite()));
            }
        }
    }
}

#[test]
fn constant_box_gives_chord_lengths() {
    let ctx = gpu();
    let vol = constant_volume([24, 20, 16], [2.0, 2.5, 3.0], 0.0);
    let geo = small_geo(&vol, 32, 80.0);
    let fan = geo.ray_fan(&Pose::new([3.0, 5.0, -2.0], [1.0, -2.0, 3.0]));
    let params = FanParams::new(&vol.voxel_from_world(), &fan);
    let exact = ExactRenderer::new(&vol).render(&fan);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
    for sampling in samplings(&ctx) {
        let rm = GpuRaymarcher::new(&ctx.device, sampling).unwrap();
        // Any step: a constant (clamp-to-edge) volume integrates exactly to the chord.
        for step in [2.0f32, 0.5] {
            let got = rm
                .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[params], [32, 32], step)
                .unwrap();
            for (g, e) in got.iter().zip(&exact) {
                assert!(
                    (g - e).abs() < 2e-4 * e.max(1.0),
                    "{sampling:?} h={step}: {g} vs {e}"
                );
            }
        }
    }
}

#[test]
fn converges_as_step_shrinks_and_agrees_with_exact() {
    let ctx = gpu();
    let vol = Phantom::thorax()
        .voxelize([80, 56, 64], [4.0; 3], 2)
        .unwrap();
    let geo = small_geo(&vol, 64, 300.0);
    let fan = geo.ray_fan(&Pose::new([2.0, 6.0, -3.0], [-5.0, 10.0, 4.0]));
    let params = FanParams::new(&vol.voxel_from_world(), &fan);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
    let rm = GpuRaymarcher::new(&ctx.device, Sampling::Manual).unwrap();
    let fine = rm
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[params], [64, 64], 0.05)
        .unwrap();
    let mut last = f64::INFINITY;
    for step in [2.0f32, 1.0, 0.5, 0.25] {
        let img = rm
            .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[params], [64, 64], step)
            .unwrap();
        let e = compare(&img, &fine).rel_l2;
        eprintln!("h = {step}: rel L2 vs h = 0.05: {e:.3e}");
        assert!(e < last, "error did not shrink at h={step}: {e} >= {last}");
        last = e;
    }
    let exact = ExactRenderer::new(&vol).render(&fan);
    let half = rm
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[params], [64, 64], 0.5)
        .unwrap();
    let ag = compare(&half, &exact);
    eprintln!("h = 0.5 vs exact: {ag:?}");
    assert!(ag.cc > 0.999, "{ag:?}");
}

#[test]
fn hard_cases_on_gpu() {
    let ctx = gpu();
    let rm = GpuRaymarcher::new(&ctx.device, Sampling::Manual).unwrap();
    // Rays that miss give exactly 0; a 1-voxel-thick volume; metal; anisotropic spacing.
    for (dims, spacing, hu) in [
        ([16usize, 16, 1], [1.0, 1.0, 5.0], 0.0f32),
        ([12, 12, 12], [1.0; 3], 3000.0),
        ([24, 24, 6], [0.7, 0.7, 5.0], 0.0),
        ([8, 8, 8], [1.0; 3], 1.0e6),
    ] {
        let vol = constant_volume(dims, spacing, hu);
        let mut geo = small_geo(&vol, 16, 400.0);
        geo.gantry_deg = 30.0;
        let fan = geo.ray_fan(&Pose::IDENTITY);
        let params = FanParams::new(&vol.voxel_from_world(), &fan);
        let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
        let got = rm
            .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[params], [16, 16], 0.5)
            .unwrap();
        let exact = ExactRenderer::new(&vol).render(&fan);
        let mut misses = 0;
        for (g, e) in got.iter().zip(&exact) {
            assert!(g.is_finite(), "{dims:?}: non-finite");
            if *e == 0.0 {
                misses += 1;
                assert_eq!(*g, 0.0, "{dims:?}: a missing ray must be exactly 0");
            } else {
                assert!(
                    (g - e).abs() <= 1e-3 * e.abs(),
                    "{dims:?} hu {hu}: {g} vs {e}"
                );
            }
        }
        assert!(
            misses > 0,
            "{dims:?}: the 400 mm field should have missing rays"
        );
    }
    // Axis-parallel and grazing rays: a parallel-beam-like fan along x_b through a box face.
    let vol = constant_volume([8, 8, 8], [1.0; 3], 0.0);
    let mut rng = Rng(5);
    let mut fans = Vec::new();
    let v = vol.voxel_from_world();
    for y in [-4.0, -3.5, 0.0, 2.0, 3.999] {
        let source = DVec3::new(-500.0, y, rng.range(-3.0, 3.0));
        let fan = lfdrr::geometry::RayFanCt {
            source_mm: source,
            pixel00_mm: source + DVec3::new(1000.0, 0.0, 0.0),
            col_step_mm: DVec3::ZERO,
            row_step_mm: DVec3::ZERO,
            cols: 1,
            rows: 1,
        };
        fans.push(FanParams::new(&v, &fan));
    }
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
    let got = rm
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &fans, [1, 1], 0.5)
        .unwrap();
    for g in &got {
        assert!((g - 8.0).abs() < 1e-4, "axis-parallel/grazing: {g}");
    }
}

#[test]
fn r16float_texture_is_close() {
    let ctx = gpu();
    let vol = Phantom::thorax()
        .voxelize([64, 48, 56], [5.0, 4.5, 4.6], 1)
        .unwrap();
    let geo = small_geo(&vol, 32, 300.0);
    let params = FanParams::new(&vol.voxel_from_world(), &geo.ray_fan(&Pose::IDENTITY));
    let rm = GpuRaymarcher::new(&ctx.device, Sampling::Hardware).unwrap();
    let g16 = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R16Float).unwrap();
    let a = rm
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &g16, &[params], [32, 32], 0.5)
        .unwrap();
    let cpu = raymarch_cpu(&density_of(&vol), vol.dims, &params, 32, 32, 0.5);
    let ag = compare(&a, &cpu);
    eprintln!("r16float vs f32 CPU twin: {ag:?}");
    assert!(ag.rel_l2 < 2e-3, "{ag:?}");
}

#[test]
fn bad_requests_are_refused() {
    let ctx = gpu();
    let vol = constant_volume([4, 4, 4], [1.0; 3], 0.0);
    let geo = small_geo(&vol, 4, 10.0);
    let p = FanParams::new(&vol.voxel_from_world(), &geo.ray_fan(&Pose::IDENTITY));
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
    let rm = GpuRaymarcher::new(&ctx.device, Sampling::Manual).unwrap();
    let e = rm
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[p], [4, 4], 0.0)
        .unwrap_err();
    assert!(e.to_string().contains("step"), "{e}");
    let e = rm
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[p], [0, 4], 0.5)
        .unwrap_err();
    assert!(e.to_string().contains("pixels"), "{e}");
    let e = rm
        .render::<Vec<f32>>(&ctx.device, &ctx.queue, &gv, &[p], [100_000, 100_000], 0.5)
        .unwrap_err();
    assert!(e.to_string().contains("limit"), "{e}");
}

/// The thorax phantom in a field of view wider than the body (air around it is -1000 HU, so
/// density 0): a volume the occupancy grid can skip in.
fn phantom_with_air() -> Volume {
    Phantom::thorax()
        .with_metal(DVec3::new(-20.0, 30.0, -10.0), 5.0)
        .voxelize([96, 80, 40], [5.0, 5.0, 6.0], 1)
        .unwrap()
}

#[test]
fn skipping_on_the_cpu_is_bit_for_bit_the_full_sum() {
    use lfdrr::render::raymarch::{integrate_line, Occupancy, OCCUPANCY_BLOCK};
    let vol = phantom_with_air();
    let density = density_of(&vol);
    let occ = Occupancy::of_density(&density, vol.dims, OCCUPANCY_BLOCK);
    let frac = occ.occupied_fraction();
    eprintln!("occupied fraction of the phantom's blocks: {frac:.3}");
    assert!(
        frac < 0.9 && frac > 0.1,
        "the phantom has air to skip: {frac}"
    );
    // Every clear block's dilated neighbourhood really is 0.
    let full = Occupancy::full(vol.dims, OCCUPANCY_BLOCK);
    assert_eq!(full.occupied_fraction(), 1.0);
    let mut rng = Rng(11);
    let dims = glam::Vec3::new(vol.dims[0] as f32, vol.dims[1] as f32, vol.dims[2] as f32);
    let point = |rng: &mut Rng| {
        glam::Vec3::new(
            rng.next_f64() as f32,
            rng.next_f64() as f32,
            rng.next_f64() as f32,
        ) * 1.4
            - 0.2
    };
    let (mut skipped_lines, mut nonzero) = (0, 0);
    for i in 0..4000 {
        // Lines between random points on a box around the volume, some axis-parallel.
        let mut a = point(&mut rng);
        let mut b = point(&mut rng);
        if i % 10 == 0 {
            b.y = a.y;
            b.z = a.z;
        }
        if i % 10 == 1 {
            a.x = b.x;
        }
        let origin = a * dims;
        let dir = (b - a) * dims;
        for step in [1.0f32, 0.5, 0.3] {
            let want = integrate_line(&density, vol.dims, None, origin, dir, 2.5, step);
            let got = integrate_line(&density, vol.dims, Some(&occ), origin, dir, 2.5, step);
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "line {i} h={step}: {got} vs {want}"
            );
            let all = integrate_line(&density, vol.dims, Some(&full), origin, dir, 2.5, step);
            assert_eq!(all.to_bits(), want.to_bits(), "full grid, line {i}");
            nonzero += usize::from(want > 0.0);
        }
        skipped_lines += 1;
    }
    assert!(nonzero > 3000, "most lines cross the body: {nonzero}");
    assert_eq!(skipped_lines, 4000);
}

#[test]
fn skipping_on_the_gpu_is_bit_for_bit_the_full_march() {
    let ctx = gpu();
    let vol = phantom_with_air();
    let geo = small_geo(&vol, 64, 420.0);
    let fans: Vec<_> = [
        Pose::IDENTITY,
        Pose::new([7.0, -4.0, 3.0], [12.0, -8.0, 15.0]),
        Pose::new([-10.0, 20.0, 45.0], [-30.0, 5.0, -20.0]),
    ]
    .iter()
    .map(|p| FanParams::new(&vol.voxel_from_world(), &geo.ray_fan(p)))
    .collect();
    for format in [TexelFormat::R32Float, TexelFormat::R16Float] {
        let skip = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, format).unwrap();
        let all = GpuVolume::upload_with(&ctx.device, &ctx.queue, &vol, format, false).unwrap();
        assert!(skip.occupied_fraction < 0.9, "{}", skip.occupied_fraction);
        assert_eq!(all.occupied_fraction, 1.0);
        let samplings = if format == TexelFormat::R16Float {
            vec![Sampling::Hardware]
        } else {
            samplings(&ctx)
        };
        for sampling in samplings {
            let rm = GpuRaymarcher::new(&ctx.device, sampling).unwrap();
            for step in [1.0f32, 0.5] {
                let a = rm
                    .render::<Vec<f32>>(&ctx.device, &ctx.queue, &skip, &fans, [64, 64], step)
                    .unwrap();
                let b = rm
                    .render::<Vec<f32>>(&ctx.device, &ctx.queue, &all, &fans, [64, 64], step)
                    .unwrap();
                let differ = a
                    .iter()
                    .zip(&b)
                    .filter(|(x, y)| x.to_bits() != y.to_bits())
                    .count();
                assert_eq!(differ, 0, "{format:?} {sampling:?} h={step}: pixels differ");
                assert!(a.iter().filter(|v| **v > 0.0).count() > a.len() / 4);
            }
        }
    }
}

#[test]
fn occupancy_by_axes_is_the_voxel_dilation() {
    use lfdrr::render::raymarch::{Occupancy, OCCUPANCY_BLOCK};
    let mut rng = Rng(23);
    let mut cases: Vec<(Vec<f32>, [usize; 3])> =
        vec![(density_of(&phantom_with_air()), phantom_with_air().dims)];
    // Sparse random volumes of odd sizes (partial last blocks), a few voxels on the faces and
    // corners, and volumes thinner than a block or than the margin.
    for dims in [
        [37, 29, 19],
        [8, 8, 8],
        [17, 1, 9],
        [1, 1, 1],
        [3, 40, 2],
        [64, 9, 33],
    ] {
        for density in [0.0005, 0.01, 0.2] {
            let n: usize = dims.iter().product();
            let mut d: Vec<f32> = (0..n)
                .map(|_| if rng.next_f64() < density { 1.0 } else { 0.0 })
                .collect();
            d[0] = 0.7;
            cases.push((d.clone(), dims));
            d[0] = 0.0;
            d[n - 1] = 2.0;
            cases.push((d, dims));
        }
        cases.push((vec![0.0; dims.iter().product()], dims));
    }
    let mut set = 0usize;
    for (d, dims) in &cases {
        for block in [OCCUPANCY_BLOCK, 4, 1, 5] {
            let fast = Occupancy::of_density(d, *dims, block);
            let reference = Occupancy::of_density_by_voxels(d, *dims, block);
            assert_eq!(fast, reference, "dims {dims:?} block {block}");
            set += fast
                .bits
                .iter()
                .map(|w| w.count_ones() as usize)
                .sum::<usize>();
        }
    }
    assert!(set > 1000, "the cases set blocks: {set}");
}

#[test]
fn f16_texels_round_as_from_f32() {
    use lfdrr::render::raymarch::f16_texels;
    let mut rng = Rng(29);
    // Densities of every magnitude the texture meets, halfway cases, subnormals, overflow.
    let mut v: Vec<f32> = (0..200_000)
        .map(|i| match i % 4 {
            0 => rng.next_f64() as f32 * 4.0,
            1 => (rng.next_f64() as f32) * 1e-4,
            2 => f32::from_bits((rng.next_f64() * 2147483648.0) as u32),
            _ => {
                half::f16::from_bits((rng.next_f64() * 31744.0) as u16).to_f32()
                    * (1.0 + 2f32.powi(-11))
            }
        })
        .collect();
    v.extend([0.0, -0.0, 65504.0, 65520.0, 1e9, 5.96e-8, 2.98e-8]);
    let got = f16_texels(&v);
    let bad = v
        .iter()
        .zip(&got)
        .filter(|(x, h)| {
            let want = half::f16::from_f32(**x);
            want.to_bits() != h.to_bits() && !(want.is_nan() && h.is_nan())
        })
        .count();
    assert_eq!(bad, 0, "of {} values", v.len());
}
