//! The service's life: a full queue (503), graceful shutdown and its drain timeout, the
//! request timeout, start-up refusals, a lost or stalled device, `lfdrr serve` exiting 0 on
//! SIGTERM.

mod support;

use support::*;

#[test]
fn a_full_queue_answers_503_with_retry_after() {
    let ctx = gpu();
    let config = ServiceConfig {
        queue_capacity: 1,
        expose_paths: true,
        ..Default::default()
    };
    let srv = Server::start(&ctx, false, config);
    let (path, _) = field();
    let fj = get(&agent(), &srv.url("/v1/fields")).json();
    assert_eq!(
        fj["fields"][0]["path"].as_str(),
        Some(path.display().to_string().as_str()),
        "--expose-paths shows them"
    );
    let session = gpu_session(&ctx, path, None);
    let geo = geo_64();
    let pose = Pose::new([1.0, 0.0, -1.0], [3.0, 2.0, 1.0]);
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &[pose],
        false,
        Quantity::LineIntegral,
        0.02,
    );
    // Keep the worker busy with a large batch of 512x512 DRRs, then burst.
    let big: Vec<String> = random_poses(64, 5).iter().map(pose_json).collect();
    let big_body = format!(
        r#"{{"field":"thorax","poses":[{}],"format":"f32"}}"#,
        big.join(",")
    );
    // A fast device may finish the batch before the burst lands: try a few rounds.
    let (mut ok, mut busy, mut rounds) = (0, 0, 0);
    while busy == 0 && rounds < 5 {
        rounds += 1;
        let replies = std::thread::scope(|s| {
            let big_reply = s.spawn(|| post(&agent(), &srv.url("/v1/drr/batch"), &big_body));
            wait_until_worker_busy(&srv);
            let burst: Vec<_> = (0..8)
                .map(|_| {
                    s.spawn(|| {
                        post(
                            &agent(),
                            &srv.url("/v1/drr"),
                            &drr_body(&pose, r#","format":"f32""#),
                        )
                    })
                })
                .collect();
            let mut out: Vec<Reply> = burst.into_iter().map(|h| h.join().unwrap()).collect();
            let b = big_reply.join().unwrap();
            assert_eq!(b.status, 200);
            assert_eq!(b.body.len(), 64 * 512 * 512 * 4);
            // After the burst the service answers again.
            let after = post(
                &agent(),
                &srv.url("/v1/drr"),
                &drr_body(&pose, r#","format":"f32""#),
            );
            assert_eq!(after.status, 200, "the service recovers after the burst");
            out.push(after);
            out
        });
        for r in &replies {
            match r.status {
                200 => {
                    assert!(same_bits(&r.f32s(), &want));
                    ok += 1;
                }
                503 => {
                    assert_eq!(r.header("retry-after"), "1");
                    assert!(r.error().contains("the GPU queue is full"), "{}", r.error());
                    busy += 1;
                }
                s => panic!("status {s}: {}", String::from_utf8_lossy(&r.body)),
            }
        }
    }
    eprintln!("{rounds} burst(s) of 8 on a queue of 1: {ok} answered (incl. one after each), {busy} refused with 503");
    assert!(
        busy >= 1,
        "no 503 from a queue of one under {rounds} bursts of 8"
    );
    assert!(
        ok >= 2 * rounds,
        "the queued request and the one after each burst must be answered"
    );
    srv.stop().unwrap();
}

#[test]
fn shutdown_finishes_in_flight_requests() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let (path, _) = field();
    let session = gpu_session(&ctx, path, None);
    let poses = random_poses(16, 99);
    let mut geo = geo_64();
    geo.detector = Detector::from_field(256, 256, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &poses,
        false,
        Quantity::LineIntegral,
        0.02,
    );
    let list: Vec<String> = poses.iter().map(pose_json).collect();
    let body = format!(
        r#"{{"field":"thorax","poses":[{}],"format":"f32","detector":{{"pixels":[256,256],"field_mm":[200,200]}}}}"#,
        list.join(",")
    );
    let url = srv.url("/v1/drr/batch");
    let mut srv = srv;
    let replies = std::thread::scope(|s| {
        let clients: Vec<_> = (0..4)
            .map(|_| s.spawn(|| post(&agent(), &url, &body)))
            .collect();
        let t = Instant::now();
        while srv.state.metrics.in_flight.load(Ordering::SeqCst) < 4 {
            assert!(
                t.elapsed() < Duration::from_secs(60),
                "clients never arrived"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        srv.begin_stop();
        clients
            .into_iter()
            .map(|h| h.join().unwrap())
            .collect::<Vec<_>>()
    });
    for r in &replies {
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert!(
            same_bits(&r.f32s(), &want),
            "an in-flight request was answered wrongly"
        );
    }
    let state = srv.state.clone();
    srv.stop()
        .expect("serve returns Ok after a graceful shutdown");
    assert_eq!(state.metrics.queue_depth.load(Ordering::SeqCst), 0);
    assert_eq!(state.metrics.request_count("/v1/drr/batch", 200), 4);
    // The worker is gone: a job now is refused, not lost.
    let (tx, _rx) = tokio::sync::oneshot::channel();
    let e = state
        .worker()
        .submit(lfdrr_service::worker::Job {
            field: 0,
            geo,
            poses: vec![Pose::IDENTITY],
            fallback: Fallback::Refuse,
            beam: None,
            reply: tx,
        })
        .expect_err("the queue is closed");
    assert_eq!(e.status.as_u16(), 503);
    assert!(e.message.contains("shutting down"), "{}", e.message);
}

#[test]
fn startup_refuses_bad_fields_with_a_clear_message() {
    let ctx = gpu();
    let (path, _) = field();
    let wrong_ct = common::constant_volume([8, 8, 8], [2.0; 3], 0.0);
    let e = load_field(&ctx, "thorax", path, Some(&wrong_ct)).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("field `thorax`") && msg.contains("re-bake the field for this CT"),
        "{msg}"
    );
    let e = load_field(&ctx, "nope", Path::new("/nonexistent/nope.zarr"), None).unwrap_err();
    assert!(matches!(e, ServiceError::Field { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent/nope.zarr"), "{e}");
    let e = load_field(&ctx, "bad name!", path, None).unwrap_err();
    assert!(matches!(e, ServiceError::Name(..)), "{e}");
    let a = load_field(&ctx, "x", path, None).unwrap();
    let b = load_field(&ctx, "x", path, None).unwrap();
    let e = ServiceState::start(
        ctx.device.clone(),
        ctx.queue.clone(),
        String::new(),
        vec![a, b],
        ServiceConfig::default(),
    )
    .err()
    .expect("duplicate names are refused");
    assert!(e.to_string().contains("given twice"), "{e}");
    assert_eq!(
        service::name_from_path(Path::new("/data/chest.zarr")),
        "chest"
    );
}

#[cfg(unix)]
type LogLines = std::io::Lines<std::io::BufReader<std::process::ChildStderr>>;

/// `lfdrr serve --lf lung=FIELD --listen 127.0.0.1:0 ARGS` with `env`: the child, its base URL,
/// its log so far and the rest of its log.
fn spawn_serve(
    args: &[&str],
    env: &[(&str, &str)],
) -> (std::process::Child, String, String, LogLines) {
    use std::io::{BufRead, BufReader};
    let (path, _) = field();
    let mut child = common::lfdrr()
        .arg("serve")
        .arg("--lf")
        .arg(format!("lung={}", path.display()))
        .args(["--listen", "127.0.0.1:0"])
        .args(args)
        .env("RUST_LOG", "lfdrr=info,lfdrr_service=info")
        .env("NO_COLOR", "1")
        .envs(env.iter().copied())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut log = String::new();
    let base = loop {
        let line = lines
            .next()
            .expect("serve exited before listening")
            .unwrap();
        log += &line;
        log.push('\n');
        if let Some(i) = line.find("http://") {
            let rest = &line[i..];
            break rest[..rest.find(' ').unwrap_or(rest.len())].to_string();
        }
    };
    (child, base, log, lines)
}

#[test]
fn lfdrr_serve_answers_and_exits_0_on_sigterm() {
    let (mut child, base, log, lines) = spawn_serve(&[], &[]);
    assert!(log.contains("field `lung`"), "{log}");
    // `--device auto`: the renderer the adapter calls for, named in the log.
    let want = if gpu().info.device_type == wgpu::DeviceType::Cpu {
        "CPU renderer"
    } else {
        "GPU renderer"
    };
    assert!(log.contains(want), "{want}: {log}");
    eprint!(
        "{}",
        log.lines()
            .filter(|l| l.contains("adapter"))
            .map(|l| format!("lfdrr serve {l}\n"))
            .collect::<String>()
    );
    let a = agent();
    let r = post(
        &a,
        &format!("{base}/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#).replace("thorax", "lung"),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.body.len(), 64 * 64 * 4);
    let kill = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    // Drain the log so the child never blocks on a full pipe.
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = child.wait().unwrap();
    assert!(
        status.success(),
        "exit {status:?}; log:\n{log}{}",
        rest.join("\n")
    );
    assert!(
        rest.iter().any(|l| l.contains("SIGTERM")),
        "{}",
        rest.join("\n")
    );
}

#[test]
fn a_lost_device_makes_healthz_unhealthy_and_renders_answer_503() {
    // Its own device: destroying it must not disturb the other tests.
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let r = get(&a, &srv.url("/healthz"));
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["status"], "ok");
    assert_eq!(r.json()["worker_running"], true);
    let drr = srv.url("/v1/drr");
    let ok = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));

    // What a driver reset looks like to wgpu: the device is lost; its callback fires on a poll.
    ctx.device.destroy();
    let _ = ctx.device.poll(wgpu::PollType::Poll);
    let h = healthz_until(&srv, 503);
    assert_eq!(h.status, 503, "{}", String::from_utf8_lossy(&h.body));
    let j = h.json();
    assert_eq!(j["status"], "unhealthy", "{j}");
    assert_eq!(j["device_lost"], true, "{j}");
    assert!(
        j["problems"][0]
            .as_str()
            .unwrap()
            .contains("device was lost"),
        "{j}"
    );

    // A render is refused at once, naming the cause; nothing touches the lost device.
    let r = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["cause"], "device-lost", "{}", r.json());
    assert!(r.error().contains("device was lost"), "{}", r.error());
    assert!(r.headers.contains_key("retry-after"));

    let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_device_lost"), 1.0);
    assert_eq!(metric(&m, "lfdrr_healthy"), 0.0);
    assert!(metric(&m, "lfdrr_gpu_failures_total{cause=\"device_lost\"}") >= 1.0);
    assert_eq!(srv.state.metrics.request_count("/v1/drr", 503), 1);
}

#[test]
fn healthz_reports_a_stopped_worker_and_host_copies_are_counted() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let drr = srv.url("/v1/drr");
    // Host copies: the readback, plus one for an encoding (f32 bodies are the images' memory).
    let f32s = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(f32s.status, 200);
    assert_eq!(f32s.header("x-host-copies"), "1");
    let npy = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"npy""#));
    assert_eq!(npy.status, 200);
    assert_eq!(npy.header("x-host-copies"), "2");
    let px_bytes = (PX * PX * 4) as u64;
    assert_eq!(srv.state.metrics.host_copies(), (3, 3 * px_bytes));
    let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_host_copies_total"), 3.0);
    assert_eq!(metric(&m, "lfdrr_worker_running"), 1.0);

    // The worker stops (as at the end of a shutdown, or when its thread ends): unhealthy.
    srv.state.shutdown_worker();
    let h = get(&a, &srv.url("/healthz"));
    assert_eq!(h.status, 503, "{}", String::from_utf8_lossy(&h.body));
    let j = h.json();
    assert_eq!(j["status"], "unhealthy", "{j}");
    assert_eq!(j["worker_running"], false, "{j}");
    assert!(
        j["problems"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p.as_str().unwrap().contains("GPU worker has stopped")),
        "{j}"
    );
    let r = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_worker_running"), 0.0);
    assert_eq!(metric(&m, "lfdrr_healthy"), 0.0);
}

#[test]
fn a_batch_past_its_deadline_is_abandoned_between_submissions() {
    let ctx = gpu();
    // One pose per submission, and a batch of many large poses: seconds of GPU work.
    let config = ServiceConfig {
        request_timeout: Duration::from_secs(1),
        max_submission_poses: 1,
        limits: Limits {
            max_batch: 2000,
            max_batch_pixels: 2000 * 256 * 256,
            ..Limits::default()
        },
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let a = agent();
    let n = 2000;
    let poses = vec![pose_json(&Pose::IDENTITY); n].join(",");
    let body = format!(
        r#"{{"field":"thorax","poses":[{poses}],"detector":{{"pixels":[256,256],"field_mm":[200,200]}},"format":"f32"}}"#
    );
    let t = Instant::now();
    let r = post(&a, &srv.url("/v1/drr/batch"), &body);
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    println!("the batch answered 503 after {:?}", t.elapsed());
    // The worker stops it at its next submission or evaluation, and is free.
    let free = wait_until_abandoned(&srv, "the batch");
    println!("the worker was free {free:?} after the 503");
    let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    let rendered = metric(&m, "lfdrr_gpu_poses_total");
    println!("{rendered} of the batch's {n} poses rendered");
    assert_eq!(metric(&m, "lfdrr_jobs_abandoned_total"), 1.0);
    assert!(
        rendered < n as f64,
        "the whole batch was rendered for nobody"
    );
    let d = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#),
    );
    assert_eq!(d.status, 200, "{}", String::from_utf8_lossy(&d.body));
}

#[test]
fn a_request_past_the_request_timeout_is_answered_503() {
    use std::io::Read;
    let ctx = gpu();
    let config = ServiceConfig {
        request_timeout: Duration::from_secs(1),
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let t = Instant::now();
    let mut s = stuck_request(&srv);
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut buf = vec![0u8; 4096];
    let n = s.read(&mut buf).expect("an answer, not a hang");
    let text = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(text.starts_with("HTTP/1.1 503"), "{text}");
    assert!(text.contains("request-timeout"), "{text}");
    assert!(text.contains("request timeout of 1.0 s"), "{text}");
    assert!(t.elapsed() < Duration::from_secs(15), "{:?}", t.elapsed());
    assert_eq!(srv.state.metrics.request_count("/v1/drr", 503), 1);
    let m = String::from_utf8(get(&agent(), &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_request_timeouts_total"), 1.0);
}

#[test]
fn the_drain_timeout_bounds_a_shutdown_that_a_stuck_request_holds() {
    let ctx = gpu();
    let config = ServiceConfig {
        drain_timeout: Duration::from_secs(1),
        ..ServiceConfig::default()
    };
    let mut srv = Server::start(&ctx, false, config);
    let _held = stuck_request(&srv);
    let t = Instant::now();
    while srv.state.metrics.in_flight.load(Ordering::SeqCst) < 1 {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the request never arrived"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let state = srv.state.clone();
    let done = srv.done.take().unwrap();
    let t = Instant::now();
    srv.begin_stop();
    // Without a deadline the graceful shutdown waits for the stuck client for ever (until the
    // 300-s request timeout).
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(done.join().unwrap()));
    let served = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("serve returned within the drain timeout");
    served.expect("serve returns Ok after the drain deadline");
    let took = t.elapsed();
    assert!(took >= Duration::from_millis(900), "{took:?}");
    assert!(took < Duration::from_secs(10), "{took:?}");
    let h = state.health_report();
    assert!(h.draining && !h.healthy(), "{h:?}");
}

#[test]
fn a_gpu_wait_past_its_timeout_is_a_500_naming_it_and_healthz_says_stalled() {
    // A GPU timeout of 1 us: every readback times out, as on a hung device.
    // The GPU renderer (readbacks to time out, whatever the adapter).
    let (mut child, base, log, lines) =
        spawn_serve(&["--device", "gpu"], &[("LFDRR_GPU_TIMEOUT_S", "0.000001")]);
    let a = agent();
    let r = post(
        &a,
        &format!("{base}/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#).replace("thorax", "lung"),
    );
    assert_eq!(r.status, 500, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    assert_eq!(j["cause"], "gpu-timeout", "{j}");
    // The body carries no internal text: the log has it under the request id.
    let id = j["request_id"].as_str().unwrap().to_string();
    assert!(!r.error().contains("LFDRR_GPU_TIMEOUT_S"), "{j}");
    let h = get(&a, &format!("{base}/healthz"));
    assert_eq!(h.status, 503, "{}", String::from_utf8_lossy(&h.body));
    assert!(
        h.json()["problems"][0]
            .as_str()
            .unwrap()
            .contains("timed out"),
        "{}",
        h.json()
    );
    let m = String::from_utf8(get(&a, &format!("{base}/metrics")).body).unwrap();
    assert_eq!(
        metric(&m, "lfdrr_gpu_failures_total{cause=\"timeout\"}"),
        1.0
    );
    assert_eq!(metric(&m, "lfdrr_gpu_stalled"), 1.0);
    let kill = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = child.wait().unwrap();
    let log = format!("{log}{}", rest.join("\n"));
    assert!(status.success(), "exit {status:?}; log:\n{log}");
    assert!(
        log.lines()
            .any(|l| l.contains(&id) && l.contains("timed out")),
        "the log names the cause under {id}:\n{log}"
    );
}

#[test]
fn a_connection_that_sends_nothing_is_closed_after_the_read_timeout() {
    use std::io::{Read, Write};
    let ctx = gpu();
    let config = ServiceConfig {
        read_timeout: Duration::from_secs(1),
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let addr = srv.base.trim_start_matches("http://").to_string();
    let eof_within = |s: &mut std::net::TcpStream| {
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        let t = Instant::now();
        let mut buf = [0u8; 64];
        let n = s.read(&mut buf).unwrap_or(0);
        (n, t.elapsed())
    };
    // A connection that never sends a byte.
    let mut idle = std::net::TcpStream::connect(&addr).unwrap();
    let (n, waited) = eof_within(&mut idle);
    assert_eq!(n, 0, "the service closed it");
    assert!(waited < Duration::from_secs(5), "closed after {waited:?}");
    // A kept-alive connection after its response: the timer starts again once it is sent.
    let mut kept = std::net::TcpStream::connect(&addr).unwrap();
    let req = "GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n";
    kept.write_all(req.as_bytes()).unwrap();
    kept.set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    let t = Instant::now();
    loop {
        let n = kept.read(&mut buf).unwrap_or(0);
        got.extend_from_slice(&buf[..n]);
        if n == 0 {
            break;
        }
    }
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        t.elapsed() < Duration::from_secs(5),
        "closed after {:?}",
        t.elapsed()
    );
}

#[test]
fn a_client_that_takes_nothing_of_its_response_is_dropped_after_the_write_timeout() {
    use std::io::{Read, Write};
    let ctx = gpu();
    let config = ServiceConfig {
        write_timeout: Duration::from_secs(1),
        limits: Limits {
            max_batch_pixels: 64 * 512 * 512,
            ..Limits::default()
        },
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let addr = srv.base.trim_start_matches("http://").to_string();
    // 64 MiB of float32: far more than the sockets' buffers hold.
    let poses = vec![pose_json(&Pose::IDENTITY); 64].join(",");
    let body = format!(
        r#"{{"field":"thorax","poses":[{poses}],"detector":{{"pixels":[512,512],"field_mm":[200,200]}},"format":"f32"}}"#
    );
    let mut s = std::net::TcpStream::connect(&addr).unwrap();
    write!(
        s,
        "POST /v1/drr/batch HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    // The slow reader: nothing until the response has begun to arrive (however long the
    // render takes on a loaded machine), nothing for three write timeouts more, then everything
    // as fast as it comes. `peek` takes nothing out of the socket's buffer.
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    s.peek(&mut [0u8; 1])
        .expect("the response begins within 120 s");
    std::thread::sleep(Duration::from_secs(3));
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut got = Vec::new();
    let _ = s.read_to_end(&mut got);
    let head = String::from_utf8_lossy(&got[..got.len().min(400)]).to_string();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let full = 64 * 512 * 512 * 4;
    println!("received {} of the response's {full} bytes", got.len());
    assert!(got.len() < full, "the whole response waited for its reader");
    // The service goes on serving.
    let ok = post(
        &agent(),
        &srv.url("/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#),
    );
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));
}
