//! Geometries at the edges: voxel spacings of 0.01 mm and 100 mm render the same line integrals
//! in the exact Siddon, the GPU ray-march and a light field baked for them (its GPU and CPU
//! renderers); a source or detector inside the CT's box is refused by name (the request check
//! every CT and light-field render passes, the CLI's renderers, the bake).

mod common;

use common::gpu;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::render::exact::ExactRenderer;
use lfdrr::render::raymarch::{FanParams, GpuRaymarcher, GpuVolume, TexelFormat};

/// The geometry of a `px`² detector covering `field_mm` at the isocenter (the volume's centre).
fn geometry(vol: &lfdrr::volume::Volume, px: u32, field_mm: f64) -> BeamGeometry {
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(px, px, [field_mm; 2], 1000.0, 1600.0).unwrap();
    geo
}

#[test]
fn extreme_spacings_render_the_same_line_integrals_in_every_renderer() {
    let ctx = gpu();
    for (spacing, field) in [(0.01, 0.2), (100.0, 1000.0)] {
        // Water: 8 voxels across, so the central ray crosses 8 * spacing mm of it.
        let vol = common::constant_volume([8, 8, 8], [spacing; 3], 0.0);
        let geo = geometry(&vol, 33, field);
        let fan = geo.ray_fan(&Pose::IDENTITY);
        let exact = ExactRenderer::new(&vol).render(&fan);
        let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
        let rm = GpuRaymarcher::new(&ctx.device, Sampling::Manual).unwrap();
        let march = rm
            .render::<Vec<f32>>(
                &ctx.device,
                &ctx.queue,
                &gv,
                &[FanParams::new(&gv.voxel_from_world, &fan)],
                [33, 33],
                0.5,
            )
            .unwrap();
        let centre = 16 * 33 + 16;
        let want = 8.0 * spacing;
        println!(
            "spacing {spacing} mm: central WEPL exact {} mm, ray-march {} mm (want {want})",
            exact[centre], march[centre]
        );
        // The exact renderer to float32 rounding; the ray-march within its edge blending (a
        // trilinear sample half a voxel inside the box's face).
        for (name, img, tol) in [("exact", &exact, 1e-6), ("ray-march", &march, 5e-3)] {
            let got = img[centre] as f64;
            assert!(
                (got - want).abs() < tol * want,
                "spacing {spacing} mm, {name}: {got} mm, want {want}"
            );
            assert!(img.iter().all(|v| v.is_finite()), "{name}: finite");
        }
        let a = lfdrr::metrics::compare(&march, &exact);
        assert!(
            a.rel_l2 < 0.02,
            "spacing {spacing}: ray-march vs exact {a:?}"
        );
    }
}

#[test]
fn a_source_or_detector_inside_the_ct_box_is_refused_by_name() {
    use lfdrr::request::{GeometrySpec, Limits, RenderRequest};
    // A 2400 mm box about the isocenter: the source (1000 mm) lies inside it.
    let big = common::constant_volume([24, 24, 24], [100.0; 3], 0.0);
    let r = RenderRequest::default();
    let e = r
        .for_volume(&big, &Limits::default())
        .unwrap_err()
        .to_string();
    println!("{e}");
    assert!(e.contains("the source lies inside the CT's box"), "{e}");
    assert!(e.contains("increase the SAD"), "{e}");
    // A 1600 mm box: the source is outside, the detector (600 mm past the isocenter) inside.
    let wide = common::constant_volume([16, 16, 16], [100.0; 3], 0.0);
    let e = r
        .for_volume(&wide, &Limits::default())
        .unwrap_err()
        .to_string();
    println!("{e}");
    assert!(e.contains("the detector lies inside the CT's box"), "{e}");
    // Moved away by a longer SID, it renders.
    let far = RenderRequest {
        geometry: GeometrySpec {
            sid_mm: Some(2400.0),
            ..GeometrySpec::default()
        },
        ..RenderRequest::default()
    };
    assert!(far.for_volume(&wide, &Limits::default()).is_ok());
    // The CLI refuses it with the same words, for both CT renderers.
    let dir = common::scratch("extremes", "box");
    let ct = dir.join("big.mha");
    lfdrr::volume::metaimage::write_mha(&ct, &big).unwrap();
    for method in ["raymarch", "exact"] {
        let out = dir.join(format!("{method}.npy"));
        let (ok, err) = common::run_status(
            common::lfdrr()
                .args(["render", "--ct"])
                .arg(&ct)
                .args(["--method", method, "--pixels", "16", "--out"])
                .arg(&out),
        );
        assert!(
            !ok && err.contains("the source lies inside the CT's box"),
            "{method}: {err}"
        );
        assert!(!out.exists(), "{method}: nothing written");
    }
}

#[test]
fn a_bake_whose_ct_reaches_the_source_is_refused() {
    use lfdrr::geometry::space::ProjectionSpace;
    use lfdrr::geometry::Frame;
    let big = common::constant_volume([24, 24, 24], [100.0; 3], 0.0);
    let frame = Frame::of(&BeamGeometry::reference(big.center_mm()));
    let e =
        lfdrr::lightfield::bake::check_ct_before_source(&big, &frame, &ProjectionSpace::REFERENCE)
            .unwrap_err()
            .to_string();
    assert!(e.contains("at or behind the source (d_si 1000 mm)"), "{e}");
    let small = common::small_thorax();
    let frame = Frame::of(&BeamGeometry::reference(small.center_mm()));
    lfdrr::lightfield::bake::check_ct_before_source(&small, &frame, &ProjectionSpace::REFERENCE)
        .unwrap();
}

/// Per voxel spacing, a random 8³ CT baked by the CLI into a light field whose space is scaled
/// to it, rendered through the CLI by the exact Siddon, the ray-march and the light field's GPU
/// and CPU renderers.
struct SpacingRenders {
    exact: Vec<f32>,
    raymarch: Vec<f32>,
    lf_gpu: Vec<f32>,
    lf_cpu: Vec<f32>,
}

fn bake_and_render_at(
    dir: &std::path::Path,
    spacing: f64,
    field: f64,
    pd: f64,
    tau: f64,
) -> SpacingRenders {
    let name = format!("s{spacing}");
    let half = 4.0 * spacing;
    let vol = common::random_volume(
        [8, 8, 8],
        [spacing; 3],
        glam::DVec3::splat(-half + 0.5 * spacing),
        glam::DMat3::IDENTITY,
        11,
    );
    let ct = dir.join(format!("{name}.mha"));
    lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
    let space = dir.join(format!("{name}.toml"));
    std::fs::write(
        &space,
        format!(
            "field_mm = [{field}, {field}]\nd_si_mm = 1000.0\npd_max_mm = [{pd}, {pd}, {pd}]\ntau_deg = {tau}\n"
        ),
    )
    .unwrap();
    let lf = dir.join(format!("{name}.zarr"));
    let (ok, err) = common::run_status(
        common::lfdrr()
            .args(["bake", "--budget", "2MiB", "--sample", "f32", "--ct"])
            .arg(&ct)
            .arg("--space")
            .arg(&space)
            .arg("--out")
            .arg(&lf),
    );
    assert!(ok, "bake at {spacing} mm: {err}");
    let render = |source: &[&str], tag: &str| -> Vec<f32> {
        let out = dir.join(format!("{name}-{tag}.npy"));
        let (ok, err) = common::run_status(
            common::lfdrr()
                .arg("render")
                .args(source)
                .args(["--pixels", "33", "--field", &field.to_string(), "--out"])
                .arg(&out),
        );
        assert!(ok, "{tag} at {spacing} mm: {err}");
        let img = lfdrr::register::xray::read_image(&out).unwrap().pixels;
        assert!(
            img.iter().all(|v| v.is_finite()),
            "{tag} at {spacing} mm: finite"
        );
        img
    };
    let (ct, lf) = (ct.to_str().unwrap(), lf.to_str().unwrap());
    SpacingRenders {
        exact: render(&["--ct", ct, "--method", "exact"], "exact"),
        raymarch: render(&["--ct", ct, "--method", "raymarch"], "raymarch"),
        lf_gpu: render(&["--lf", lf, "--device", "gpu"], "lf-gpu"),
        lf_cpu: render(&["--lf", lf, "--device", "cpu"], "lf-cpu"),
    }
}

fn sum(v: &[f32]) -> f64 {
    v.iter().map(|&x| x as f64).sum()
}

#[test]
fn extreme_spacings_bake_and_render_from_a_light_field() {
    let dir = common::scratch("extremes", "lf-spacings");
    // The same CT and space at 1 mm, and scaled by 1/100: (spacing mm, field, pd_max, tau).
    let unit = bake_and_render_at(&dir, 1.0, 20.0, 1.0, 1.0);
    let tiny = bake_and_render_at(&dir, 0.01, 0.2, 0.01, 0.01);
    // 100 mm voxels: an 800 mm CT, the widest field a 1000 mm source distance allows.
    let big = bake_and_render_at(&dir, 100.0, 800.0, 20.0, 2.0);
    for (spacing, r) in [(1.0, &unit), (0.01, &tiny), (100.0, &big)] {
        // The light field samples the ray-march (trilinear) of the CT; the exact Siddon sees
        // constant voxels, which on random 8³ voxels differs by about 10 % (rel L2).
        for (tag, img) in [
            ("ray-march", &r.raymarch),
            ("lf-gpu", &r.lf_gpu),
            ("lf-cpu", &r.lf_cpu),
        ] {
            let a = lfdrr::metrics::compare(img, &r.exact);
            let sums = sum(img) / sum(&r.exact);
            println!(
                "spacing {spacing} mm, {tag} vs exact: rel L2 {:.5}, max |d| {:.4e} of a peak {:.4e}, sum ratio {sums:.5}",
                a.rel_l2,
                a.max_abs,
                r.exact.iter().cloned().fold(0.0f32, f32::max)
            );
            assert!(a.rel_l2 < 0.13, "spacing {spacing} mm, {tag}: {a:?}");
            assert!(
                (sums - 1.0).abs() < 0.02,
                "spacing {spacing} mm, {tag}: sum ratio {sums}"
            );
        }
        let a = lfdrr::metrics::compare(&r.lf_gpu, &r.raymarch);
        let sums = sum(&r.lf_gpu) / sum(&r.raymarch);
        println!("spacing {spacing} mm, lf-gpu vs ray-march: {a:?}, sum ratio {sums:.5}");
        assert!(
            a.rel_l2 < 0.01 && (sums - 1.0).abs() < 0.002,
            "spacing {spacing} mm: {a:?}, sums {sums}"
        );
        let twins = lfdrr::metrics::compare(&r.lf_cpu, &r.lf_gpu);
        assert!(
            twins.rel_l2 < 1e-5,
            "spacing {spacing} mm, CPU vs GPU renderer: {twins:?}"
        );
    }
    // Scaled by 1/100, every renderer's images are the 1 mm ones scaled by 1/100: no length
    // in the code is absolute.
    for (tag, t, u) in [
        ("exact", &tiny.exact, &unit.exact),
        ("ray-march", &tiny.raymarch, &unit.raymarch),
        ("lf-gpu", &tiny.lf_gpu, &unit.lf_gpu),
    ] {
        let scaled: Vec<f32> = u.iter().map(|v| v * 0.01).collect();
        let a = lfdrr::metrics::compare(t, &scaled);
        println!("{tag}: 0.01 mm vs 1 mm scaled by 1/100: {a:?}");
        assert!(a.rel_l2 < 0.01, "{tag}: 0.01 mm vs 1 mm scaled: {a:?}");
    }
}

#[test]
fn a_light_field_render_with_its_detector_inside_the_ct_box_is_refused() {
    use lfdrr::request::{GeometrySpec, Limits, RenderRequest};
    // The CT: 800 mm across about the isocenter; the source (1000 mm) is outside it.
    let vol = common::constant_volume([8, 8, 8], [100.0; 3], 0.0);
    let geo = BeamGeometry::reference(vol.center_mm());
    let frame = lfdrr::geometry::Frame::of(&geo);
    let space = lfdrr::geometry::space::ProjectionSpace {
        field_mm: [800.0; 2],
        pd_max_mm: [20.0; 3],
        ..lfdrr::geometry::space::ProjectionSpace::REFERENCE
    };
    lfdrr::lightfield::bake::check_ct_before_source(&vol, &frame, &space).unwrap();
    let layout = lfdrr::lightfield::layout::Slab2ppLayout::new(
        &space,
        lfdrr::lightfield::layout::Slab2ppConfig {
            z_st_mm: 450.0,
            z_uv_mm: -450.0,
            st_step_mm: 50.0,
            uv_step_mm: 50.0,
        },
    )
    .unwrap();
    let meta = lfdrr::lightfield::field::FieldMeta::of(
        &layout,
        &frame,
        lfdrr::lightfield::field::CtMeta::of(&vol),
        lfdrr::lightfield::field::BakeMeta::new(0.5, Sampling::Manual, TexelFormat::R32Float),
        lfdrr::lightfield::store::SampleType::F32,
        1.0,
    );
    let at_sid = |sid: f64| RenderRequest {
        geometry: GeometrySpec {
            sid_mm: Some(sid),
            field_mm: Some([800.0; 2]),
            ..GeometrySpec::default()
        },
        ..RenderRequest::default()
    };
    // The detector 200 mm past the isocenter: inside the box (400 mm half-width).
    let e = at_sid(1200.0)
        .for_field(&meta.common, false, &Limits::default())
        .unwrap_err()
        .to_string();
    println!("{e}");
    assert!(e.contains("pose 0 "), "{e}");
    assert!(e.contains("the detector lies inside the CT's box"), "{e}");
    // Past the box, the same request is served.
    at_sid(1600.0)
        .for_field(&meta.common, false, &Limits::default())
        .unwrap();
}
