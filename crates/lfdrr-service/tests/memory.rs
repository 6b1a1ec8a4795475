//! Memory bounded by concurrency: a flood of maximal `/v1/register` bodies against `lfdrr serve`
//! with a stated in-flight body bound. Every request is answered (200, 413 or 503: none lost,
//! no other 5xx) and the server's peak resident memory stays within the bound the guide states
//! (docs/service.md: about three times `--max-in-flight-body` above its resident memory at
//! rest).

mod support;

use std::io::{BufRead, BufReader, Read, Write};

use support::*;

/// Resident and peak resident memory of process `pid`, bytes (`/proc/PID/status`).
#[cfg(target_os = "linux")]
fn rss_and_peak(pid: u32) -> (u64, u64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kib = |key: &str| -> u64 {
        let line = status.lines().find(|l| l.starts_with(key)).unwrap();
        line.split_whitespace()
            .nth(1)
            .unwrap()
            .parse::<u64>()
            .unwrap()
            * 1024
    };
    (kib("VmRSS:"), kib("VmHWM:"))
}

/// A `/v1/register` body of `total` bytes: one 1024² view (raw float32) with its mask, a
/// short budget, padded with JSON whitespace.
fn register_body(total: usize) -> String {
    use base64::Engine;
    let (_, vol) = field();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(1024, 1024, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let truth = Pose::new([0.5, 0.0, 0.0], [1.0, 0.0, 0.0]);
    let xray = lfdrr::render::exact::ExactRenderer::new(vol).render(&geo.ray_fan(&truth));
    let b64 =
        |px: &[f32]| base64::engine::general_purpose::STANDARD.encode(bytemuck::cast_slice(px));
    let mask = vec![1.0f32; xray.len()];
    let head = format!(
        r#"{{"views":[{{"field":"thorax","xray_encoding":"f32","xray":"{}","mask":"{}","detector":{{"pixels":[1024,1024],"field_mm":[200,200]}}}}],"levels":[1],"max_drrs":10,"initial_step":[1,1]"#,
        b64(&xray),
        b64(&mask)
    );
    let pad = total.saturating_sub(head.len() + 1);
    head + &" ".repeat(pad) + "}"
}

/// Sends `body` to `/v1/register` as a careful client does (`Expect: 100-continue`: the body
/// only once the service asks for it) and returns the final status.
fn send(addr: &str, body: &str) -> u16 {
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(600))).unwrap();
    write!(
        s,
        "POST /v1/register HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nExpect: 100-continue\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let status = |r: &mut BufReader<std::net::TcpStream>| -> u16 {
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        let code = line.split(' ').nth(1).and_then(|c| c.parse().ok());
        // The rest of the head.
        loop {
            let mut h = String::new();
            if r.read_line(&mut h).unwrap() == 0 || h == "\r\n" {
                break;
            }
        }
        code.unwrap_or_else(|| panic!("no status line: {line:?}"))
    };
    let first = status(&mut r);
    if first != 100 {
        return first;
    }
    s.write_all(body.as_bytes()).unwrap();
    let last = status(&mut r);
    let mut rest = Vec::new();
    let _ = r.read_to_end(&mut rest);
    last
}

#[cfg(target_os = "linux")]
#[test]
fn a_flood_of_maximal_register_bodies_stays_within_the_stated_memory() {
    let (path, _) = field();
    let bound: u64 = 128 << 20;
    let mut child = common::lfdrr()
        .arg("serve")
        .arg("--lf")
        .arg(format!("thorax={}", path.display()))
        .args(["--listen", "127.0.0.1:0", "--max-in-flight-body", "128MiB"])
        .env("RUST_LOG", "lfdrr=info,lfdrr_service=info")
        .env("NO_COLOR", "1")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let base = loop {
        let line = lines
            .next()
            .expect("serve exited before listening")
            .unwrap();
        if let Some(i) = line.find("http://") {
            let rest = &line[i + "http://".len()..];
            break rest[..rest.find(' ').unwrap_or(rest.len())].to_string();
        }
    };
    // The log goes on (a line per request): drain it.
    let log = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());
    let body = std::sync::Arc::new(register_body(60 << 20));
    let (at_rest, _) = rss_and_peak(child.id());
    let t = Instant::now();
    let senders: Vec<_> = (0..32)
        .map(|_| {
            let (addr, body) = (base.clone(), body.clone());
            std::thread::spawn(move || send(&addr, &body))
        })
        .collect();
    let statuses: Vec<u16> = senders.into_iter().map(|h| h.join().unwrap()).collect();
    let (_, peak) = rss_and_peak(child.id());
    let _ = child.kill();
    let _ = child.wait();
    let log = log.join().unwrap();
    let count = |c: u16| statuses.iter().filter(|&&s| s == c).count();
    println!(
        "32 bodies of 60 MiB in {:.1} s: {} answered 200, {} 503, {} 413; resident {} MiB at rest, \
         peak {} MiB (+{} MiB; the stated bound is 3 x {} MiB)",
        t.elapsed().as_secs_f64(),
        count(200),
        count(503),
        count(413),
        at_rest >> 20,
        peak >> 20,
        (peak - at_rest) >> 20,
        bound >> 20
    );
    assert!(
        statuses.iter().all(|s| [200, 413, 503].contains(s)),
        "{statuses:?}"
    );
    assert!(count(200) >= 1 && count(503) >= 1, "{statuses:?}");
    assert!(
        peak - at_rest < 3 * bound,
        "peak {} MiB over {} MiB at rest",
        peak >> 20,
        at_rest >> 20
    );
    let logged = log
        .iter()
        .filter(|l| l.contains("POST /v1/register"))
        .count();
    assert_eq!(logged, 32, "one log line per request:\n{}", log.join("\n"));
}
