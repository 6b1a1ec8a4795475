//! Geometries at the edges: voxel spacings of 0.01 mm and 100 mm render the same line integrals
//! in the exact Siddon and the GPU ray-march; a source or detector inside the CT's box is
//! refused by name (the request check every CT render passes, the CLI's renderers, the bake).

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
            .render(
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
