//! The service's own counters, written out by hand in the Prometheus text exposition format
//! (version 0.0.4): request counts by endpoint and status, request latency histograms, GPU
//! submission time, GPU failures by cause, request timeouts, host copies of image data, and the
//! queue / in-flight / health gauges. No metrics crate: a few mutexes suffice
//! at the request rates one GPU serves.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Mutex;

/// Upper bounds (seconds) of the latency histogram buckets (`+Inf` is implied).
pub const LATENCY_BUCKETS_S: [f64; 14] = [
    0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0,
];

/// The endpoints that get their own label; anything else is counted as `other`, so that
/// scanning random paths cannot grow the label set.
pub const ENDPOINTS: [&str; 7] = [
    "/v1/drr",
    "/v1/drr/batch",
    "/v1/register",
    "/v1/fields",
    "/healthz",
    "/metrics",
    "/openapi.json",
];

/// The label for a request path.
pub fn endpoint_label(path: &str) -> &'static str {
    ENDPOINTS
        .iter()
        .find(|e| **e == path)
        .copied()
        .unwrap_or("other")
}

#[derive(Clone, Debug, Default)]
struct Histogram {
    /// Cumulative-at-write-time is computed on output; these are per-bucket counts.
    buckets: [u64; LATENCY_BUCKETS_S.len()],
    sum: f64,
    count: u64,
}

impl Histogram {
    fn observe(&mut self, v: f64) {
        if let Some(i) = LATENCY_BUCKETS_S.iter().position(|b| v <= *b) {
            self.buckets[i] += 1;
        }
        self.sum += v;
        self.count += 1;
    }
}

/// Everything `/metrics` reports.
#[derive(Debug, Default)]
pub struct Metrics {
    requests: Mutex<BTreeMap<(&'static str, u16), u64>>,
    latency: Mutex<BTreeMap<&'static str, Histogram>>,
    gpu: Mutex<Histogram>,
    gpu_poses: AtomicU64,
    gpu_requests: AtomicU64,
    /// Jobs waiting in the worker's queue.
    pub queue_depth: AtomicUsize,
    /// HTTP requests being handled now.
    pub in_flight: AtomicUsize,
    /// 1 while the worker is inside a GPU submission.
    pub worker_busy: AtomicUsize,
    /// Failed GPU submissions by cause (`timeout`, `device_lost`, `panic`, `other`).
    gpu_failures: Mutex<BTreeMap<&'static str, u64>>,
    /// Requests answered 503 because they ran past the request timeout.
    request_timeouts: AtomicU64,
    /// Jobs the worker dropped, or stopped between submissions, because nobody waited for them
    /// any more (the client gone, the request timeout).
    abandoned: AtomicU64,
    /// Host-side copies of image data made to answer requests (readback, batch split,
    /// encoding), and their bytes.
    host_copies: AtomicU64,
    host_copy_bytes: AtomicU64,
}

/// The causes [`Metrics::record_gpu_failure`] counts (each is written out, 0 included).
pub const GPU_FAILURE_CAUSES: [&str; 4] = ["timeout", "device_lost", "panic", "other"];

impl Metrics {
    /// Counts one finished HTTP request.
    pub fn record_request(&self, endpoint: &'static str, status: u16, seconds: f64) {
        if let Ok(mut m) = self.requests.lock() {
            *m.entry((endpoint, status)).or_default() += 1;
        }
        if let Ok(mut m) = self.latency.lock() {
            m.entry(endpoint).or_default().observe(seconds);
        }
    }

    /// Counts one GPU submission of `poses` poses answering `requests` requests.
    pub fn record_gpu(&self, seconds: f64, poses: usize, requests: usize) {
        if let Ok(mut h) = self.gpu.lock() {
            h.observe(seconds);
        }
        self.gpu_poses.fetch_add(poses as u64, Ordering::Relaxed);
        self.gpu_requests
            .fetch_add(requests as u64, Ordering::Relaxed);
    }

    /// Counts one failed GPU submission (`cause` one of [`GPU_FAILURE_CAUSES`]).
    pub fn record_gpu_failure(&self, cause: &'static str) {
        debug_assert!(GPU_FAILURE_CAUSES.contains(&cause), "{cause}");
        if let Ok(mut m) = self.gpu_failures.lock() {
            *m.entry(cause).or_default() += 1;
        }
    }

    /// Failed GPU submissions counted so far with `cause`.
    pub fn gpu_failures(&self, cause: &str) -> u64 {
        self.gpu_failures
            .lock()
            .map(|m| m.get(cause).copied().unwrap_or(0))
            .unwrap_or(0)
    }

    /// Counts one request that ran past the request timeout.
    pub fn record_request_timeout(&self) {
        self.request_timeouts.fetch_add(1, Ordering::Relaxed);
    }

    /// Counts one job dropped or stopped because its request was gone.
    pub fn record_abandoned(&self) {
        self.abandoned.fetch_add(1, Ordering::Relaxed);
    }

    /// Jobs abandoned so far.
    pub fn abandoned(&self) -> u64 {
        self.abandoned.load(Ordering::Relaxed)
    }

    /// Counts `copies` host copies of image data of `bytes` bytes each.
    pub fn record_host_copies(&self, copies: u32, bytes: u64) {
        self.host_copies
            .fetch_add(u64::from(copies), Ordering::Relaxed);
        self.host_copy_bytes
            .fetch_add(u64::from(copies) * bytes, Ordering::Relaxed);
    }

    /// Host copies counted so far and their bytes.
    pub fn host_copies(&self) -> (u64, u64) {
        (
            self.host_copies.load(Ordering::Relaxed),
            self.host_copy_bytes.load(Ordering::Relaxed),
        )
    }

    /// Requests counted so far for `endpoint` with `status` (for tests and logs).
    pub fn request_count(&self, endpoint: &str, status: u16) -> u64 {
        self.requests
            .lock()
            .map(|m| {
                m.iter()
                    .filter(|((e, s), _)| *e == endpoint && *s == status)
                    .map(|(_, n)| *n)
                    .sum()
            })
            .unwrap_or(0)
    }

    /// The Prometheus text exposition of every metric; `health` adds the health gauges.
    pub fn render(&self, queue_capacity: usize, health: &super::health::HealthReport) -> String {
        let mut out = String::new();
        self.render_http(&mut out);
        self.render_work(&mut out, queue_capacity);
        render_health(&mut out, health);
        out
    }

    /// The requests by endpoint and status, and the latency and GPU submission histograms.
    fn render_http(&self, out: &mut String) {
        out.push_str(
            "# HELP lfdrr_http_requests_total HTTP requests answered, by endpoint and status.\n",
        );
        out.push_str("# TYPE lfdrr_http_requests_total counter\n");
        if let Ok(m) = self.requests.lock() {
            for ((e, s), n) in m.iter() {
                let _ = writeln!(
                    out,
                    "lfdrr_http_requests_total{{endpoint=\"{e}\",status=\"{s}\"}} {n}"
                );
            }
        }
        out.push_str("# HELP lfdrr_http_request_duration_seconds Time from request to response, by endpoint.\n");
        out.push_str("# TYPE lfdrr_http_request_duration_seconds histogram\n");
        if let Ok(m) = self.latency.lock() {
            for (e, h) in m.iter() {
                write_histogram(
                    out,
                    "lfdrr_http_request_duration_seconds",
                    &format!("endpoint=\"{e}\""),
                    h,
                );
            }
        }
        out.push_str("# HELP lfdrr_gpu_submission_seconds Wall time of one batched GPU render (submit to readback).\n");
        out.push_str("# TYPE lfdrr_gpu_submission_seconds histogram\n");
        if let Ok(h) = self.gpu.lock() {
            write_histogram(out, "lfdrr_gpu_submission_seconds", "", &h);
        }
    }

    /// The GPU worker's counters and gauges, failures, timeouts and host copies.
    fn render_work(&self, out: &mut String, queue_capacity: usize) {
        counter(
            out,
            "lfdrr_gpu_poses_total",
            "DRRs rendered on the GPU.",
            self.gpu_poses.load(Ordering::Relaxed),
        );
        counter(
            out,
            "lfdrr_gpu_requests_total",
            "Requests answered by GPU submissions (several per submission when batched).",
            self.gpu_requests.load(Ordering::Relaxed),
        );
        gauge(
            out,
            "lfdrr_queue_depth",
            "Render jobs waiting for the GPU worker.",
            self.queue_depth.load(Ordering::Relaxed),
        );
        gauge(
            out,
            "lfdrr_queue_capacity",
            "Render jobs the queue holds before answering 503.",
            queue_capacity,
        );
        gauge(
            out,
            "lfdrr_requests_in_flight",
            "HTTP requests being handled.",
            self.in_flight.load(Ordering::Relaxed),
        );
        gauge(
            out,
            "lfdrr_worker_busy",
            "1 while the GPU worker is rendering.",
            self.worker_busy.load(Ordering::Relaxed),
        );
        out.push_str(
            "# HELP lfdrr_gpu_failures_total Failed GPU submissions, by cause (timeout: a GPU \
             wait ran past LFDRR_GPU_TIMEOUT_S).\n",
        );
        out.push_str("# TYPE lfdrr_gpu_failures_total counter\n");
        if let Ok(m) = self.gpu_failures.lock() {
            for c in GPU_FAILURE_CAUSES {
                let n = m.get(c).copied().unwrap_or(0);
                let _ = writeln!(out, "lfdrr_gpu_failures_total{{cause=\"{c}\"}} {n}");
            }
        }
        counter(
            out,
            "lfdrr_request_timeouts_total",
            "Requests answered 503 after running past the request timeout.",
            self.request_timeouts.load(Ordering::Relaxed),
        );
        counter(
            out,
            "lfdrr_jobs_abandoned_total",
            "Jobs dropped, or stopped between GPU submissions, because their request was gone.",
            self.abandoned(),
        );
        let (copies, bytes) = self.host_copies();
        counter(
            out,
            "lfdrr_host_copies_total",
            "Host copies of image data made to answer requests (readback, batch split, encoding).",
            copies,
        );
        counter(
            out,
            "lfdrr_host_copy_bytes_total",
            "Bytes of those host copies.",
            bytes,
        );
    }
}

/// A counter's HELP, TYPE and value.
fn counter(out: &mut String, name: &str, help: &str, v: u64) {
    let _ = write!(
        out,
        "# HELP {name} {help}\n# TYPE {name} counter\n{name} {v}\n"
    );
}

/// A gauge's HELP, TYPE and value.
fn gauge(out: &mut String, name: &str, help: &str, v: usize) {
    let _ = write!(
        out,
        "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}\n"
    );
}

/// The health gauges.
fn render_health(out: &mut String, health: &super::health::HealthReport) {
    gauge(
        out,
        "lfdrr_healthy",
        "1 when /healthz answers 200.",
        usize::from(health.healthy()),
    );
    gauge(
        out,
        "lfdrr_device_lost",
        "1 once the GPU device has been lost.",
        usize::from(health.device_lost.is_some()),
    );
    gauge(
        out,
        "lfdrr_gpu_stalled",
        "1 while the latest GPU wait has timed out.",
        usize::from(health.stalled),
    );
    gauge(
        out,
        "lfdrr_worker_running",
        "1 while the GPU worker thread runs.",
        usize::from(health.worker_running),
    );
}

fn write_histogram(out: &mut String, name: &str, labels: &str, h: &Histogram) {
    let sep = if labels.is_empty() { "" } else { "," };
    let mut cum = 0;
    for (b, n) in LATENCY_BUCKETS_S.iter().zip(h.buckets) {
        cum += n;
        let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{b}\"}} {cum}");
    }
    let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {}", h.count);
    let braced = if labels.is_empty() {
        String::new()
    } else {
        format!("{{{labels}}}")
    };
    let _ = writeln!(out, "{name}_sum{braced} {}", h.sum);
    let _ = writeln!(out, "{name}_count{braced} {}", h.count);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative_and_labelled() {
        let m = Metrics::default();
        m.record_request("/v1/drr", 200, 0.004);
        m.record_request("/v1/drr", 200, 0.3);
        m.record_request("/v1/drr", 422, 0.0001);
        m.record_gpu_failure("timeout");
        m.record_host_copies(2, 1024);
        let health = super::super::health::Health::default().report(true);
        let t = m.render(8, &health);
        let duration = "lfdrr_http_request_duration_seconds";
        for line in [
            "lfdrr_gpu_failures_total{cause=\"timeout\"} 1\n".to_string(),
            "lfdrr_gpu_failures_total{cause=\"device_lost\"} 0\n".into(),
            "lfdrr_host_copies_total 2\n".into(),
            "lfdrr_host_copy_bytes_total 2048\n".into(),
            "lfdrr_healthy 1\n".into(),
            "lfdrr_http_requests_total{endpoint=\"/v1/drr\",status=\"200\"} 2\n".into(),
            format!("{duration}_bucket{{endpoint=\"/v1/drr\",le=\"0.001\"}} 1\n"),
            format!("{duration}_bucket{{endpoint=\"/v1/drr\",le=\"0.005\"}} 2\n"),
            format!("{duration}_bucket{{endpoint=\"/v1/drr\",le=\"+Inf\"}} 3\n"),
            format!("{duration}_count{{endpoint=\"/v1/drr\"}} 3\n"),
            "lfdrr_gpu_submission_seconds_count 0\n".into(),
            "lfdrr_queue_capacity 8\n".into(),
        ] {
            assert!(t.contains(&line), "no {line:?} in {t}");
        }
        assert_eq!(endpoint_label("/v1/drr/batch"), "/v1/drr/batch");
        assert_eq!(endpoint_label("/etc/passwd"), "other");
    }
}
