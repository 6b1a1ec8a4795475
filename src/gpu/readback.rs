//! Mapping filled staging buffers back to the host, with a bounded wait.
//!
//! Every readback waits for the GPU at most [`timeout`]: [`DEFAULT_TIMEOUT`] (60 s), or the number
//! of seconds in the environment variable [`TIMEOUT_ENV`] (`LFDRR_GPU_TIMEOUT_S`, e.g. `300` or
//! `2.5`). The variable is read once per process, at the first readback; set but empty means the
//! default. A value that is not a positive, finite number of seconds is an error naming the
//! variable (returned by every readback), not silently replaced: a typo should not quietly
//! restore the default. A wait that
//! runs out returns an [`Error::GpuTimeout`] naming the timeout and the variable, instead of hanging.
//! An offline bake block legitimately takes minutes on a loaded CPU adapter: bakes wait
//! [`bake_timeout`] (the variable when set, else [`DEFAULT_BAKE_TIMEOUT`], 30 min).

use std::sync::mpsc::RecvTimeoutError;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use crate::error::{Error, Result};

/// The environment variable that sets the readback timeout, in seconds.
pub const TIMEOUT_ENV: &str = "LFDRR_GPU_TIMEOUT_S";

/// The readback timeout when [`TIMEOUT_ENV`] is not set.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(60);

/// How long a bake's readback waits when [`TIMEOUT_ENV`] is not set: a block of millions of
/// rays on lavapipe, sharing two cores, can take longer than [`DEFAULT_TIMEOUT`].
pub const DEFAULT_BAKE_TIMEOUT: Duration = Duration::from_secs(1800);

/// How long a bake block's readback waits: [`TIMEOUT_ENV`] if set, else
/// [`DEFAULT_BAKE_TIMEOUT`].
pub fn bake_timeout() -> Result<Duration> {
    match std::env::var_os(TIMEOUT_ENV) {
        Some(_) => timeout(),
        None => Ok(DEFAULT_BAKE_TIMEOUT),
    }
}

/// How long a readback waits for the GPU: [`TIMEOUT_ENV`] if set (parsed once per process), else
/// [`DEFAULT_TIMEOUT`]. A bad value is an [`Error::InvalidParameter`] naming the variable.
pub fn timeout() -> Result<Duration> {
    static TIMEOUT: OnceLock<Result<Duration, String>> = OnceLock::new();
    TIMEOUT
        .get_or_init(|| match std::env::var(TIMEOUT_ENV) {
            Ok(s) => parse_timeout(&s),
            Err(std::env::VarError::NotPresent) => Ok(DEFAULT_TIMEOUT),
            Err(std::env::VarError::NotUnicode(s)) => Err(format!("{s:?} is not a number")),
        })
        .clone()
        .map_err(|reason| Error::param(TIMEOUT_ENV, reason))
}

/// Seconds (decimals allowed), positive and finite; empty or blank means the default.
fn parse_timeout(s: &str) -> Result<Duration, String> {
    let t = s.trim();
    if t.is_empty() {
        return Ok(DEFAULT_TIMEOUT);
    }
    let secs: f64 = t.parse().map_err(|_| {
        format!("`{s}` is not a number of seconds (e.g. 60 or 2.5; unset for the default 60 s)")
    })?;
    if secs.is_nan() || secs <= 0.0 {
        return Err(format!(
            "`{s}`: the timeout must be a positive number of seconds"
        ));
    }
    Duration::try_from_secs_f64(secs).map_err(|_| format!("`{s}` seconds is out of range"))
}

/// Maps an already-filled `MAP_READ` buffer and copies its first `size` bytes out as f32, waiting
/// for the most recent submission at most `limit`.
pub fn map_and_read_within(
    device: &wgpu::Device,
    staging: &wgpu::Buffer,
    size: u64,
    limit: Duration,
) -> Result<Vec<f32>> {
    map_with_limit(device, staging, size, limit, |b| {
        bytemuck::cast_slice(b).to_vec()
    })
}

/// [`map_and_read_within`] waiting at most [`timeout`], returning the bytes.
pub fn map_and_read_bytes(
    device: &wgpu::Device,
    staging: &wgpu::Buffer,
    size: u64,
) -> Result<Vec<u8>> {
    map_with_limit(device, staging, size, timeout()?, <[u8]>::to_vec)
}

/// Maps `staging` for reading, waits (at most `limit`) for the most recent submission, hands
/// the mapped bytes to `take` and unmaps. On a timeout the pending map is cancelled, so the
/// buffer can be reused or dropped.
fn map_with_limit<T>(
    device: &wgpu::Device,
    staging: &wgpu::Buffer,
    size: u64,
    limit: Duration,
    take: impl FnOnce(&[u8]) -> T,
) -> Result<T> {
    let deadline = Instant::now() + limit;
    let timed_out = || {
        // Cancels the pending map (its callback then reports an abort, which nobody reads).
        staging.unmap();
        Error::GpuTimeout(format!(
            "readback of {size} bytes timed out after {} s waiting for the GPU \
             (a hung or very slow device; set {TIMEOUT_ENV} to wait longer)",
            limit.as_secs_f64()
        ))
    };

    let slice = staging.slice(..size);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    match device.poll(wgpu::PollType::Wait {
        submission_index: None,
        timeout: Some(limit),
    }) {
        // A wait that ended past the deadline is a timeout even when the work finished: the
        // limit bounds the wait, whatever the device's speed (`tests/service.rs` sets 1 us, which
        // the map and poll calls alone exceed, so that every readback times out there).
        Ok(_) if Instant::now() >= deadline => return Err(timed_out()),
        Ok(_) => {}
        Err(wgpu::PollError::Timeout) => return Err(timed_out()),
        Err(e) => return Err(Error::Gpu(format!("poll failed: {e}"))),
    }
    // The poll has normally run the callback already; if another thread's poll collected it,
    // that thread delivers it shortly. Either way the wait stays within the deadline.
    match rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        Ok(r) => r.map_err(|e| Error::Gpu(format!("buffer map failed: {e}")))?,
        Err(RecvTimeoutError::Timeout) => return Err(timed_out()),
        Err(RecvTimeoutError::Disconnected) => {
            return Err(Error::Gpu("map callback dropped".into()))
        }
    }
    let data = slice
        .get_mapped_range()
        .map_err(|e| Error::Gpu(format!("mapped range: {e}")))?;
    let out = take(&data);
    drop(data);
    staging.unmap();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timeout_values() {
        assert_eq!(parse_timeout("60"), Ok(Duration::from_secs(60)));
        assert_eq!(parse_timeout(" 2.5 "), Ok(Duration::from_millis(2500)));
        assert_eq!(parse_timeout(" "), Ok(DEFAULT_TIMEOUT));
        for bad in ["abc", "60s", "0", "-1", "NaN", "inf", "1e30"] {
            assert!(parse_timeout(bad).is_err(), "{bad:?} accepted");
        }
    }
}
