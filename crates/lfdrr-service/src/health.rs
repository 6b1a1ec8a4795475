//! Whether the service can answer, as `/healthz` and `/metrics` report it: the device (lost? did
//! its latest wait time out?), the GPU worker thread (still running?) and the shutdown (draining?).
//! The device-lost callback and the worker write it; the handlers read it.
//!
//! - A lost device stays lost: every render is answered 503 (`cause: device-lost`) and
//!   `/healthz` is 503 until the service is restarted.
//! - A GPU wait that timed out ([`lfdrr::Error::GpuTimeout`]) makes the device *stalled*:
//!   `/healthz` is 503 until a later submission completes.
//! - A stopped worker (shut down, or its thread ended) is unhealthy for good.
//! - While draining (after SIGTERM) `/healthz` is 503 so that a load balancer stops sending.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// What can make the service unhealthy (shared by the handlers, the worker and the device's
/// lost callback).
#[derive(Debug, Default)]
pub struct Health {
    /// Why the device was lost (wgpu's reason and message), once it has been.
    device_lost: Mutex<Option<String>>,
    /// The latest GPU wait timed out; cleared by the next submission that completes.
    stalled: AtomicBool,
    /// The service is shutting down: finishing in-flight requests, taking no new connections.
    draining: AtomicBool,
}

/// One reading of [`Health`] plus the worker's state, for `/healthz` and `/metrics`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HealthReport {
    /// Why the device was lost, if it was.
    pub device_lost: Option<String>,
    pub stalled: bool,
    pub draining: bool,
    pub worker_running: bool,
}

impl HealthReport {
    /// Whether the service can take work.
    pub fn healthy(&self) -> bool {
        self.device_lost.is_none() && !self.stalled && !self.draining && self.worker_running
    }

    /// `ok`, `draining` or `unhealthy`.
    pub fn status(&self) -> &'static str {
        if self.healthy() {
            "ok"
        } else if self.draining && self.device_lost.is_none() && !self.stalled {
            "draining"
        } else {
            "unhealthy"
        }
    }

    /// What is wrong, one sentence each (empty when healthy).
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        if let Some(r) = &self.device_lost {
            p.push(format!(
                "the GPU device was lost ({r}): restart the service"
            ));
        }
        if self.stalled {
            p.push(
                "the latest GPU wait timed out (a hung or very slow device); healthy again \
                 once a submission completes"
                    .into(),
            );
        }
        if !self.worker_running {
            p.push("the GPU worker has stopped".into());
        }
        if self.draining {
            p.push("shutting down: finishing in-flight requests".into());
        }
        p
    }
}

impl Health {
    /// Records that the device was lost (the first reason is kept).
    pub fn set_device_lost(&self, reason: String) {
        if let Ok(mut l) = self.device_lost.lock() {
            if l.is_none() {
                *l = Some(reason);
            }
        }
    }

    /// Why the device was lost, if it was.
    pub fn device_lost(&self) -> Option<String> {
        self.device_lost.lock().ok().and_then(|l| l.clone())
    }

    /// Sets or clears the stalled state (a GPU wait timed out / a submission completed).
    pub fn set_stalled(&self, stalled: bool) {
        self.stalled.store(stalled, Ordering::SeqCst);
    }

    /// Marks the start of the shutdown.
    pub fn begin_drain(&self) {
        self.draining.store(true, Ordering::SeqCst);
    }

    /// A reading, with whether the worker thread still runs.
    pub fn report(&self, worker_running: bool) -> HealthReport {
        HealthReport {
            device_lost: self.device_lost(),
            stalled: self.stalled.load(Ordering::SeqCst),
            draining: self.draining.load(Ordering::SeqCst),
            worker_running,
        }
    }

    /// Installs `device`'s lost callback: it records the loss here (and logs it).
    pub fn watch_device(self: &std::sync::Arc<Self>, device: &wgpu::Device) {
        let h = self.clone();
        device.set_device_lost_callback(move |reason, message| {
            let why = if message.is_empty() {
                format!("{reason:?}")
            } else {
                format!("{reason:?}: {message}")
            };
            tracing::error!("the GPU device was lost: {why}");
            h.set_device_lost(why);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_and_their_words() {
        let h = Health::default();
        assert!(h.report(true).healthy());
        assert_eq!(h.report(true).status(), "ok");
        assert!(h.report(true).problems().is_empty());
        assert_eq!(h.report(false).status(), "unhealthy");
        h.begin_drain();
        assert_eq!(h.report(true).status(), "draining");
        h.set_stalled(true);
        assert_eq!(h.report(true).status(), "unhealthy");
        h.set_stalled(false);
        h.set_device_lost("Destroyed".into());
        h.set_device_lost("second".into());
        let r = h.report(true);
        assert_eq!(r.device_lost.as_deref(), Some("Destroyed"));
        assert_eq!(r.status(), "unhealthy");
        assert!(
            r.problems()[0].contains("lost (Destroyed)"),
            "{:?}",
            r.problems()
        );
    }
}
