//! A registration-style client of `lfdrr serve`: render a target DRR at a hidden pose, then
//! search for that pose by coordinate descent on the normalized cross-correlation, one DRR per
//! step, 200 DRRs in all, and report the request latency p50/p99 and the pose found.
//!
//! ```text
//! lfdrr serve --lf chest.zarr &
//! cargo run --release -p lfdrr-service --example registration_loop -- --url http://127.0.0.1:8765 --field chest
//! ```
//!
//! Only loopback or the address you give is contacted; the loop is bounded (200 renders).

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;

#[derive(Parser)]
struct Args {
    /// The service.
    #[arg(long, default_value = "http://127.0.0.1:8765")]
    url: String,
    /// Field name (GET /v1/fields); default: the first loaded.
    #[arg(long)]
    field: Option<String>,
    /// DRRs to render in all (the target included).
    #[arg(long, default_value_t = 200)]
    renders: usize,
    /// Detector pixels (square).
    #[arg(long, default_value_t = 256)]
    pixels: u32,
    /// Hidden target pose rx,ry,rz,tx,ty,tz (deg, mm).
    #[arg(
        long,
        default_value = "2.3,-1.7,0.9,4.4,-3.1,5.6",
        allow_hyphen_values = true
    )]
    target: String,
}

struct Client {
    agent: ureq::Agent,
    url: String,
    field: String,
    pixels: u32,
    latencies_ms: Vec<f64>,
}

impl Client {
    /// One DRR (raw f32), or `None` when the service refuses the pose (outside the space).
    fn render(&mut self, pose: &[f64; 6]) -> Result<Option<Vec<f32>>> {
        let body = serde_json::json!({
            "field": self.field,
            "pose": pose,
            "format": "f32",
            "detector": {"pixels": [self.pixels, self.pixels], "field_mm": [200.0, 200.0]},
        });
        // A busy service answers 503 with Retry-After: wait and retry (a few times).
        for _ in 0..5 {
            let t = Instant::now();
            let mut resp = self
                .agent
                .post(format!("{}/v1/drr", self.url))
                .header("content-type", "application/json")
                .send(body.to_string())?;
            let bytes = resp.body_mut().with_config().limit(1 << 28).read_to_vec()?;
            let status = resp.status().as_u16();
            if status == 503 {
                let wait = resp
                    .headers()
                    .get("retry-after")
                    .and_then(|v| v.to_str().ok()?.parse().ok())
                    .unwrap_or(1);
                std::thread::sleep(Duration::from_secs(wait));
                continue;
            }
            self.latencies_ms.push(t.elapsed().as_secs_f64() * 1e3);
            return match status {
                200 => Ok(Some(bytemuck::pod_collect_to_vec(&bytes))),
                422 => Ok(None),
                s => anyhow::bail!("status {s}: {}", String::from_utf8_lossy(&bytes)),
            };
        }
        anyhow::bail!("the service stayed busy (503) through 5 tries")
    }
}

/// Normalized cross-correlation.
fn ncc(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len() as f64;
    let ma = a.iter().map(|v| *v as f64).sum::<f64>() / n;
    let mb = b.iter().map(|v| *v as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (x, y) = (*x as f64 - ma, *y as f64 - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    sab / (saa * sbb).sqrt().max(1e-30)
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

fn main() -> Result<()> {
    let a = Args::parse();
    let target: Vec<f64> = a
        .target
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .context("--target")?;
    anyhow::ensure!(target.len() == 6, "--target: six numbers");
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(60)))
        .build()
        .into();
    let fields: serde_json::Value = serde_json::from_slice(
        &agent
            .get(format!("{}/v1/fields", a.url))
            .call()
            .context("is `lfdrr serve` running?")?
            .body_mut()
            .read_to_vec()?,
    )?;
    let field = match a.field {
        Some(f) => f,
        None => fields["fields"][0]["name"]
            .as_str()
            .context("no field loaded")?
            .to_string(),
    };
    let mut c = Client {
        agent,
        url: a.url.clone(),
        field,
        pixels: a.pixels,
        latencies_ms: Vec::new(),
    };
    let t_all = Instant::now();
    let goal = c
        .render(&[
            target[0], target[1], target[2], target[3], target[4], target[5],
        ])?
        .context("the target pose is outside the field's space")?;
    // Coordinate descent from the identity: try +-step on each parameter, keep improvements,
    // halve the steps when a sweep finds none. Steps: degrees for rotations, mm for translations.
    let mut pose = [0.0f64; 6];
    let mut best = ncc(&c.render(&pose)?.context("identity refused")?, &goal);
    let mut step = [2.0, 2.0, 2.0, 4.0, 4.0, 4.0];
    'search: while c.latencies_ms.len() < a.renders {
        let mut improved = false;
        for k in 0..6 {
            for dir in [1.0, -1.0] {
                if c.latencies_ms.len() >= a.renders {
                    break 'search;
                }
                let mut p = pose;
                p[k] += dir * step[k];
                if let Some(img) = c.render(&p)? {
                    let s = ncc(&img, &goal);
                    if s > best {
                        (best, pose, improved) = (s, p, true);
                        break;
                    }
                }
            }
        }
        if !improved {
            step.iter_mut().for_each(|s| *s *= 0.5);
        }
    }
    let wall = t_all.elapsed().as_secs_f64();
    let mut l = c.latencies_ms.clone();
    l.sort_by(f64::total_cmp);
    println!(
        "{} DRRs ({}x{}) of `{}` in {:.2} s: latency p50 {:.2} ms, p99 {:.2} ms, {:.1} DRR/s",
        l.len(),
        a.pixels,
        a.pixels,
        c.field,
        wall,
        percentile(&l, 0.50),
        percentile(&l, 0.99),
        l.len() as f64 / wall
    );
    println!(
        "target {:?}\nfound  {:?} (NCC {:.6})",
        target,
        pose.map(|v| (v * 1000.0).round() / 1000.0),
        best
    );
    Ok(())
}
