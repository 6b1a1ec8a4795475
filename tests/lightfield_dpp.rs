//! The DPP light field (DESIGN §6) end to end: the direction grids' patch areas, the
//! equal-area positional scaling, coverage of 10^6 random valid rays, eps1 against brute force
//! and the planner; on a small phantom, the field session of each grid and refused fields
//! (the bake, render, round trip and resume every layout shares: `lightfield_layouts.rs`).

mod common;

use common::gpu;
use glam::DVec3;
use lfdrr::geometry::space::{Line, ProjectionSpace, SplitMix};
use lfdrr::geometry::Frame;
use lfdrr::geometry::Pose;
use lfdrr::gpu::shaders::Sampling;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::field::Field2pp;
use lfdrr::lightfield::field::{AnyField, FieldDpp};
use lfdrr::lightfield::layout::dpp::patch_area_ratio;
use lfdrr::lightfield::layout::FanBeam;
use lfdrr::lightfield::layout::{DirGrid, DppConfig, DppLayout};
use lfdrr::lightfield::layout::{Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::plan::summarize_eps1;
use lfdrr::lightfield::plan::{eps1_dpp, format_dpp_candidates, plan_dpp, DppPlanOptions};
use lfdrr::lightfield::render::{FieldRenderer, GpuField, Renderers};
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderedBy};
use lfdrr::render::raymarch::{GpuVolume, TexelFormat};
use lfdrr::request::Fallback;
use lfdrr::volume::phantom::Phantom;
use rayon::prelude::*;

const GRIDS: [DirGrid; 2] = [DirGrid::Spherical, DirGrid::EqualArea];

fn config(grid: DirGrid, dir_step_deg: f64, pos_step_mm: f64) -> DppConfig {
    DppConfig {
        grid,
        dir_step_deg,
        pos_step_mm,
    }
}

#[test]
fn patch_area_ratios() {
    for (name, sp) in [
        ("reference", ProjectionSpace::REFERENCE),
        ("quality-test", ProjectionSpace::QUALITY_TEST),
    ] {
        for grid in GRIDS {
            let l = DppLayout::new(&sp, config(grid, 1.0, 4.0)).unwrap();
            let r = l.patch_area_ratio();
            // The cap's outermost axis-1 cell, in elevation.
            let e_out = (l.dir_first[1]
                .abs()
                .max(l.dir_first[1] + l.dir_count[1] as i64 - 1) as f64)
                .to_radians();
            eprintln!(
                "{name} (sigma_y {:.2} deg), {grid:?} at 1 deg: {} directions across, \
                 patch-area ratio 1 : {r:.4} (line-density fluctuation {:.1}%)",
                l.sigma[1].to_degrees(),
                l.dir_count[1],
                100.0 * (1.0 - r)
            );
            match grid {
                DirGrid::Spherical => {
                    // Cells [e, e + Δ] have solid angle ∝ sin(e + Δ) - sin(e) = 2 cos(e + Δ/2)
                    // sin(Δ/2): the ratio is cos of the outermost cell's middle over cos(Δ/2).
                    let half = 0.5f64.to_radians();
                    let closed = (e_out - half).cos() / half.cos();
                    assert!((r - closed).abs() < 1e-9, "{r} vs {closed}");
                }
                DirGrid::EqualArea => assert!((r - 1.0).abs() < 1e-9, "{r}"),
            }
        }
    }
    // The reference space's cap reaches 18 deg: 1 : 0.954 (the thesis's 1 : 0.935 is a cap of
    // about 21 deg); the equal-area grid's cells are equal.
    let r = patch_area_ratio(DirGrid::Spherical, 1.0, -18, 37);
    assert!((0.95..0.96).contains(&r), "{r}");
    let r21 = patch_area_ratio(DirGrid::Spherical, 1.0, -21, 43);
    assert!((r21 - 0.935).abs() < 0.002, "{r21}");
    assert!((patch_area_ratio(DirGrid::EqualArea, 1.0, -18, 37) - 1.0).abs() < 1e-12);
}

/// Reprojected along each direction onto the plane orthogonal to it, every grid cell on P is
/// an h x h cell (sheared): area h², side h along e_φ, height h along e_θ.
#[test]
fn reprojected_cells_have_equal_area() {
    let h = 2.5;
    for grid in GRIDS {
        let l = DppLayout::new(&ProjectionSpace::QUALITY_TEST, config(grid, 1.5, h)).unwrap();
        let mut worst = 0.0f64;
        for i in 0..l.dir_count[1] {
            for j in 0..l.dir_count[0] {
                let (n_phi, n_w) = l.global(i, j);
                let d = l.config.direction(n_phi, n_w);
                let [us, vs] = l.config.steps(n_phi, n_w);
                // Cell edges on P, projected along d onto the plane orthogonal to d.
                let proj = |v: DVec3| v - d * v.dot(d);
                let a = proj(DVec3::new(us, 0.0, 0.0));
                let b = proj(DVec3::new(0.0, vs, 0.0));
                let area = a.cross(b).length();
                let phi = n_phi as f64 * l.config.dir_step();
                let e_phi = DVec3::new(phi.cos(), 0.0, -phi.sin());
                let e_theta = d.cross(e_phi);
                for rel in [
                    (area - h * h) / (h * h),
                    (a.dot(e_phi) - h) / h,
                    (b.dot(e_theta).abs() - h) / h,
                ] {
                    worst = worst.max(rel.abs());
                }
            }
        }
        eprintln!(
            "{grid:?}: {} directions, worst relative deviation from h x h: {worst:.2e}",
            l.directions()
        );
        assert!(worst < 1e-6, "{grid:?}: {worst}");
    }
}

/// Misses among `n` random valid rays of `layout` (parallel, reproducible).
fn misses(layout: &DppLayout, n: usize) -> usize {
    let chunks = 16;
    (0..chunks)
        .into_par_iter()
        .map(|c| {
            let mut rng = SplitMix(0xc0ffee + c as u64);
            (0..n / chunks)
                .filter(|_| {
                    let (_, _, line) = layout.space.sample_ray(&mut rng);
                    !layout.covers(&layout.coords(&line))
                })
                .count()
        })
        .sum()
}

#[test]
fn a_million_random_valid_rays_are_covered() {
    for (name, sp) in [
        ("reference", ProjectionSpace::REFERENCE),
        ("quality-test", ProjectionSpace::QUALITY_TEST),
    ] {
        for grid in GRIDS {
            let l = DppLayout::new(&sp, config(grid, 1.0, 2.0)).unwrap();
            let t = std::time::Instant::now();
            let n = 1_000_000;
            let m = misses(&l, n);
            eprintln!(
                "{name} {grid:?} (1 deg, 2 mm): {} directions, {:.1} M samples; {m} of {n} rays \
                 missed in {:.2} s",
                l.directions(),
                l.total_samples as f64 / 1e6,
                t.elapsed().as_secs_f64()
            );
            assert_eq!(m, 0, "{name} {grid:?}");
        }
    }
}

#[test]
fn eps1_matches_brute_force_against_the_nearest_stored_ray() {
    let sp = ProjectionSpace::REFERENCE;
    let z_range = [-160.0, 140.0];
    for grid in GRIDS {
        let l = DppLayout::new(&sp, config(grid, 1.0, 2.0)).unwrap();
        let mut rng = SplitMix(5);
        for _ in 0..200 {
            let (_, _, line) = sp.sample_ray(&mut rng);
            // The nearest stored ray, through the layout's own indices.
            let c = l.coords(&line);
            let (i, j) = (c.dir[1].round() as u32, c.dir[0].round() as u32);
            let (n_phi, n_w) = l.global(i, j);
            let [us, vs] = l.config.steps(n_phi, n_w);
            let (k, ll) = (
                (c.pos[0] / us).round() as i64,
                (c.pos[1] / vs).round() as i64,
            );
            let stored = l.sample_line(i, j, k, ll);
            let at = |line: &Line, z: f64| glam::DVec2::from(line.at_z(z));
            let n = 20_000;
            let dz = (z_range[1] - z_range[0]) / n as f64;
            let brute: f64 = (0..n)
                .map(|s| {
                    let z = z_range[0] + (s as f64 + 0.5) * dz;
                    (at(&line, z) - at(&stored, z)).length() * dz
                })
                .sum();
            let e = eps1_dpp(&l.config, &line, z_range);
            assert!(
                (e - brute).abs() <= 1e-5 * brute.max(1e-6),
                "{grid:?}: {e} vs {brute}"
            );
        }
    }
}

#[test]
fn planner_trades_directions_against_positions_under_a_budget() {
    let sp = ProjectionSpace::REFERENCE;
    let z_range = [-180.0, 180.0];
    let opts = DppPlanOptions {
        n_rays: 4000,
        ..Default::default()
    };
    for grid in GRIDS {
        let mut best = Vec::new();
        for budget in [64u64 << 20, 256 << 20] {
            let c = plan_dpp(&sp, grid, z_range, budget, 2, &opts).unwrap();
            eprintln!(
                "{grid:?}, {} MiB:\n{}",
                budget >> 20,
                format_dpp_candidates(&c, 4)
            );
            assert!(c.iter().all(|c| c.bytes <= budget));
            assert!(c
                .windows(2)
                .all(|w| w[0].eps1.mean_mm2 <= w[1].eps1.mean_mm2));
            // The finest fitting steps use the budget.
            assert!(c[0].bytes as f64 > 0.9 * budget as f64, "{:?}", c[0]);
            // The optimum is a balance, not an end of the ratio grid.
            let r = c[0].ratio();
            assert!(r > opts.ratios_mm_per_deg[0] && r < *opts.ratios_mm_per_deg.last().unwrap());
            let l = DppLayout::new(&sp, c[0].config).unwrap();
            assert_eq!(l.total_samples, c[0].samples);
            best.push(c[0].eps1.mean_mm2);
        }
        assert!(best[1] < best[0], "{best:?}");
    }
    assert!(plan_dpp(&sp, DirGrid::Spherical, z_range, 1 << 10, 2, &opts).is_err());
    let _ = summarize_eps1(vec![1.0], z_range);
}

fn tmp(name: &str) -> common::Scratch {
    common::scratch("test-dpp", name)
}

use common::scene;

fn small_opts() -> BakeOptions {
    BakeOptions {
        block_samples: 40_000,
        ..Default::default()
    }
}

/// The field session serves each DPP grid with the light field's own pixels, refuses a pose
/// outside the space with `Fallback::Refuse` and ray-marches it with `Fallback::Raymarch`.
#[test]
fn a_session_serves_each_dpp_grid() {
    let ctx = gpu();
    let s = scene();
    let frame = Frame::of(&s.geo);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &s.vol, TexelFormat::R32Float).unwrap();
    let baker = GpuBaker::<DppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let renderer = FieldRenderer::new::<DppLayout>(&ctx.device).unwrap();
    let dir = tmp("session");
    for grid in GRIDS {
        let layout = DppLayout::new(&s.space, config(grid, 2.0, 4.0)).unwrap();
        let path = dir.join(format!("{}.zarr", grid.parameterization()));
        let ct = BakeCt::new(&s.vol, &gv, &frame);
        bake(
            &ctx.device,
            &ctx.queue,
            &baker,
            &ct,
            &layout,
            &path,
            &small_opts(),
        )
        .unwrap();
        let field = FieldDpp::open(&path, Some(&s.vol)).unwrap();
        assert_eq!(field.meta.common.parameterization, grid.parameterization());
        let gfield =
            GpuField::upload(&ctx.device, &ctx.queue, &field.layout, &field.samples).unwrap();
        // The session serves it too, with the same pixels.
        let session = FieldSession::open(
            &ctx.device,
            &ctx.queue,
            &path,
            Some(&s.vol),
            &Renderers::default(),
            DeviceChoice::Gpu,
        )
        .unwrap();
        assert_eq!(
            session.method_name(RenderedBy::LightField),
            format!("lightfield-{}", grid.parameterization())
        );
        let pose = Pose::new([3.0, -2.0, 2.5], [8.0, -6.0, 9.0]);
        let (img, how) = session
            .render(&ctx.device, &ctx.queue, &s.geo, &[pose], Fallback::Refuse)
            .unwrap();
        assert_eq!(how, vec![RenderedBy::LightField]);
        let direct = renderer
            .render::<Vec<f32>>(
                &ctx.device,
                &ctx.queue,
                &gfield,
                &[FanBeam::from(&s.geo.ray_fan_beam(&pose))],
                48,
                48,
            )
            .unwrap();
        assert_eq!(img, direct);
        let outside = Pose::new([0.0; 3], [0.0, 0.0, 30.0]);
        let e = session
            .render(
                &ctx.device,
                &ctx.queue,
                &s.geo,
                &[outside],
                Fallback::Refuse,
            )
            .unwrap_err();
        assert!(matches!(e, lfdrr::Error::OutsideSpace(_)), "{e}");
        let (_, how) = session
            .render(
                &ctx.device,
                &ctx.queue,
                &s.geo,
                &[outside],
                Fallback::Raymarch,
            )
            .unwrap();
        assert_eq!(how, vec![RenderedBy::RaymarchFallback]);
    }
}

#[test]
fn wrong_fields_are_refused() {
    let ctx = gpu();
    let s = scene();
    let frame = Frame::of(&s.geo);
    let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &s.vol, TexelFormat::R32Float).unwrap();
    let dir = tmp("refuse");
    let dpp = dir.join("dpp.zarr");
    let layout = DppLayout::new(&s.space, config(DirGrid::Spherical, 4.0, 12.0)).unwrap();
    let baker = GpuBaker::<DppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    let bake_dpp = |o: &BakeOptions| {
        bake(
            &ctx.device,
            &ctx.queue,
            &baker,
            &BakeCt::new(&s.vol, &gv, &frame),
            &layout,
            &dpp,
            o,
        )
    };
    bake_dpp(&BakeOptions::default()).unwrap();
    // A 2PP is not a DPP, and the other way round; either opens as AnyField.
    let p2 = dir.join("2pp.zarr");
    let small = Slab2ppLayout::new(
        &s.space,
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 12.0,
            uv_step_mm: 12.0,
        },
    )
    .unwrap();
    let baker2 = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
    bake(
        &ctx.device,
        &ctx.queue,
        &baker2,
        &BakeCt::new(&s.vol, &gv, &frame),
        &small,
        &p2,
        &BakeOptions::default(),
    )
    .unwrap();
    let e = FieldDpp::open(&p2, None).expect_err("refused");
    assert!(e.to_string().contains("not a DPP"), "{e}");
    let e = Field2pp::open(&dpp, None).expect_err("refused");
    assert!(e.to_string().contains("not a 2PP"), "{e}");
    assert!(matches!(
        AnyField::open(&p2, None).unwrap(),
        AnyField::TwoPlane(_)
    ));
    assert!(matches!(
        AnyField::open(&dpp, None).unwrap(),
        AnyField::Dpp(_)
    ));
    // One session serves every parameterization.
    assert!(FieldSession::open(
        &ctx.device,
        &ctx.queue,
        &p2,
        None,
        &Renderers::default(),
        DeviceChoice::Gpu
    )
    .is_ok());
    assert!(FieldSession::open(
        &ctx.device,
        &ctx.queue,
        &dpp,
        None,
        &Renderers::default(),
        DeviceChoice::Gpu
    )
    .is_ok());
    // Attributes edited after the bake: a lattice that no longer matches, a moved plane, another
    // grid, another layout math. Each is refused by the attributes' digest, and, the digest
    // forged too, by its own check.
    let attrs_path = dpp.join("zarr.json");
    let original = std::fs::read_to_string(&attrs_path).unwrap();
    let edits: [(&str, Option<&str>, serde_json::Value, &str); 4] = [
        (
            "config",
            Some("dir_step_deg"),
            serde_json::json!(3.0),
            "lattice|windows",
        ),
        ("plane_z_mm", None, serde_json::json!(5.0), "plane P"),
        (
            "parameterization",
            None,
            serde_json::json!("dpp-equal-area"),
            "disagrees",
        ),
        (
            "layout_math_version",
            None,
            serde_json::json!(0),
            "math is version 1",
        ),
    ];
    for (key, sub, value, deeper) in edits {
        let mut json: serde_json::Value = serde_json::from_str(&original).unwrap();
        match sub {
            Some(k) => json["attributes"][key][k] = value.clone(),
            None => json["attributes"][key] = value.clone(),
        }
        std::fs::write(&attrs_path, json.to_string()).unwrap();
        let e = FieldDpp::open(&dpp, None).expect_err("refused").to_string();
        assert!(e.contains("edited after the bake"), "{key}: {e}");
        common::write_attributes_with_digest(&attrs_path, &mut json);
        let e = FieldDpp::open(&dpp, None).expect_err("refused").to_string();
        eprintln!("{key} = {value}, digest forged: {e}");
        assert!(deeper.split('|').any(|d| e.contains(d)), "{key}: {e}");
    }
    std::fs::write(&attrs_path, &original).unwrap();
    assert!(FieldDpp::open(&dpp, Some(&s.vol)).is_ok());
}

/// `lfdrr bake --param dpp*` (explicit steps or the planner), `lfdrr plan --param dpp` and
/// `lfdrr render --lf` from a DPP, through the binary.
#[test]
fn cli_bakes_plans_and_renders_dpp_fields() {
    let run = |args: &[&str]| {
        let out = common::lfdrr().args(args).output().expect("lfdrr runs");
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).into_owned()
                + &String::from_utf8_lossy(&out.stderr),
        )
    };
    let d = tmp("cli");
    let vol = Phantom::thorax()
        .voxelize([40, 28, 32], [8.0; 3], 1)
        .unwrap();
    let ct = d.join("ct.mha");
    lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
    let ct_s = ct.display().to_string();
    let field = d.join("ea.zarr").display().to_string();
    let (ok, out) = run(&[
        "bake",
        "--ct",
        &ct_s,
        "--param",
        "dpp-equal-area",
        "--dir-step",
        "3",
        "--pos-step",
        "10",
        "--sample",
        "f16",
        "--out",
        &field,
    ]);
    assert!(ok && out.contains("dpp-equal-area layout"), "{out}");
    let stored = FieldDpp::open(std::path::Path::new(&field), Some(&vol)).unwrap();
    assert_eq!(stored.meta.layout.config.grid, DirGrid::EqualArea);
    assert_eq!(stored.meta.common.sample_type, "f16");
    let drr = d.join("drr.npy");
    let (ok, out) = run(&[
        "render",
        "--lf",
        &field,
        "--pose",
        "2,-1,1,5,-5,5",
        "--pixels",
        "32",
        "--out",
        &drr.display().to_string(),
    ]);
    assert!(ok, "{out}");
    assert!(std::fs::read(&drr).unwrap().len() > 32 * 32 * 4);
    // The planner chooses the steps under the budget.
    let planned = d.join("planned.zarr").display().to_string();
    let (ok, out) = run(&[
        "bake", "--ct", &ct_s, "--param", "dpp", "--budget", "1MiB", "--out", &planned,
    ]);
    assert!(ok && out.contains("DPP candidates"), "{out}");
    let f = FieldDpp::open(std::path::Path::new(&planned), None).unwrap();
    assert!(
        f.layout.total_samples * 2 <= 1 << 20,
        "{}",
        f.layout.total_samples
    );
    let (ok, out) = run(&[
        "plan", "--ct", &ct_s, "--param", "dpp", "--budget", "4MiB", "--rays", "2000",
    ]);
    assert!(ok && out.contains("best: directional step"), "{out}");
    // Steps of the other parameterization are refused, by name.
    let (ok, out) = run(&[
        "bake",
        "--ct",
        &ct_s,
        "--dir-step",
        "2",
        "--pos-step",
        "4",
        "--out",
        &field,
    ]);
    assert!(!ok && out.contains("DPP steps"), "{out}");
    let (ok, out) = run(&[
        "bake", "--ct", &ct_s, "--param", "dpp", "--z-st", "0", "--out", &field,
    ]);
    assert!(!ok && out.contains("2PP planes"), "{out}");
    let (ok, out) = run(&[
        "bake",
        "--ct",
        &ct_s,
        "--param",
        "dpp",
        "--dir-step",
        "2",
        "--out",
        &field,
    ]);
    assert!(!ok && out.contains("--pos-step"), "{out}");
}
