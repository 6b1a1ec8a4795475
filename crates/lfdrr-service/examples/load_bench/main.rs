//! Load benchmark of the DRR service over loopback: throughput and latency p50/p99 of single
//! (`/v1/drr`) and batched (`/v1/drr/batch`) requests at 1, 4 and 16 concurrent clients, every
//! answer checked bit for bit against a reference rendered first, one pose at a time. Writes a
//! Markdown table (machine and adapter named).
//!
//! ```text
//! # in-process server on 127.0.0.1:0 (creates the GPU device):
//! cargo run --release -p lfdrr-service --example load_bench -- --field /tmp/chest32.zarr
//! # or against a running `lfdrr serve` (loopback):
//! cargo run --release -p lfdrr-service --example load_bench -- --url http://127.0.0.1:8765
//! ```
//!
//! Bounded: each scenario stops after `--requests` requests (`--batch-requests` for batches)
//! or `--seconds`, whichever comes first. Then the hostile mix ([`hostile`]) for
//! `--hostile-seconds`: 4 normal clients beside slow readers, maximal register bodies and
//! abandoned over-long registrations.

mod hostile;

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};

#[derive(Parser)]
struct Args {
    /// A running service (loopback).
    #[arg(long, conflicts_with = "field")]
    url: Option<String>,
    /// Or: serve this field in-process on 127.0.0.1:0 and benchmark it.
    #[arg(long)]
    field: Option<std::path::PathBuf>,
    /// Field name on a running service (default: the first).
    #[arg(long)]
    name: Option<String>,
    /// Detector pixels (square), covering 200x200 mm.
    #[arg(long, default_value_t = 512)]
    pixels: u32,
    /// Poses per batch request.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Most single requests per scenario.
    #[arg(long, default_value_t = 400)]
    requests: usize,
    /// Most batch requests per scenario.
    #[arg(long, default_value_t = 80)]
    batch_requests: usize,
    /// Most seconds per scenario.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Concurrent clients, comma-separated.
    #[arg(long, default_value = "1,4,16")]
    clients: String,
    /// Seconds of the hostile mix (0: none).
    #[arg(long, default_value_t = 30.0)]
    hostile_seconds: f64,
    /// In-process server: its write timeout, seconds (a slow reader is cut after it).
    #[arg(long, default_value_t = 10.0)]
    write_timeout: f64,
    /// In-process server: its request timeout, seconds (an abandoned registration stops by it
    /// at the latest).
    #[arg(long, default_value_t = 10.0)]
    request_timeout: f64,
    /// Markdown output.
    #[arg(long, default_value = "docs/results/service-bench.md")]
    out: std::path::PathBuf,
}

/// The 1, 5 and 15 minute load averages: a software adapter (llvmpipe) renders on the CPU
/// cores that the clients and any other job share, so the table says how busy they were.
fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(120)))
        .build()
        .into()
}

fn get_json(a: &ureq::Agent, url: &str) -> Result<serde_json::Value> {
    let bytes = a.get(url).call()?.body_mut().read_to_vec()?;
    Ok(serde_json::from_slice(&bytes)?)
}

fn get_text(a: &ureq::Agent, url: &str) -> Result<String> {
    Ok(a.get(url).call()?.body_mut().read_to_string()?)
}

/// `(status, body)` of a POST.
fn post(a: &ureq::Agent, url: &str, body: &str) -> Result<(u16, Vec<u8>)> {
    let mut r = a
        .post(url)
        .header("content-type", "application/json")
        .send(body)?;
    let b = r.body_mut().with_config().limit(1 << 30).read_to_vec()?;
    Ok((r.status().as_u16(), b))
}

/// The value of an unlabelled metric line `name v`.
fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or(0.0)
}

struct Row {
    mode: String,
    clients: usize,
    requests: usize,
    drrs: usize,
    wall_s: f64,
    p50_ms: f64,
    p99_ms: f64,
    refused: usize,
    wrong: usize,
    per_submission: f64,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

/// An in-process server: the runtime thread and its stop signal.
struct InProcess {
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl Drop for InProcess {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn start_in_process(path: &std::path::Path, a: &Args) -> Result<(String, InProcess)> {
    let ctx = lfdrr::gpu::GpuContext::new_headless()?;
    let name = lfdrr_service::name_from_path(path);
    let (dev, q) = (&ctx.device, &ctx.queue);
    let renderers = lfdrr::lightfield::render::Renderers::default();
    let gpu = lfdrr::lightfield::session::DeviceChoice::Gpu;
    let f = lfdrr_service::load_field_on(dev, q, &name, path, None, &renderers, gpu)?;
    let state = lfdrr_service::ServiceState::start(
        ctx.device.clone(),
        ctx.queue.clone(),
        ctx.adapter_line(),
        vec![f],
        lfdrr_service::ServiceConfig {
            write_timeout: Duration::from_secs_f64(a.write_timeout),
            request_timeout: Duration::from_secs_f64(a.request_timeout),
            ..lfdrr_service::ServiceConfig::default()
        },
    )?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .enable_all()
            .build()?;
        rt.block_on(async move {
            let l = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
            let _ = addr_tx.send(l.local_addr()?);
            lfdrr_service::serve(l, state, async {
                let _ = stop_rx.await;
            })
            .await
        })
    });
    let addr = addr_rx
        .recv_timeout(Duration::from_secs(60))
        .context("the in-process server did not start")?;
    Ok((
        format!("http://{addr}"),
        InProcess {
            stop: Some(stop_tx),
            thread: Some(thread),
        },
    ))
}

fn main() -> Result<()> {
    let a = Args::parse();
    let (url, _server) = match (&a.url, &a.field) {
        (Some(u), None) => (u.trim_end_matches('/').to_string(), None),
        (None, Some(f)) => {
            let (u, s) = start_in_process(f, &a)?;
            (u, Some(s))
        }
        _ => anyhow::bail!("give --url (a running service) or --field (serve it in-process)"),
    };
    let host = url.trim_start_matches("http://");
    anyhow::ensure!(
        host.starts_with("127.") || host.starts_with("localhost") || host.starts_with("[::1]"),
        "{url}: this benchmark only targets loopback"
    );
    let clients: Vec<usize> = a
        .clients
        .split(',')
        .map(|s| s.trim().parse())
        .collect::<Result<_, _>>()
        .context("--clients")?;
    let ag = agent();
    let health = get_json(&ag, &format!("{url}/healthz"))?;
    let fields = get_json(&ag, &format!("{url}/v1/fields"))?;
    let info = match &a.name {
        Some(n) => fields["fields"]
            .as_array()
            .and_then(|l| l.iter().find(|f| f["name"] == n.as_str()))
            .cloned()
            .with_context(|| format!("no field `{n}`"))?,
        None => fields["fields"][0].clone(),
    };
    let name = info["name"].as_str().context("field name")?.to_string();
    let space: ProjectionSpace = serde_json::from_value(info["space"].clone())?;
    let detector = serde_json::json!({"pixels": [a.pixels, a.pixels], "field_mm": [200.0, 200.0]});
    let n_px = (a.pixels * a.pixels) as usize;

    // Reference: each pose of the pool alone, sequentially.
    const POOL: usize = 32;
    let mut rng = SplitMix(0x10ad_be9c);
    let poses: Vec<[f64; 6]> = (0..POOL)
        .map(|_| {
            let p = space.sample_pose(&mut rng);
            let [rx, ry, rz] = p.rotation_deg;
            let [tx, ty, tz] = p.translation_mm;
            [rx, ry, rz, tx, ty, tz]
        })
        .collect();
    let single_body = |i: usize| {
        serde_json::json!({"field": name, "pose": poses[i], "format": "f32", "detector": detector})
            .to_string()
    };
    let reference: Vec<Vec<u8>> = (0..POOL)
        .map(|i| {
            let (s, b) = post(&ag, &format!("{url}/v1/drr"), &single_body(i))?;
            anyhow::ensure!(
                s == 200,
                "reference pose {i}: {s} {}",
                String::from_utf8_lossy(&b)
            );
            Ok(b)
        })
        .collect::<Result<_>>()?;
    eprintln!(
        "load bench: {url}, field `{name}`, {}x{} DRRs, adapter {}",
        a.pixels, a.pixels, health["adapter"]
    );

    let load_before = loadavg();
    let mut rows = Vec::new();
    for (mode, per_req) in [("single", 1usize), ("batch", a.batch)] {
        for &nc in &clients {
            let limit = if per_req == 1 {
                a.requests
            } else {
                a.batch_requests
            };
            let before = get_text(&ag, &format!("{url}/metrics"))?;
            let issued = AtomicUsize::new(0);
            let refused = AtomicUsize::new(0);
            let wrong = AtomicUsize::new(0);
            let stop = AtomicBool::new(false);
            let lat = Mutex::new(Vec::new());
            let t0 = Instant::now();
            let deadline = Duration::from_secs_f64(a.seconds);
            std::thread::scope(|s| {
                for _ in 0..nc {
                    s.spawn(|| {
                        let ag = agent();
                        loop {
                            let k = issued.fetch_add(1, Ordering::SeqCst);
                            if k >= limit || stop.load(Ordering::SeqCst) || t0.elapsed() > deadline {
                                stop.store(true, Ordering::SeqCst);
                                break;
                            }
                            let idx: Vec<usize> = (0..per_req).map(|j| (k * per_req + j) % POOL).collect();
                            let (path, body) = if per_req == 1 {
                                ("/v1/drr", single_body(idx[0]))
                            } else {
                                let ps: Vec<_> = idx.iter().map(|&i| poses[i]).collect();
                                (
                                    "/v1/drr/batch",
                                    serde_json::json!({"field": name, "poses": ps, "format": "f32", "detector": detector})
                                        .to_string(),
                                )
                            };
                            let t = Instant::now();
                            let res = post(&ag, &format!("{url}{path}"), &body);
                            let ms = t.elapsed().as_secs_f64() * 1e3;
                            match res {
                                Ok((200, b)) => {
                                    lat.lock().unwrap().push(ms);
                                    let ok = b.len() == per_req * n_px * 4
                                        && idx.iter().enumerate().all(|(j, &i)| {
                                            b[j * n_px * 4..(j + 1) * n_px * 4] == reference[i][..]
                                        });
                                    if !ok {
                                        wrong.fetch_add(1, Ordering::SeqCst);
                                    }
                                }
                                Ok((503, _)) => {
                                    refused.fetch_add(1, Ordering::SeqCst);
                                    std::thread::sleep(Duration::from_millis(5));
                                }
                                Ok((st, b)) => {
                                    eprintln!("status {st}: {}", String::from_utf8_lossy(&b));
                                    wrong.fetch_add(1, Ordering::SeqCst);
                                }
                                Err(e) => {
                                    eprintln!("request failed: {e}");
                                    wrong.fetch_add(1, Ordering::SeqCst);
                                }
                            }
                        }
                    });
                }
            });
            let wall_s = t0.elapsed().as_secs_f64();
            let after = get_text(&ag, &format!("{url}/metrics"))?;
            let subs = metric(&after, "lfdrr_gpu_submission_seconds_count")
                - metric(&before, "lfdrr_gpu_submission_seconds_count");
            let reqs = metric(&after, "lfdrr_gpu_requests_total")
                - metric(&before, "lfdrr_gpu_requests_total");
            let mut l = lat.into_inner().unwrap();
            l.sort_by(f64::total_cmp);
            let row = Row {
                mode: if per_req == 1 {
                    "single".into()
                } else {
                    format!("batch of {per_req}")
                },
                clients: nc,
                requests: l.len(),
                drrs: l.len() * per_req,
                wall_s,
                p50_ms: percentile(&l, 0.5),
                p99_ms: percentile(&l, 0.99),
                refused: refused.into_inner(),
                wrong: wrong.into_inner(),
                per_submission: if subs > 0.0 { reqs / subs } else { f64::NAN },
            };
            eprintln!(
                "{mode:>6} x{nc:<2}: {} req in {:.2} s, {:.1} DRR/s, p50 {:.1} ms, p99 {:.1} ms, {} x 503, {} wrong",
                row.requests,
                row.wall_s,
                row.drrs as f64 / row.wall_s,
                row.p50_ms,
                row.p99_ms,
                row.refused,
                row.wrong
            );
            rows.push(row);
        }
    }

    let mix = (a.hostile_seconds > 0.0)
        .then(|| -> Result<hostile::Hostile> {
            let xray_body = serde_json::json!({"field": name, "pose": [0.5, 0.0, 0.0, 1.0, 0.0, 0.0], "format": "f32",
                "detector": {"pixels": [512, 512], "field_mm": [200.0, 200.0]}});
            let (st, xray) = post(&ag, &format!("{url}/v1/drr"), &xray_body.to_string())?;
            anyhow::ensure!(st == 200, "the X-ray of the hostile mix: {st}");
            eprintln!("hostile mix for {} s", a.hostile_seconds);
            hostile::run(&hostile::Mix {
                url: &url,
                field: &name,
                seconds: a.hostile_seconds,
                normal_clients: 4,
                single_body: &single_body,
                reference: &reference,
                xray: &xray,
            })
        })
        .transpose()?;

    let mut md = String::new();
    md.push_str("# DRR service load benchmark\n\n");
    md.push_str(&format!(
        "`cargo run --release -p lfdrr-service --example load_bench` over loopback (HTTP/1.1, one connection per client, \
         keep-alive). Every 200 answer was compared bit for bit with the same pose rendered alone first.\n\n\
         - server: {}\n- machine: {}\n- adapter: {}\n- field: `{name}` ({}, {} samples {}, {:.1} MiB on the device)\n\
         - DRR: {}x{} float32 (`format: f32`), line integral, poses drawn from the field's space\n\
         - bounds: at most {} single / {} batch requests or {} s per row\n\
         - load average (1, 5, 15 min) before / after the run: {load_before} / {}\n\n",
        if a.field.is_some() {
            format!("in-process on {url}")
        } else {
            format!("`lfdrr serve` at {url}")
        },
        lfdrr::gpu::context::machine_line(),
        health["adapter"].as_str().unwrap_or("?"),
        info["parameterization"].as_str().unwrap_or("?"),
        info["samples"],
        info["sample_type"].as_str().unwrap_or("?"),
        info["bytes_on_device"].as_f64().unwrap_or(0.0) / 1048576.0,
        a.pixels,
        a.pixels,
        a.requests,
        a.batch_requests,
        a.seconds,
        loadavg()
    ));
    md.push_str(
        "| requests | clients | answered | DRRs | wall s | req/s | DRR/s | p50 ms | p99 ms | requests per GPU submission | 503 | wrong |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {} | {} | {} | {:.2} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {} | {} |\n",
            r.mode,
            r.clients,
            r.requests,
            r.drrs,
            r.wall_s,
            r.requests as f64 / r.wall_s,
            r.drrs as f64 / r.wall_s,
            r.p50_ms,
            r.p99_ms,
            r.per_submission,
            r.refused,
            r.wrong
        ));
    }
    md.push_str(
        "\nLatency is per HTTP request (a batch request's latency covers all its DRRs). \
         \"Requests per GPU submission\" is how many requests the worker merged into one render \
         (from `/metrics`).\n",
    );
    if let Some(h) = &mix {
        md.push_str(&hostile_section(h, &rows, &a));
    }
    if health["adapter"]
        .as_str()
        .is_some_and(|s| s.contains("Cpu"))
    {
        md.push_str(
            "\nThe adapter is a software one (it renders on the CPU cores the clients and any other \
             job share): throughput is bounded by those cores, so merging requests into one \
             submission cannot raise it here, and latency grows with the number of clients waiting \
             their turn. On a hardware adapter the same run measures the device.\n",
        );
    }
    lfdrr::output::write_atomic(&a.out, md.as_bytes())?;
    println!("{md}");
    eprintln!("wrote {}", a.out.display());
    let wrong: usize =
        rows.iter().map(|r| r.wrong).sum::<usize>() + mix.as_ref().map_or(0, |h| h.normal_wrong);
    anyhow::ensure!(wrong == 0, "{wrong} wrong answers");
    Ok(())
}

/// The hostile mix's table: the normal traffic beside the same clients alone (the `single` row
/// of 4 clients of this run), and what each hostile client got.
fn hostile_section(h: &hostile::Hostile, rows: &[Row], a: &Args) -> String {
    let alone = rows.iter().find(|r| r.mode == "single" && r.clients == 4);
    let count = |c: u16| h.big_bodies.iter().filter(|&&(s, _)| s == c).count();
    let busy = h.big_bodies.iter().filter(|&&s| s == (503, false)).count();
    let mut md = format!(
        "\n## Hostile mix\n\n{:.0} s of 4 normal `/v1/drr` clients (the poses above, every answer \
         checked bit for bit) beside 4 slow readers of a batch of 8 512² DRRs (one byte a second), \
         4 clients sending 60 MiB `/v1/register` bodies (a valid 512² view padded with JSON \
         whitespace, `max_drrs` 30) with `Expect: 100-continue`, and 2 clients sending \
         registrations that would run for minutes (full resolution, tolerance 1e-12, 5000 \
         iterations) and giving up after 3 s. In-process server: `--write-timeout {}`, \
         `--request-timeout {}`, the other limits at their defaults.\n\n\
         | normal traffic | answered | req/s | p50 ms | p99 ms | 503 | wrong |\n|---|---:|---:|---:|---:|---:|---:|\n",
        h.seconds, a.write_timeout, a.request_timeout
    );
    if let Some(r) = alone {
        md += &format!(
            "| alone (the row above) | {} | {:.1} | {:.1} | {:.1} | {} | {} |\n",
            r.requests,
            r.requests as f64 / r.wall_s,
            r.p50_ms,
            r.p99_ms,
            r.refused,
            r.wrong
        );
    }
    md += &format!(
        "| beside the hostile clients | {} | {:.1} | {:.1} | {:.1} | {} | {} |\n\n",
        h.normal_ms.len(),
        h.normal_ms.len() as f64 / h.seconds,
        percentile(&h.normal_ms, 0.5),
        percentile(&h.normal_ms, 0.99),
        h.normal_refused,
        h.normal_wrong
    );
    md += &format!(
        "- slow readers: {} of {} cut off by the service before their answer's end\n\
         - 60 MiB register bodies: {} sent, {} answered 200, {} 503 before the body was read (the \
         in-flight bounds), {} 503 after it (the request timeout, waiting their turn), {} 413, \
         {} other or no answer\n\
         - over-long registrations abandoned by their clients: {}\n\
         - peak resident memory of the bench process (server and clients) over its start: {} MiB\n\n\
         One GPU worker serves renders and registrations (the 60 MiB bodies are valid \
         registrations, run one at a time); a registration renders the requests queued behind \
         it between its evaluations, sharing the worker's time equally with them, so the normal \
         traffic waits a few evaluations, not a registration; an abandoned one stops within an \
         evaluation of its client's leaving. The stated memory \
         bound is 3 x `--max-in-flight-body` (768 MiB at the default) above the memory at rest, \
         plus the answers in flight.\n",
        h.slow_cut,
        h.slow_readers,
        h.big_bodies.len(),
        count(200),
        busy,
        count(503) - busy,
        count(413),
        h.big_bodies.len() - count(200) - count(503) - count(413),
        h.long_registrations,
        h.peak_rss_growth >> 20
    );
    md
}
