//! The hostile mix: normal `/v1/drr` traffic beside clients that try to hold the service —
//! slow readers of large batches, maximal `/v1/register` bodies, and registrations that would run
//! for minutes, abandoned by their clients. Reports the normal traffic's latency and what each
//! hostile client got.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::Result;
use base64::Engine;

/// What one run of the mix measured.
pub struct Hostile {
    pub seconds: f64,
    /// Normal requests answered 200 with the reference's bits, their latencies (ms, sorted).
    pub normal_ms: Vec<f64>,
    pub normal_refused: usize,
    pub normal_wrong: usize,
    /// Slow readers: how many, and how many the service cut off before their response's end.
    pub slow_readers: usize,
    pub slow_cut: usize,
    /// Maximal register bodies sent, by final status.
    /// Per maximal register body: the final status, and whether the body was sent (a 503
    /// before it is the admission's; after it, the request timeout's).
    pub big_bodies: Vec<(u16, bool)>,
    /// Over-long registrations abandoned by their clients.
    pub long_registrations: usize,
    /// The service's peak resident memory over its memory at the start (in-process: this
    /// process), bytes.
    pub peak_rss_growth: u64,
}

/// `(resident, peak resident)` bytes of this process.
fn rss() -> (u64, u64) {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kib = |k: &str| {
        s.lines()
            .find(|l| l.starts_with(k))
            .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
            .unwrap_or(0)
            * 1024
    };
    (kib("VmRSS:"), kib("VmHWM:"))
}

/// Sends a raw HTTP/1.1 request head (and, once the service asks with `100 Continue`, `body`),
/// returning the final status and whether the body was sent; `None` when the connection failed.
fn send_with_continue(
    addr: &str,
    path: &str,
    body: &[u8],
    timeout: Duration,
) -> Option<(u16, bool)> {
    let mut s = TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(timeout)).ok()?;
    write!(
        s,
        "POST {path} HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nExpect: 100-continue\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .ok()?;
    let mut r = BufReader::new(s.try_clone().ok()?);
    let mut head = || -> Option<u16> {
        let mut line = String::new();
        r.read_line(&mut line).ok()?;
        let code = line.split(' ').nth(1)?.parse().ok();
        loop {
            let mut h = String::new();
            if r.read_line(&mut h).ok()? == 0 || h == "\r\n" {
                break;
            }
        }
        code
    };
    let first = head()?;
    if first != 100 {
        return Some((first, false));
    }
    s.write_all(body).ok()?;
    let last = head();
    let mut rest = Vec::new();
    let _ = r.read_to_end(&mut rest);
    last.map(|c| (c, true))
}

/// Requests `body` from `path` and reads the answer at one byte a second until `until`;
/// returns whether the service closed the connection before the answer's end.
fn slow_read(addr: &str, path: &str, body: &str, until: Instant) -> bool {
    let Ok(mut s) = TcpStream::connect(addr) else {
        return false;
    };
    let _ = write!(
        s,
        "POST {path} HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = s.set_read_timeout(Some(Duration::from_secs(2)));
    let mut byte = [0u8; 1];
    while Instant::now() < until {
        std::thread::sleep(Duration::from_secs(1));
        match s.read(&mut byte) {
            Ok(0) => return true,
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => return true,
        }
    }
    // Then fast: a connection the service cut ends before the whole answer arrives.
    let mut rest = Vec::new();
    let _ = s.set_read_timeout(Some(Duration::from_secs(30)));
    let _ = s.read_to_end(&mut rest);
    let text = String::from_utf8_lossy(&rest[..rest.len().min(2000)]).to_string();
    let length = text
        .lines()
        .find_map(|l| {
            l.to_ascii_lowercase()
                .strip_prefix("content-length: ")
                .map(str::to_string)
        })
        .and_then(|v| v.trim().parse::<usize>().ok());
    match (length, text.find("\r\n\r\n")) {
        (Some(n), Some(h)) => rest.len() < h + 4 + n,
        _ => true,
    }
}

/// The inputs of a run.
pub struct Mix<'a> {
    pub url: &'a str,
    pub field: &'a str,
    pub seconds: f64,
    pub normal_clients: usize,
    /// The normal request of pose `i` of the pool and the bits it must answer.
    pub single_body: &'a (dyn Fn(usize) -> String + Sync),
    pub reference: &'a [Vec<u8>],
    /// An X-ray of the field (a 512² DRR of it, float32).
    pub xray: &'a [u8],
}

/// Runs the mix for `seconds`.
pub fn run(m: &Mix) -> Result<Hostile> {
    let addr = m.url.trim_start_matches("http://").to_string();
    let b64 = base64::engine::general_purpose::STANDARD.encode(m.xray);
    let view = format!(
        r#"{{"field":"{}","xray_encoding":"f32","xray":"{b64}","detector":{{"pixels":[512,512],"field_mm":[200,200]}}}}"#,
        m.field
    );
    // 60 MiB of a valid body (padded with JSON whitespace), a short budget.
    let mut big = format!(r#"{{"views":[{view}],"levels":[2,1],"max_drrs":30"#);
    big.push_str(&" ".repeat((60 << 20) - big.len() - 1));
    big.push('}');
    let long = format!(
        r#"{{"views":[{view}],"levels":[1],"tolerance":1e-12,"max_iters":5000,"initial_step":[4,4]}}"#
    );
    let poses = ["[0,0,0,0,0,0]"; 8].join(",");
    let batch = format!(
        r#"{{"field":"{}","poses":[{poses}],"format":"f32","detector":{{"pixels":[512,512],"field_mm":[200,200]}}}}"#,
        m.field
    );
    let t0 = Instant::now();
    let until = t0 + Duration::from_secs_f64(m.seconds);
    let (rss0, _) = rss();
    let stop = AtomicBool::new(false);
    let normal_ms = Mutex::new(Vec::new());
    let (refused, wrong, cut, longs) = (
        AtomicUsize::new(0),
        AtomicUsize::new(0),
        AtomicUsize::new(0),
        AtomicUsize::new(0),
    );
    let big_statuses = Mutex::new(Vec::new());
    let n_px = 512 * 512 * 4;
    std::thread::scope(|s| {
        for c in 0..m.normal_clients {
            let (stop, normal_ms, refused, wrong) = (&stop, &normal_ms, &refused, &wrong);
            s.spawn(move || {
                let ag = super::agent();
                let mut k = c;
                while !stop.load(Ordering::SeqCst) {
                    let i = k % m.reference.len();
                    k += m.normal_clients;
                    let t = Instant::now();
                    match super::post(&ag, &format!("{}/v1/drr", m.url), &(m.single_body)(i)) {
                        Ok((200, b)) if b.len() == n_px && b == m.reference[i] => normal_ms
                            .lock()
                            .unwrap()
                            .push(t.elapsed().as_secs_f64() * 1e3),
                        Ok((503, _)) => {
                            refused.fetch_add(1, Ordering::SeqCst);
                        }
                        _ => {
                            wrong.fetch_add(1, Ordering::SeqCst);
                        }
                    }
                }
            });
        }
        for _ in 0..4 {
            let (addr, batch, cut) = (&addr, &batch, &cut);
            s.spawn(move || {
                if slow_read(addr, "/v1/drr/batch", batch, until) {
                    cut.fetch_add(1, Ordering::SeqCst);
                }
            });
        }
        for _ in 0..4 {
            let (addr, big, big_statuses, stop) = (&addr, &big, &big_statuses, &stop);
            s.spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    let st = send_with_continue(
                        addr,
                        "/v1/register",
                        big.as_bytes(),
                        Duration::from_secs(120),
                    );
                    big_statuses.lock().unwrap().push(st.unwrap_or((0, true)));
                    std::thread::sleep(Duration::from_millis(200));
                }
            });
        }
        for _ in 0..2 {
            let (addr, long, longs, stop) = (&addr, &long, &longs, &stop);
            s.spawn(move || {
                while !stop.load(Ordering::SeqCst) {
                    // The client gives up after 3 s: the service must stop the registration.
                    let _ = send_with_continue(
                        addr,
                        "/v1/register",
                        long.as_bytes(),
                        Duration::from_secs(3),
                    );
                    longs.fetch_add(1, Ordering::SeqCst);
                }
            });
        }
        while Instant::now() < until {
            std::thread::sleep(Duration::from_millis(100));
        }
        stop.store(true, Ordering::SeqCst);
    });
    let (_, peak) = rss();
    let mut normal_ms = normal_ms.into_inner().unwrap();
    normal_ms.sort_by(f64::total_cmp);
    Ok(Hostile {
        seconds: t0.elapsed().as_secs_f64(),
        normal_ms,
        normal_refused: refused.into_inner(),
        normal_wrong: wrong.into_inner(),
        slow_readers: 4,
        slow_cut: cut.into_inner(),
        big_bodies: big_statuses.into_inner().unwrap(),
        long_registrations: longs.into_inner(),
        peak_rss_growth: peak.saturating_sub(rss0),
    })
}
