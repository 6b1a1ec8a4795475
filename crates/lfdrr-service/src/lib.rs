//! The headless DRR service: baked light fields resident on one GPU device, answering DRR
//! requests over HTTP/1.1 (axum on tokio). `docs/service.md` is the user's guide and
//! `docs/openapi.json` the contract.
//!
//! - [`load_field_on`] opens and uploads a field (checking it against its CT when given one).
//! - [`ServiceState::start`] moves the device and the sessions into the GPU worker thread
//!   ([`worker`]) and keeps what the handlers need: field descriptions, limits, metrics.
//! - [`router`] is the axum app; [`serve`] runs it on a listener until `shutdown` resolves,
//!   then lets in-flight and queued requests finish, for at most the drain timeout, before it
//!   returns.
//! - [`health`] is what `/healthz` reports: a lost device, a stalled GPU wait, a stopped worker.
//!
//! The library creates no device: the CLI (`lfdrr serve`) and the tests do.

pub mod access;
pub mod admit;
pub mod api;
pub mod conn;
pub mod health;
pub mod metrics;
pub mod routes;
pub mod worker;

use std::collections::BTreeMap;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use api::{FieldInfo, Limits};
use lfdrr::lightfield::field::AnyField;
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderDevice};
use lfdrr::volume::Volume;
pub use metrics::Metrics;
pub use routes::{loading_router, router, Loading};
use worker::{WorkerHandle, WorkerParts};

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    /// A field could not be opened or uploaded (bad store, CT mismatch, too big for the device).
    #[error("field `{name}` ({}): {source}", path.display())]
    Field {
        name: String,
        path: PathBuf,
        #[source]
        source: lfdrr::Error,
    },
    /// A `--field` name that is empty, has odd characters or is used twice.
    #[error("field name `{0}`: {1}")]
    Name(String, String),
    /// Nothing to serve.
    #[error("no field to serve: give at least one")]
    NoFields,
    /// The worker thread could not be started.
    #[error("cannot start the GPU worker thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// Knobs of a running service.
#[derive(Clone, Debug, PartialEq)]
pub struct ServiceConfig {
    pub limits: Limits,
    /// Spectra a request may name besides the built-ins (`lfdrr serve --spectrum FILE.csv`,
    /// each named by its file stem).
    pub spectra: Vec<lfdrr::physics::Spectrum>,
    /// Jobs the queue holds before requests are answered 503.
    pub queue_capacity: usize,
    /// Requests handled at once (reading, queued, rendering, or sending their answer); more
    /// are answered 503 at once (`--max-in-flight`).
    pub max_in_flight: usize,
    /// Bytes of request bodies in flight at once (each request reserves its length); past it,
    /// 503 before the body is read (`--max-in-flight-body`). With the requests' limit, this
    /// states the service's peak memory: see docs/service.md.
    pub max_in_flight_body_bytes: u64,
    /// Most poses the worker renders in one submission when it batches requests.
    pub max_submission_poses: usize,
    /// Most output pixels the worker renders in one submission (4 bytes each on the device,
    /// in the staging copy and on the host): 256 queued 2048² requests are 16 submissions of
    /// 256 MiB by default, not one of 4 GiB.
    pub max_submission_pixels: u64,
    /// Ray-march step (voxels) of the fallback: the CLI's default, so both agree.
    pub step_vox: f32,
    /// Whether `GET /v1/fields` shows each field's path on the server (`--expose-paths`); by
    /// default it does not: a client needs the names only.
    pub expose_paths: bool,
    /// A request not answered within this is answered 503 (`cause: request-timeout`); its
    /// queued job is then skipped (`--request-timeout`).
    pub request_timeout: Duration,
    /// How long a shutdown waits for in-flight requests and queued jobs before it returns
    /// anyway (`--drain-timeout`).
    pub drain_timeout: Duration,
    /// Which hosts it answers to and the token it needs (`--allow-host`, `--token-file`).
    pub access: access::Access,
    /// A connection waiting for a request (new, or after a response) that sends nothing for
    /// this long is closed (`--read-timeout`).
    pub read_timeout: Duration,
    /// A connection whose client takes nothing of its response for this long is closed, and
    /// the response dropped (`--write-timeout`).
    pub write_timeout: Duration,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        ServiceConfig {
            limits: Limits::default(),
            spectra: Vec::new(),
            queue_capacity: 64,
            max_in_flight: 64,
            max_in_flight_body_bytes: 256 << 20,
            max_submission_poses: 256,
            max_submission_pixels: 64 << 20,
            step_vox: lfdrr::render::raymarch::STEP_DEFAULT_VOX,
            expose_paths: false,
            request_timeout: Duration::from_secs(300),
            drain_timeout: Duration::from_secs(30),
            access: access::Access::default(),
            read_timeout: Duration::from_secs(60),
            write_timeout: Duration::from_secs(60),
        }
    }
}

/// The name a field gets from its path: the file stem (`chest.zarr` -> `chest`).
pub fn name_from_path(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// Checks a field name: 1-64 characters of `A-Z a-z 0-9 . _ -`.
pub fn check_name(name: &str) -> Result<(), ServiceError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'));
    if ok {
        Ok(())
    } else {
        Err(ServiceError::Name(
            name.into(),
            "use 1-64 characters of A-Z, a-z, 0-9, '.', '_', '-' (or NAME=PATH)".into(),
        ))
    }
}

/// A field opened and uploaded, with what `GET /v1/fields` says about it.
pub struct LoadedField {
    pub info: FieldInfo,
    pub session: FieldSession,
}

impl std::fmt::Debug for LoadedField {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedField")
            .field("info", &self.info)
            .finish_non_exhaustive()
    }
}

/// The attribute a field may carry with its own error estimate (a string, or any JSON value,
/// sent compactly); when absent the service estimates eps1 itself (see [`eps1_estimate`]).
pub const ERROR_ESTIMATE_ATTRIBUTE: &str = "error_estimate";

pub use lfdrr::lightfield::field::{eps1_estimate, EPS1_RAYS};

/// Makes a string usable as an HTTP header value (visible ASCII and spaces).
fn header_safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c == ' ' || c.is_ascii_graphic() {
                c
            } else {
                '?'
            }
        })
        .collect()
}

/// The field's error estimate: its own attribute when present, else [`eps1_estimate`].
fn error_estimate(path: &Path, field: &AnyField) -> String {
    let own = lfdrr::lightfield::store::read_attributes(path)
        .ok()
        .and_then(|a| a.get(ERROR_ESTIMATE_ATTRIBUTE).cloned());
    match own {
        Some(serde_json::Value::String(s)) => header_safe(&s),
        Some(v) => header_safe(&v.to_string()),
        None => eps1_estimate(field).to_string(),
    }
}

/// Opens `path` as field `name`; with `ct`, refuses a field not baked from it and keeps the CT
/// on the device for the ray-march fallback. The render pipelines of `renderers` are shared by
/// every field of a kind; the field is rendered where `choice` says (`lfdrr serve --device`):
/// uploaded for the GPU renderer, or kept in host memory for the native CPU renderer (`auto`:
/// the CPU renderer when the adapter is itself a CPU).
pub fn load_field_on(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    name: &str,
    path: &Path,
    ct: Option<&Volume>,
    renderers: &Renderers,
    choice: DeviceChoice,
) -> Result<LoadedField, ServiceError> {
    check_name(name)?;
    let wrap = |source| ServiceError::Field {
        name: name.into(),
        path: path.into(),
        source,
    };
    let t = Instant::now();
    // Opened once: the error estimate needs the layout, the session only the device copy.
    let field = AnyField::open(path, ct).map_err(wrap)?;
    let error_estimate = error_estimate(path, &field);
    let session = FieldSession::of_checked_field(device, queue, field, ct, renderers, choice)
        .map_err(wrap)?;
    let meta = &session.meta;
    let info = FieldInfo {
        name: name.into(),
        path: Some(path.display().to_string()),
        parameterization: meta.parameterization.clone(),
        space: meta.space,
        frame: meta.frame,
        layout: session.layout_attributes.clone(),
        samples: session.total_samples,
        sample_type: meta.sample_type.clone(),
        bytes_on_disk: session.bytes_on_disk,
        bytes_on_device: session.device_bytes(),
        renderer: match session.render_device() {
            RenderDevice::Gpu => "gpu",
            RenderDevice::Cpu => "cpu",
        }
        .into(),
        ct_hash: meta.ct.content_hash.clone(),
        has_ct: session.has_ct(),
        error_estimate,
    };
    tracing::info!(
        "field `{name}`: {} ({} samples {}, {:.1} MiB on disk, {:.1} MiB on the device{}; {}) in {:.2} s",
        path.display(),
        info.samples,
        info.sample_type,
        info.bytes_on_disk as f64 / 1048576.0,
        info.bytes_on_device as f64 / 1048576.0,
        if info.has_ct { ", CT for the fallback" } else { "" },
        session.render_device().describe(),
        t.elapsed().as_secs_f64()
    );
    Ok(LoadedField { info, session })
}

/// What the handlers share: field descriptions and planners, limits, metrics, the worker.
pub struct Inner {
    pub fields: BTreeMap<String, (usize, FieldInfo, Arc<FieldSession>)>,
    pub config: ServiceConfig,
    pub metrics: Arc<Metrics>,
    pub adapter: String,
    pub started: Instant,
    /// The device's and the shutdown's state, for `/healthz`.
    pub health: Arc<health::Health>,
    worker: WorkerHandle,
}

/// The service's shared state (cheap to clone).
#[derive(Clone)]
pub struct ServiceState(pub Arc<Inner>);

impl std::ops::Deref for ServiceState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl ServiceState {
    /// Moves `device`, `queue` and the fields' sessions into the GPU worker and returns the
    /// state the router serves. `adapter` names the device for `/healthz` and logs.
    pub fn start(
        device: wgpu::Device,
        queue: wgpu::Queue,
        adapter: String,
        fields: Vec<LoadedField>,
        config: ServiceConfig,
    ) -> Result<Self, ServiceError> {
        if fields.is_empty() {
            return Err(ServiceError::NoFields);
        }
        let mut map = BTreeMap::new();
        let mut sessions = Vec::new();
        for (i, mut f) in fields.into_iter().enumerate() {
            f.session.fallback_step_vox = config.step_vox;
            let s = Arc::new(f.session);
            if map.contains_key(&f.info.name) {
                return Err(ServiceError::Name(f.info.name, "given twice".into()));
            }
            sessions.push(s.clone());
            map.insert(f.info.name.clone(), (i, f.info, s));
        }
        let metrics = Arc::new(Metrics::default());
        let health = Arc::new(health::Health::default());
        health.watch_device(&device);
        let parts = WorkerParts {
            device,
            queue,
            sessions,
            max_submission_poses: config.max_submission_poses.max(1),
            max_submission_pixels: config.max_submission_pixels.max(1),
            health: health.clone(),
        };
        let worker = WorkerHandle::spawn(parts, config.queue_capacity, metrics.clone())
            .map_err(ServiceError::Thread)?;
        Ok(ServiceState(Arc::new(Inner {
            fields: map,
            config,
            metrics,
            adapter,
            started: Instant::now(),
            health,
            worker,
        })))
    }

    /// The queue's capacity (jobs).
    pub fn queue_capacity(&self) -> usize {
        self.worker.capacity
    }

    /// The GPU worker's queue.
    pub fn worker(&self) -> &WorkerHandle {
        &self.worker
    }

    /// Closes the queue and waits for the worker to finish what is queued (blocking).
    pub fn shutdown_worker(&self) {
        self.worker.shutdown();
    }

    /// The health of the device, the worker and the shutdown, now.
    pub fn health_report(&self) -> health::HealthReport {
        self.health.report(self.worker.is_running())
    }
}

/// Serves [`loading_router`] on `listener` (what a replica answers while it loads its
/// fields) until `shutdown` resolves.
pub async fn serve_loading(
    listener: tokio::net::TcpListener,
    loading: Arc<Loading>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    axum::serve(listener, loading_router(loading))
        .with_graceful_shutdown(shutdown)
        .await
}

/// Serves `state` on `listener` until `shutdown` resolves; then stops accepting, lets every
/// in-flight request (and so every queued job) finish, stops the GPU worker and returns. The
/// whole drain takes at most the configured drain timeout: past it, requests still in flight
/// are abandoned (their connections close when the runtime stops), the worker is left to end
/// with the process, and `serve` returns.
pub async fn serve(
    listener: tokio::net::TcpListener,
    state: ServiceState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    use std::future::IntoFuture;
    let app = routes::router_bound(state.clone(), listener.local_addr().ok());
    let drain = state.config.drain_timeout;
    let (began_tx, began_rx) = tokio::sync::oneshot::channel::<Instant>();
    let began = Arc::new(std::sync::OnceLock::<Instant>::new());
    let (st, b) = (state.clone(), began.clone());
    let listener = conn::TimedListener {
        inner: listener,
        read_timeout: state.config.read_timeout,
        write_timeout: state.config.write_timeout,
    };
    let app = app.into_make_service_with_connect_info::<conn::Peer>();
    let server = axum::serve(listener, app)
        .with_graceful_shutdown(async move {
            shutdown.await;
            st.health.begin_drain();
            tracing::info!(
                "shutting down: no new connections; finishing in-flight requests (at most {:.1} s)",
                drain.as_secs_f64()
            );
            let now = *b.get_or_init(Instant::now);
            let _ = began_tx.send(now);
        })
        .into_future();
    // Resolves `drain` after the shutdown began (never, if it never does).
    let deadline = async move {
        match began_rx.await {
            Ok(t) => tokio::time::sleep_until((t + drain).into()).await,
            Err(_) => std::future::pending().await,
        }
    };
    tokio::select! {
        // Every connection is closed, so every job has been answered.
        r = server => r?,
        () = deadline => {
            tracing::warn!(
                "drain timeout ({:.1} s) passed with {} request(s) still in flight: abandoning them",
                drain.as_secs_f64(),
                state.metrics.in_flight.load(std::sync::atomic::Ordering::SeqCst)
            );
        }
    }
    // Waiting for the worker blocks, hence off the runtime; bounded by what is left of the
    // drain (all of it when `serve` ended without a shutdown signal).
    let left = match began.get() {
        // (An idle worker ends within microseconds of its queue closing: a floor lets it.)
        Some(t) => (*t + drain)
            .saturating_duration_since(Instant::now())
            .max(Duration::from_millis(100)),
        None => drain,
    };
    let s = state.clone();
    let stopped = tokio::task::spawn_blocking(move || s.worker().shutdown_within(left))
        .await
        .map_err(std::io::Error::other)?;
    if !stopped {
        tracing::warn!(
            "the GPU worker was still busy at the drain deadline: left to end with the process"
        );
    }
    tracing::info!("service stopped");
    Ok(())
}
