//! `POST /v1/register`: the CLI's pose bit for bit, the refusals of bad views and settings,
//! a registration past its deadline cancelled so that the worker serves the next request, and
//! the renders queued behind a registration served between its evaluations.

mod support;

use support::*;

#[test]
fn the_register_route_answers_the_pose_the_cli_answers_and_refuses_bad_views() {
    use base64::Engine;
    let ctx = gpu();
    let (path, vol) = field();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let url = srv.url("/v1/register");
    // The X-ray: the exact renderer at a known pose, in the field's frame and the test detector.
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(PX, PX, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let truth = Pose::new([1.0, -0.5, 0.5], [2.0, -1.5, 1.0]);
    let xray = lfdrr::render::exact::ExactRenderer::new(vol).render(&geo.ray_fan(&truth));
    let npy = lfdrr::output::npy_bytes(&xray, &[PX as usize, PX as usize]);
    let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let init = "[0,0,0,0,0,0]";
    let body = |xray: &str, extra: &str| {
        format!(
            r#"{{"views":[{{"field":"thorax","xray":"{xray}","detector":{DET}}}],"init":{init}{extra}}}"#
        )
    };
    let r = post(&a, &url, &body(&b64(&npy), ""));
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    for key in [
        "pose",
        "similarity",
        "converged",
        "iterations",
        "drrs",
        "seconds",
        "views",
    ] {
        assert!(j.get(key).is_some(), "no {key} in {j}");
    }
    let served: Vec<f64> = j["pose"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // The CLI on the same field and X-ray.
    let dir = common::scratch("test-service-reg", "cli");
    let xray_path = dir.join("xray.npy");
    std::fs::write(&xray_path, &npy).unwrap();
    let out = dir.join("result.json");
    let st = common::lfdrr()
        .args(["register", "--lf"])
        .arg(path)
        .arg("--xray")
        .arg(&xray_path)
        // The service renders on the GPU renderer; the CLI's `auto` would pick the CPU one on
        // a CPU adapter (same images, scores summed in another order).
        .args([
            "--pixels",
            "64",
            "--field",
            "200",
            "--init",
            "0,0,0,0,0,0",
            "--device",
            "gpu",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let cli: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let cli_pose: Vec<f64> = cli["pose"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    println!("service {served:?}\ncli     {cli_pose:?}");
    assert_eq!(
        served, cli_pose,
        "the service and the CLI answer the same pose"
    );
    assert_eq!(j["drrs"], cli["drrs"]);
    // Raw float32 pixels are the same request.
    let raw = post(
        &a,
        &url,
        &body(&b64(bytemuck::cast_slice(&xray)), "")
            .replace(r#""xray":"#, r#""xray_encoding":"f32","xray":"#),
    );
    assert_eq!(raw.status, 200, "{}", String::from_utf8_lossy(&raw.body));
    assert_eq!(raw.json()["pose"], j["pose"]);

    let mut nan = xray.clone();
    nan[10] = f32::NAN;
    let small = lfdrr::output::npy_bytes(&xray[..32 * 32], &[32, 32]);
    let cases: Vec<(String, u16, &str)> = vec![
        (r#"{"views":[]}"#.into(), 422, "one or two views"),
        (
            body(&b64(&npy), "").replace("thorax", "lung"),
            404,
            "unknown field `lung`",
        ),
        (body("%%%", ""), 400, "not base64"),
        (
            body(&b64(&small), ""),
            422,
            "the image is 32x32 pixels, its detector 64x64",
        ),
        (
            body(&b64(&lfdrr::output::npy_bytes(&nan, &[64, 64])), ""),
            422,
            "pixel (row 0, col 10) is NaN",
        ),
        (
            body(&b64(&npy), r#","max_iters":1000000"#),
            422,
            "max_iters",
        ),
        (
            body(&b64(&npy), r#","similarity":"mi""#),
            422,
            "expected ncc or gc",
        ),
        (
            body(&b64(&npy), r#","levels":[3]"#),
            422,
            "cannot be downsampled by 3",
        ),
        (
            body(&b64(&npy), r#","xray_quantity":"intensity""#),
            422,
            "an intensity image must be > 0",
        ),
        (
            body(&b64(&npy), r#","levels":[2,2,1]"#),
            422,
            "invalid parameter `levels`: [2, 2, 1]: at most 6 factors, strictly decreasing",
        ),
        (
            body(&b64(&npy), r#","levels":[64,32,16,8,4,2,1]"#),
            422,
            "invalid parameter `levels`",
        ),
        (
            body(&b64(&npy), r#","tolerance":1e-300"#),
            422,
            "invalid parameter `tolerance`: 1e-300: must lie between 1e-12 and 0.1",
        ),
        (
            body(&b64(&npy), r#","max_drrs":1000000"#),
            422,
            "invalid parameter `max_drrs`: 1000000 DRRs exceeds the limit of 20000",
        ),
    ];
    for (b, status, needle) in cases {
        let r = post(&a, &url, &b);
        assert_eq!(
            r.status,
            status,
            "{needle}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let e = r.error();
        assert!(e.contains(needle), "wanted `{needle}` in {e}");
    }
    // A start outside the field's space (tx 25 mm) is moved onto it, as the candidate poses
    // are clamped, and the answer says where it started.
    let r = post(
        &a,
        &url,
        &body(&b64(&npy), "").replace(init, "[0,0,0,25,0,0]"),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    let tx = j["start_clamped"][3].as_f64().expect("start_clamped");
    assert!(tx > 0.0 && tx < 25.0, "{j}");
}

/// A `/v1/register` body of one view of the test field: [`xray_256_b64`] on a 256² detector,
/// then `settings` (JSON members).
fn register_256(settings: &str) -> String {
    format!(
        r#"{{"views":[{{"field":"thorax","xray":"{}","detector":{{"pixels":[256,256],"field_mm":[200,200]}}}}],{settings}}}"#,
        xray_256_b64()
    )
}

/// A 256² X-ray of the test field's CT at a small offset, base64 of its NPY.
fn xray_256_b64() -> String {
    use base64::Engine;
    let (_, vol) = field();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(256, 256, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let truth = Pose::new([1.0, -0.5, 0.5], [2.0, -1.5, 1.0]);
    let xray = lfdrr::render::exact::ExactRenderer::new(vol).render(&geo.ray_fan(&truth));
    let npy = lfdrr::output::npy_bytes(&xray, &[256, 256]);
    base64::engine::general_purpose::STANDARD.encode(npy)
}

#[test]
fn a_registration_past_its_deadline_is_cancelled_and_frees_the_worker() {
    let ctx = gpu();
    let config = ServiceConfig {
        request_timeout: Duration::from_secs(1),
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let a = agent();
    // Full resolution only, the tightest tolerance and the most iterations: a minute or more
    // of the only worker, were it not stopped.
    let body =
        register_256(r#""levels":[1],"tolerance":1e-12,"max_iters":5000,"initial_step":[4,4]"#);
    let t = Instant::now();
    let r = post(&a, &srv.url("/v1/register"), &body);
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.error().contains("request timeout"), "{}", r.error());
    println!("register answered 503 after {:?}", t.elapsed());
    // The worker stops it at its next submission or evaluation, and is free.
    let free = wait_until_abandoned(&srv, "the registration");
    println!("the worker was free {free:?} after the 503");
    let d = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#),
    );
    assert_eq!(d.status, 200, "{}", String::from_utf8_lossy(&d.body));
}

#[test]
fn a_registration_longer_than_the_read_timeout_is_answered_with_its_budget_spent() {
    let ctx = gpu();
    let config = ServiceConfig {
        read_timeout: Duration::from_millis(500),
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let body = register_256(
        r#""levels":[1],"tolerance":1e-12,"max_iters":5000,"initial_step":[4,4],"max_drrs":150"#,
    );
    let t = Instant::now();
    let r = post(&agent(), &srv.url("/v1/register"), &body);
    println!("answered after {:?}", t.elapsed());
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    assert_eq!(j["budget_spent"], true, "{j}");
    assert_eq!(j["converged"], false);
    assert!(j["drrs"].as_u64().unwrap() <= 151, "{}", j["drrs"]);
    assert_eq!(j["method"], "lightfield");
    assert!(
        t.elapsed() > Duration::from_millis(500),
        "longer than the read timeout"
    );
}

#[test]
fn a_registration_leaves_no_buffers_held_but_a_render_keeps_its_own() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let pooled = || {
        let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
        metric(&m, "lfdrr_pooled_bytes")
    };
    let body = register_256(r#""levels":[2,1],"max_drrs":60"#);
    let r = post(&a, &srv.url("/v1/register"), &body);
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(
        pooled(),
        0.0,
        "the registration's 256² buffers are released"
    );
    let d = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#),
    );
    assert_eq!(d.status, 200);
    // A render's output and staging buffers (64² float32) stay for the next render.
    assert_eq!(pooled(), 2.0 * 64.0 * 64.0 * 4.0);
}

#[test]
fn a_registration_whose_client_closes_its_connection_stops() {
    use std::io::Write;
    let ctx = gpu();
    // A request timeout far away: only the client's leaving can stop it.
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let body =
        register_256(r#""levels":[1],"tolerance":1e-12,"max_iters":5000,"initial_step":[4,4]"#);
    let addr = srv.base.trim_start_matches("http://");
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "POST /v1/register HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    // Until the worker runs it, then the client goes.
    wait_until_worker_busy(&srv);
    drop(s);
    let free = wait_until_abandoned(&srv, "the registration of a client that left");
    println!("the worker was free {free:?} after the client left");
    let d = post(
        &agent(),
        &srv.url("/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#),
    );
    assert_eq!(d.status, 200, "{}", String::from_utf8_lossy(&d.body));
}

#[test]
fn renders_queued_behind_a_registration_are_served_between_its_evaluations() {
    use std::sync::atomic::AtomicBool;
    use std::sync::Arc;
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    // Some seconds of the worker on lavapipe: 400 DRRs of 256².
    let body = register_256(
        r#""levels":[1],"tolerance":1e-12,"max_iters":5000,"initial_step":[4,4],"max_drrs":400"#,
    );
    let done = Arc::new(AtomicBool::new(false));
    let reg = {
        let (url, done) = (srv.url("/v1/register"), done.clone());
        std::thread::spawn(move || {
            let r = post(&agent(), &url, &body);
            done.store(true, Ordering::SeqCst);
            r
        })
    };
    let t = Instant::now();
    wait_until_worker_busy(&srv);
    let a = agent();
    let mut waits = Vec::new();
    for i in 0..5 {
        let t = Instant::now();
        let pose = Pose::new([0.0, 0.0, i as f64 * 0.2], [0.0; 3]);
        let d = post(
            &a,
            &srv.url("/v1/drr"),
            &drr_body(&pose, r#","format":"f32""#),
        );
        assert_eq!(d.status, 200, "{}", String::from_utf8_lossy(&d.body));
        assert_eq!(d.f32s().len(), 64 * 64);
        waits.push(t.elapsed());
    }
    let reg_running = !done.load(Ordering::SeqCst);
    println!("renders answered in {waits:?} while the registration ran: {reg_running}");
    assert!(
        reg_running,
        "the renders were answered only after the registration ended"
    );
    let r = reg.join().unwrap();
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    assert!(j["drrs"].as_u64().unwrap() <= 401, "{j}");
    println!("registration: {} DRRs in {:?}", j["drrs"], t.elapsed());
}
