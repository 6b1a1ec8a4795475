//! The service's renders end to end: every endpoint, bitwise identity with a direct
//! `FieldSession::render` and with `lfdrr render --lf` (2PP, DPP, the CPU renderer), the ray-march
//! fallback, concurrent clients, RT Images. Servers bind 127.0.0.1:0.

mod support;

use support::*;

#[test]
fn every_endpoint_answers_and_images_match_a_direct_render() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let (path, _) = field();
    let session = gpu_session(&ctx, path, None);
    let geo = geo_64();

    let h = get(&a, &srv.url("/healthz"));
    assert_eq!(h.status, 200);
    let hj = h.json();
    assert_eq!(hj["status"], "ok");
    assert_eq!(hj["fields"][0], "thorax");
    assert!(hj["adapter"].as_str().unwrap().len() > 3, "{hj}");

    let f = get(&a, &srv.url("/v1/fields"));
    assert_eq!(f.status, 200);
    let fj = f.json();
    let info = &fj["fields"][0];
    assert_eq!(info["name"], "thorax");
    assert_eq!(info["parameterization"], "2pp");
    assert_eq!(info["space"]["tau_deg"], 5.0);
    assert_eq!(info["samples"].as_u64(), Some(session.total_samples));
    assert_eq!(
        info["bytes_on_device"].as_u64(),
        Some(session.device_bytes())
    );
    assert!(info["bytes_on_disk"].as_u64().unwrap() > 0);
    assert_eq!(info["ct_hash"], session.meta.ct.content_hash.as_str());
    assert_eq!(info["has_ct"], false);
    let estimate = info["error_estimate"].as_str().unwrap().to_string();
    assert!(estimate.starts_with("eps1-mean-dev-mm="), "{estimate}");
    // The server's paths are not shown unless asked for (`--expose-paths`).
    assert!(info.get("path").is_none(), "{info}");

    let o = get(&a, &srv.url("/openapi.json"));
    assert_eq!(o.status, 200);
    let oj = o.json();
    assert!(oj["openapi"].as_str().unwrap().starts_with("3."));
    for p in [
        "/v1/drr",
        "/v1/drr/batch",
        "/v1/fields",
        "/healthz",
        "/metrics",
        "/openapi.json",
    ] {
        assert!(oj["paths"].get(p).is_some(), "openapi lacks {p}");
    }

    // One pose in every format and quantity: the same bytes as the direct render.
    let pose = Pose::new([2.0, -1.5, 3.0], [4.0, -7.5, 6.0]);
    for (q, qname, mu) in [
        (Quantity::LineIntegral, None, 0.02),
        (Quantity::Wepl, Some("wepl"), 0.02),
        (Quantity::Intensity, Some("intensity"), 0.031),
    ] {
        let (want, how) = direct(&session, &ctx, &geo, &[pose], false, q, mu);
        assert_eq!(how, vec![RenderedBy::LightField]);
        let extra = |fmt: &str| {
            let mut s = format!(r#","format":"{fmt}""#);
            if let Some(n) = qname {
                s += &format!(r#","quantity":"{n}","mu_water":{mu}"#);
            }
            s
        };
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("f32")));
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(r.header("x-width"), "64");
        assert_eq!(r.header("x-height"), "64");
        assert_eq!(r.header("x-dtype"), "float32");
        assert_eq!(r.header("x-method"), "lightfield-2pp");
        assert_eq!(r.header("x-quantity"), q.name());
        assert_eq!(r.header("x-error-estimate"), estimate);
        assert_eq!(r.header("content-type"), "application/octet-stream");
        assert!(
            same_bits(&r.f32s(), &want),
            "{qname:?}: f32 differs from the direct render"
        );
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("npy")));
        assert_eq!(r.status, 200);
        assert_eq!(r.body, lfdrr::output::npy_bytes(&want, &[64, 64]));
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("exr")));
        assert_eq!(r.status, 200);
        assert_eq!(r.header("content-type"), "image/x-exr");
        assert_eq!(r.body, lfdrr::output::exr_bytes(&want, 64, 64).unwrap());
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("png")));
        assert_eq!(r.status, 200);
        assert_eq!(r.header("x-dtype"), "uint16");
        assert_eq!(r.header("content-type"), "image/png");
        assert!(r.header("x-window").contains(','));
        assert_eq!(r.body, lfdrr::output::png_bytes(&want, 64, 64, None));
    }

    // The default detector is the reference one: 512x512 over 200x200 mm at SID 1600.
    let r = post(
        &a,
        &srv.url("/v1/drr"),
        &format!(
            r#"{{"field":"thorax","pose":{},"format":"f32"}}"#,
            pose_json(&pose)
        ),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!((r.header("x-width"), r.header("x-height")), ("512", "512"));
    let mut g512 = geo;
    g512.detector = Detector::from_field(512, 512, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let (want, _) = direct(
        &session,
        &ctx,
        &g512,
        &[pose],
        false,
        Quantity::LineIntegral,
        0.02,
    );
    assert!(same_bits(&r.f32s(), &want));

    // A batch: one contiguous array, npy [n, rows, cols] or raw f32.
    let poses = random_poses(7, 11);
    let list = serde_json::to_string(
        &poses
            .iter()
            .map(|p| serde_json::from_str::<serde_json::Value>(&pose_json(p)).unwrap())
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let (want, _) = direct(&session, &ctx, &geo, &poses, false, Quantity::Wepl, 0.02);
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(r#"{{"field":"thorax","poses":{list},"quantity":"wepl","detector":{DET}}}"#),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("x-count"), "7");
    assert_eq!(r.header("content-type"), "application/x-npy");
    assert_eq!(r.header("x-method"), ["lightfield-2pp"; 7].join(","));
    assert_eq!(r.body, lfdrr::output::npy_bytes(&want, &[7, 64, 64]));
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(
            r#"{{"field":"thorax","poses":{list},"quantity":"wepl","detector":{DET},"format":"f32"}}"#
        ),
    );
    assert_eq!(r.status, 200);
    assert!(same_bits(&r.f32s(), &want));

    // Metrics: Prometheus text with what was just served.
    let m = get(&a, &srv.url("/metrics"));
    assert_eq!(m.status, 200);
    assert!(m.header("content-type").starts_with("text/plain"));
    let text = String::from_utf8(m.body).unwrap();
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"/v1/drr\",status=\"200\"} 13"),
        "{text}"
    );
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"/v1/drr/batch\",status=\"200\"} 2"),
        "{text}"
    );
    assert!(
        text.contains(
            "lfdrr_http_request_duration_seconds_bucket{endpoint=\"/v1/drr\",le=\"+Inf\"} 13"
        ),
        "{text}"
    );
    assert!(
        text.contains("lfdrr_gpu_submission_seconds_count"),
        "{text}"
    );
    assert!(text.contains("lfdrr_gpu_poses_total 27"), "{text}");
    assert!(text.contains("lfdrr_queue_depth 0"), "{text}");
    assert!(text.contains("lfdrr_queue_capacity 64"), "{text}");
    srv.stop().unwrap();
}

#[test]
fn service_bytes_equal_the_cli_render_bitwise() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let (path, _) = field();
    let dir = path.parent().unwrap().join("cli");
    std::fs::create_dir_all(&dir).unwrap();
    let cli = |args: &[&str], out: &Path| cli_render(path, args, out);
    let pose = Pose::new([-3.0, 2.25, 1.0], [-8.0, 5.5, -9.0]);
    for (q, mu) in [
        ("line-integral", "0.02"),
        ("intensity", "0.027"),
        ("wepl", "0.02"),
    ] {
        let out = dir.join(format!("{q}.npy"));
        let want = cli(
            &[
                "--pose",
                &pose.to_string(),
                "--quantity",
                q,
                "--mu-water",
                mu,
            ],
            &out,
        );
        let r = post(
            &a,
            &srv.url("/v1/drr"),
            &drr_body(
                &pose,
                &format!(r#","format":"npy","quantity":"{q}","mu_water":{mu}"#),
            ),
        );
        assert_eq!(r.status, 200);
        assert_eq!(
            r.body, want,
            "{q}: service npy differs from `lfdrr render --lf`"
        );
        eprintln!("{q}: {} bytes identical to the CLI's", want.len());
    }
    // A batch against `--poses FILE` (an npy stack).
    let poses = random_poses(5, 77);
    let list_file = dir.join("poses.txt");
    std::fs::write(
        &list_file,
        poses.iter().map(|p| format!("{p}\n")).collect::<String>(),
    )
    .unwrap();
    let want = cli(
        &["--poses", list_file.to_str().unwrap()],
        &dir.join("stack.npy"),
    );
    let list: Vec<String> = poses.iter().map(pose_json).collect();
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(
            r#"{{"field":"thorax","poses":[{}],"detector":{DET}}}"#,
            list.join(",")
        ),
    );
    assert_eq!(r.status, 200);
    assert_eq!(
        r.body, want,
        "batch npy differs from `lfdrr render --lf --poses`"
    );
    srv.stop().unwrap();
}

#[test]
fn fallback_raymarches_outside_poses_when_the_ct_is_loaded() {
    let ctx = gpu();
    let srv = Server::start(&ctx, true, ServiceConfig::default());
    let a = agent();
    let (path, vol) = field();
    let session = gpu_session(&ctx, path, Some(vol));
    let geo = geo_64();
    let fj = get(&a, &srv.url("/v1/fields")).json();
    assert_eq!(fj["fields"][0]["has_ct"], true);
    let outside = Pose::new([0.0, 0.0, 7.0], [0.0, 0.0, 0.0]);
    // Without asking: still refused, naming the bound.
    let r = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&outside, r#","format":"f32""#),
    );
    assert_eq!(r.status, 422);
    assert!(r.error().contains("exceeds tau 5 deg"));
    // Asking: ray-marched, and the response says so.
    let r = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&outside, r#","format":"f32","fallback":"raymarch""#),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("x-method"), "raymarch-fallback");
    assert_eq!(r.header("x-error-estimate"), "unknown");
    let (want, how) = direct(
        &session,
        &ctx,
        &geo,
        &[outside],
        true,
        Quantity::LineIntegral,
        0.02,
    );
    assert_eq!(how, vec![RenderedBy::RaymarchFallback]);
    assert!(same_bits(&r.f32s(), &want));
    // A batch mixing both: per-pose methods, and the same bits as one direct render.
    let inside = Pose::new([1.0, 1.0, 1.0], [2.0, 3.0, 4.0]);
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(
            r#"{{"field":"thorax","poses":[{},{}],"detector":{DET},"fallback":"raymarch","format":"f32"}}"#,
            pose_json(&inside),
            pose_json(&outside)
        ),
    );
    assert_eq!(r.status, 200);
    assert_eq!(r.header("x-method"), "lightfield-2pp,raymarch-fallback");
    assert!(r.header("x-error-estimate").starts_with("eps1-"));
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &[inside, outside],
        true,
        Quantity::LineIntegral,
        0.02,
    );
    assert!(same_bits(&r.f32s(), &want));
    srv.stop().unwrap();
}

#[test]
fn concurrent_clients_get_the_direct_render_bits() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let (path, _) = field();
    let session = gpu_session(&ctx, path, None);
    let geo = geo_64();
    const CLIENTS: usize = 6;
    const PER: usize = 8;
    let poses = random_poses(CLIENTS * PER, 4242);
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &poses,
        false,
        Quantity::LineIntegral,
        0.02,
    );
    let n_px = (PX * PX) as usize;
    let url = srv.url("/v1/drr");
    let t = Instant::now();
    let results: Vec<Vec<(usize, Reply)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..CLIENTS)
            .map(|c| {
                let (url, poses) = (&url, &poses);
                s.spawn(move || {
                    let a = agent();
                    (0..PER)
                        .map(|k| {
                            let i = c * PER + k;
                            (i, post(&a, url, &drr_body(&poses[i], r#","format":"f32""#)))
                        })
                        .collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut max_batched = 0;
    for (i, r) in results.into_iter().flatten() {
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert!(
            same_bits(&r.f32s(), &want[i * n_px..(i + 1) * n_px]),
            "pose {i}: differs from the direct render"
        );
        max_batched = max_batched.max(r.header("x-batched-with").parse::<usize>().unwrap());
    }
    eprintln!(
        "{} requests from {CLIENTS} clients in {:.2} s; up to {max_batched} requests per GPU submission",
        CLIENTS * PER,
        t.elapsed().as_secs_f64()
    );
    assert_eq!(
        srv.state.metrics.request_count("/v1/drr", 200),
        (CLIENTS * PER) as u64
    );
    srv.stop().unwrap();
}

/// A DPP field of each direction grid of the phantom (baked once per test process).
fn dpp_fields() -> &'static Vec<(String, PathBuf)> {
    static FIELDS: OnceLock<Vec<(String, PathBuf)>> = OnceLock::new();
    FIELDS.get_or_init(|| {
        let ctx = gpu();
        let (path2, vol) = field();
        let geo = BeamGeometry::reference(vol.center_mm());
        let gv = GpuVolume::upload(&ctx.device, &ctx.queue, vol, TexelFormat::R32Float).unwrap();
        let baker = GpuBaker::<DppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
        let frame = Frame::of(&geo);
        let mut out = Vec::new();
        for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
            let layout = DppLayout::new(
                &space(),
                DppConfig {
                    grid,
                    dir_step_deg: 2.0,
                    pos_step_mm: 6.0,
                },
            )
            .unwrap();
            let name = grid.parameterization().to_string();
            let path = path2.parent().unwrap().join(format!("{name}.zarr"));
            bake(
                &ctx.device,
                &ctx.queue,
                &baker,
                &BakeCt::new(vol, &gv, &frame),
                &layout,
                &path,
                &BakeOptions::default(),
            )
            .unwrap();
            out.push((name, path));
        }
        out
    })
}

/// Fields loaded for the native CPU renderer (`lfdrr serve --device cpu`): described so, held
/// in host memory, and answered bitwise as `lfdrr render --lf --device cpu` renders them, for
/// every parameterization.
#[test]
fn the_service_serves_cpu_rendered_fields_bitwise_equal_to_the_cli() {
    let ctx = gpu();
    let renderers = lfdrr::lightfield::render::Renderers::default();
    let mut all: Vec<(String, PathBuf)> = dpp_fields().clone();
    all.push(("thorax".into(), field().0.clone()));
    let fields: Vec<_> = all
        .iter()
        .map(|(name, path)| {
            service::load_field_on(
                &ctx.device,
                &ctx.queue,
                name,
                path,
                None,
                &renderers,
                DeviceChoice::Cpu,
            )
            .unwrap()
        })
        .collect();
    let srv = Server::start_with(&ctx, fields, ServiceConfig::default());
    let a = agent();
    let fj = get(&a, &srv.url("/v1/fields")).json();
    let pose = Pose::new([2.0, -1.5, 1.0], [6.0, -4.0, 3.0]);
    for (name, path) in &all {
        let info = fj["fields"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["name"] == name.as_str())
            .unwrap_or_else(|| panic!("{name} not in {fj}"));
        assert_eq!(info["renderer"], "cpu", "{info}");
        assert_eq!(info["bytes_on_device"], 0, "{info}");
        let want = cli_npy(path, "cpu", &pose, &path.with_extension("cpu.npy"));
        let r = post(&a, &srv.url("/v1/drr"), &drr_npy_body(name, &pose));
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(
            r.body, want,
            "{name}: service npy (CPU renderer) differs from `lfdrr render --lf --device cpu`"
        );
    }
}

#[test]
fn the_service_serves_dpp_fields_bitwise_equal_to_the_cli() {
    let ctx = gpu();
    let fields: Vec<_> = dpp_fields()
        .iter()
        .map(|(name, path)| load_field(&ctx, name, path, None).unwrap())
        .collect();
    let srv = Server::start_with(&ctx, fields, ServiceConfig::default());
    let a = agent();
    let fj = get(&a, &srv.url("/v1/fields")).json();
    let pose = Pose::new([2.0, -1.5, 1.0], [6.0, -4.0, 3.0]);
    for (name, path) in dpp_fields() {
        let info = fj["fields"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["name"] == name.as_str())
            .unwrap_or_else(|| panic!("{name} not in {fj}"));
        assert_eq!(info["parameterization"], name.as_str());
        // The layout is described, and the error estimate comes from the DPP's own eps1.
        assert_eq!(info["layout"]["config"]["dir_step_deg"], 2.0, "{info}");
        assert!(
            info["layout"]["dir_count"][0].as_u64().unwrap() > 2,
            "{info}"
        );
        let est = info["error_estimate"].as_str().unwrap();
        assert!(est.starts_with("eps1-mean-dev-mm="), "{est}");
        let mean: f64 = est["eps1-mean-dev-mm=".len()..]
            .split(';')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(mean > 0.0 && mean < 10.0, "{est}");

        // `lfdrr render --lf` of the same pose, through the binary, on the GPU device as the
        // service renders (`--device auto` picks the CPU renderer on lavapipe, whose DPP trig
        // is the CPU twin's, not the adapter's).
        let want = cli_npy(path, "gpu", &pose, &path.with_extension("npy"));
        let r = post(&a, &srv.url("/v1/drr"), &drr_npy_body(name, &pose));
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(r.header("x-method"), format!("lightfield-{name}"));
        assert_eq!(
            r.body, want,
            "{name}: service npy differs from `lfdrr render --lf`"
        );
        // And both equal the session's own render, with finite, positive path lengths.
        let session = gpu_session(&ctx, path, None);
        let (img, _) = direct(
            &session,
            &ctx,
            &geo_64(),
            &[pose],
            false,
            Quantity::Wepl,
            0.02,
        );
        let npy = lfdrr::output::npy_bytes(&img, &[PX as usize, PX as usize]);
        assert_eq!(npy, want, "{name}: the CLI differs from the session");
        assert!(img.iter().all(|v| v.is_finite()) && img.iter().sum::<f32>() > 0.0);
        eprintln!(
            "{name}: {} bytes identical (service, CLI, session)",
            want.len()
        );
    }
    srv.stop().unwrap();
}

#[test]
fn the_service_answers_an_rt_image_of_the_drr() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let p = random_poses(1, 5)[0];
    let f32s = post(&a, &srv.url("/v1/drr"), &drr_body(&p, r#","format":"f32""#));
    let dcm = post(&a, &srv.url("/v1/drr"), &drr_body(&p, r#","format":"dcm""#));
    assert_eq!(dcm.status, 200, "{}", String::from_utf8_lossy(&dcm.body));
    assert_eq!(dcm.header("content-type"), "application/dicom");
    let path = std::env::temp_dir().join(format!("lfdrr-service-{}.dcm", std::process::id()));
    std::fs::write(&path, &dcm.body).unwrap();
    let x = lfdrr::register::xray::read_xray(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    let want = f32s.f32s();
    let (slope, _) = lfdrr::clinical::rtimage::rescale_of(&want).unwrap();
    let max_d = x
        .image
        .pixels
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs() as f64)
        .fold(0.0, f64::max);
    assert!(
        max_d <= slope / 2.0 + 1e-6,
        "max |d| {max_d}, slope {slope}"
    );
    assert_eq!((x.image.cols, x.image.rows), (PX, PX));
    assert_eq!(x.tags.sid_mm, Some(1600.0));
    assert_eq!(x.tags.gantry_deg, Some(0.0));
}
