//! Beams through two materials from the service: a field baked with water and bone, a request
//! naming an energy, a built-in spectrum, a spectrum the service loaded at start, or one given
//! inline; each answer bitwise the library's own render of the same field. A field of one
//! material refuses such a request with the library's words. `/v1/register` takes the same
//! beams.

mod support;

use lfdrr::physics::{Beam, Spectrum};
use support::*;

#[test]
fn beams_render_from_a_two_material_field_as_the_library_renders_them() {
    let ctx = gpu();
    let d = common::scratch("service-materials", "beams");
    let path = d.join("two.zarr");
    bake_phantom(&ctx, &phantom(), &path, true);
    let csv = d.join("soft.csv");
    std::fs::write(&csv, "energy_kev,fluence\n30,1\n50,2\n70,1\n").unwrap();
    let mut soft = Spectrum::parse(&csv.display().to_string()).unwrap();
    soft.name = "soft".into();
    let config = ServiceConfig {
        spectra: vec![soft.clone()],
        ..ServiceConfig::default()
    };
    let two = load_field(&ctx, "two", &path, None).unwrap();
    let (one_path, _) = field();
    let one = load_field(&ctx, "one", one_path, None).unwrap();
    let srv = Server::start_with(&ctx, vec![two, one], config);
    let a = agent();
    // Where `load_field` renders it: the GPU renderer (the beam mapped on the device).
    let session = FieldSession::open(
        &ctx.device,
        &ctx.queue,
        &path,
        None,
        &Renderers::default(),
        DeviceChoice::Gpu,
    )
    .unwrap();
    let geo = geo_64();
    let poses = random_poses(3, 11);
    let pose_list: Vec<String> = poses.iter().map(pose_json).collect();
    let inline = Spectrum::new("inline", vec![40.0, 80.0], vec![1.0, 3.0]).unwrap();
    let cases = [
        (
            r#""energy_kev":60"#,
            Beam::new(0.02, Some(60.0), None, None),
        ),
        (
            r#""spectrum":"120kvp","detector_response":"photon-counting""#,
            Beam::new(
                0.02,
                None,
                Some(Spectrum::parse("120kvp").unwrap()),
                Some(lfdrr::physics::DetectorResponse::PhotonCounting),
            ),
        ),
        (
            r#""spectrum":"soft""#,
            Beam::new(0.02, None, Some(soft), None),
        ),
        (
            r#""spectrum":[[40,1],[80,3]],"quantity":"intensity""#,
            Beam::new(0.02, None, Some(inline), None),
        ),
    ];
    for (extra, beam) in cases {
        let beam = beam.unwrap();
        let body = format!(
            r#"{{"field":"two","poses":[{}],"format":"f32","detector":{DET},{extra}}}"#,
            pose_list.join(",")
        );
        let r = post(&a, &srv.url("/v1/drr/batch"), &body);
        assert_eq!(r.status, 200, "{extra}: {}", r.error());
        let q = if extra.contains("intensity") {
            Quantity::Intensity
        } else {
            Quantity::LineIntegral
        };
        let (want, _) = session
            .render_beam(
                &ctx.device,
                &ctx.queue,
                &geo,
                &poses,
                Fallback::Refuse,
                &session.beam_map(&beam),
                q,
            )
            .unwrap();
        assert!(
            same_bits(&r.f32s(), &want),
            "{extra}: differs from the library"
        );
    }
    // One pose by /v1/drr too.
    let body = format!(
        r#"{{"field":"two","pose":{},"format":"f32","detector":{DET},"energy_kev":60}}"#,
        pose_list[0]
    );
    let r = post(&a, &srv.url("/v1/drr"), &body);
    assert_eq!(r.status, 200, "{}", r.error());
    let beam = Beam::new(0.02, Some(60.0), None, None).unwrap();
    let (want, _) = session
        .render_beam(
            &ctx.device,
            &ctx.queue,
            &geo,
            &poses[..1],
            Fallback::Refuse,
            &session.beam_map(&beam),
            Quantity::LineIntegral,
        )
        .unwrap();
    assert!(same_bits(&r.f32s(), &want));
    // Refusals, in the library's words.
    for (field, extra, words) in [
        (
            "one",
            r#""energy_kev":60"#,
            "water-equivalent path lengths only",
        ),
        (
            "two",
            r#""spectrum":"hard""#,
            "`hard` is not a spectrum of this service (soft, 70kvp, 120kvp)",
        ),
        ("two", r#""energy_kev":200"#, "200 keV: within 1-150 keV"),
        (
            "two",
            r#""spectrum":[[50,1],[40,1]]"#,
            "energies must increase strictly",
        ),
        (
            "two",
            r#""energy_kev":60,"quantity":"wepl""#,
            "wepl is the water-equivalent path length",
        ),
    ] {
        let body = format!(
            r#"{{"field":"{field}","pose":{},"format":"f32","detector":{DET},{extra}}}"#,
            pose_list[0]
        );
        let r = post(&a, &srv.url("/v1/drr"), &body);
        assert_eq!(r.status, 422, "{extra}");
        assert!(r.error().contains(words), "{extra}: {}", r.error());
    }
    // A registration of a 70 kVp X-ray (the field's own DRR at the first pose) with that
    // spectrum; a field of one material refuses the beam with the same words.
    use base64::Engine;
    let beam = Beam::new(0.02, None, Some(Spectrum::parse("70kvp").unwrap()), None).unwrap();
    let (xray, _) = (session.render_beam(
        &ctx.device,
        &ctx.queue,
        &geo,
        &poses[..1],
        Fallback::Refuse,
        &session.beam_map(&beam),
        Quantity::LineIntegral,
    ))
    .unwrap();
    let bytes: Vec<u8> = xray.iter().flat_map(|v| v.to_le_bytes()).collect();
    let b64 = base64::engine::general_purpose::STANDARD.encode(bytes);
    let register = |field: &str, extra: &str| {
        let body = format!(
            r#"{{"views":[{{"field":"{field}","xray":"{b64}","xray_encoding":"f32","detector":{DET}}}],{extra}}}"#
        );
        post(&a, &srv.url("/v1/register"), &body)
    };
    let r = register("two", r#""spectrum":"70kvp""#);
    assert_eq!(r.status, 200, "{}", r.error());
    let j = r.json();
    assert!(j["beam"].as_str().unwrap().contains("70kvp"), "{j}");
    assert!(j["similarity"].as_f64().unwrap() > 0.999, "{j}");
    let r = register("one", r#""energy_kev":60"#);
    assert_eq!(r.status, 422);
    assert!(
        r.error().contains("water-equivalent path lengths only"),
        "{}",
        r.error()
    );
    srv.stop().unwrap();
}
