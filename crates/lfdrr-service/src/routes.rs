//! The HTTP surface: routes, the handlers, the request-metrics layer and the JSON fallbacks for
//! unknown paths and methods. Handlers check a request completely (parse, limits, field, pose
//! against the space) before it takes a queue slot, so a bad request never waits for the GPU.
//! Every request is bounded by the request timeout (503, `cause: request-timeout`).

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use tokio::sync::oneshot;

use super::api::{
    parse_body, ApiError, BatchFormatName, BatchRequest, DrrRequest, ImageFormatName,
    RegisterRequest,
};
use super::metrics::endpoint_label;
use super::worker::{Job, RegisterJob, Rendered};
use super::ServiceState;
use lfdrr::cancel::Cancel;
use lfdrr::lightfield::session::{method_name, FieldSession, RenderedBy};
use lfdrr::output;
use lfdrr::register::request::FieldRef;
use lfdrr::request::{CheckedRender, Fallback};

/// The OpenAPI 3 description of this API.
pub const OPENAPI_JSON: &str = include_str!("../../../docs/openapi.json");

/// The axum app over `state`, answering to the loopback names (and the configured hosts).
pub fn router(state: ServiceState) -> Router {
    router_bound(state, None)
}

/// The axum app over `state` served on `bound`: requests must name a host it answers to (the
/// loopback names, `bound`'s address, the configured hosts), carry its token when it has one,
/// and send JSON bodies as `application/json` ([`super::access`]).
pub fn router_bound(state: ServiceState, bound: Option<std::net::SocketAddr>) -> Router {
    let body_limit = state.config.limits.max_body_bytes;
    let guard = super::access::Guard::new(&state.config.access, bound);
    let limits = &state.config.limits;
    let admission = super::admit::Admission::new(
        state.config.max_in_flight,
        state.config.max_in_flight_body_bytes,
        limits.max_body_bytes,
        limits.max_register_body_bytes,
    );
    Router::new()
        .route("/v1/drr", post(drr))
        .route("/v1/drr/batch", post(drr_batch))
        .route(
            "/v1/register",
            post(register).layer(DefaultBodyLimit::max(
                state.config.limits.max_register_body_bytes,
            )),
        )
        .route("/v1/fields", get(fields))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics))
        .route("/openapi.json", get(openapi))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(body_limit))
        .layer(middleware::from_fn_with_state(
            admission,
            super::admit::admit,
        ))
        .layer(middleware::from_fn_with_state(guard, super::access::guard))
        .layer(middleware::from_fn_with_state(state.clone(), track))
        .with_state(state)
}

/// Decrements the in-flight gauge however the request ends (a dropped connection included).
struct InFlight(Arc<super::Metrics>);

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0.in_flight.fetch_sub(1, Ordering::SeqCst);
    }
}

/// The `cause` of a 503 for a request past the request timeout.
pub const REQUEST_TIMEOUT: &str = "request-timeout";
/// The `cause` of a 503 when the GPU worker is gone.
pub const WORKER_STOPPED: &str = "worker-stopped";

/// Counts every request by endpoint and status, observes its latency and logs it in one line
/// (`request ID: METHOD PATH STATUS in MS ms`, the id also in `X-Request-Id`); answers 503 for one
/// that runs past the request timeout (dropping it drops its queued job's reply, so the worker
/// skips the job).
async fn track(State(st): State<ServiceState>, req: Request, next: Next) -> Response {
    let endpoint = endpoint_label(req.uri().path());
    let id = format!(
        "{:x}-{}",
        std::process::id(),
        REQUEST_IDS.fetch_add(1, Ordering::Relaxed) + 1
    );
    let (method, path) = (req.method().clone(), req.uri().path().to_string());
    st.metrics.in_flight.fetch_add(1, Ordering::SeqCst);
    let _guard = InFlight(st.metrics.clone());
    let t = Instant::now();
    let limit = st.config.request_timeout;
    let resp = match tokio::time::timeout(limit, next.run(req)).await {
        Ok(r) => r,
        Err(_) => {
            st.metrics.record_request_timeout();
            ApiError::unavailable(
                format!(
                    "the request was not answered within this service's request timeout of \
                     {:.1} s",
                    limit.as_secs_f64()
                ),
                1,
            )
            .with_cause(REQUEST_TIMEOUT)
            .into_response()
        }
    };
    let secs = t.elapsed().as_secs_f64();
    let status = resp.status().as_u16();
    st.metrics.record_request(endpoint, status, secs);
    tracing::info!(
        "request {id}: {method} {path} {status} in {:.1} ms",
        secs * 1e3
    );
    let mut resp = resp;
    if let Ok(v) = HeaderValue::from_str(&id) {
        resp.headers_mut().insert("x-request-id", v);
    }
    resp
}

/// Requests counted so far (the number in each request's id).
static REQUEST_IDS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

async fn not_found(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        format!("no such endpoint: {}", req.uri().path()),
    )
}

async fn method_not_allowed(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        format!("{} is not allowed on {}", req.method(), req.uri().path()),
    )
}

/// The body parsed as `T` ([`parse_body`]), or 413 past `limit` bytes.
fn parse_within<T: serde::de::DeserializeOwned>(
    limit: usize,
    body: Result<Bytes, BytesRejection>,
) -> Result<T, ApiError> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::too_large(format!(
                "request body exceeds this service's limit of {limit} bytes"
            ))
        } else {
            ApiError::bad_request(format!("cannot read the request body: {e}"))
        }
    })?;
    parse_body(&body)
}

/// A loaded field by name, or 404 listing what is loaded.
fn lookup<'a>(
    st: &'a ServiceState,
    name: &str,
) -> Result<(usize, &'a Arc<FieldSession>, &'a str), ApiError> {
    st.fields
        .get(name)
        .map(|(i, info, s)| (*i, s, info.error_estimate.as_str()))
        .ok_or_else(|| {
            let names: Vec<&str> = st.fields.keys().map(String::as_str).collect();
            ApiError::new(
                StatusCode::NOT_FOUND,
                format!("unknown field `{name}`; loaded: {}", names.join(", ")),
            )
        })
}

/// Plans the poses (422 naming the bound when one lies outside the space and cannot fall back),
/// queues the job (503 when full) and waits for the worker's answer.
async fn render(
    st: &ServiceState,
    field: usize,
    session: &FieldSession,
    c: &CheckedRender,
) -> Result<Rendered, ApiError> {
    session.plan(&c.geo, &c.poses, c.fallback).map_err(|e| {
        let mut a = ApiError::from_lib(&e);
        if matches!(e, lfdrr::Error::OutsideSpace(_)) && c.fallback != Fallback::Raymarch {
            a.message.push_str(" (send \"fallback\": \"raymarch\" to ray-march such poses; the service needs --ct)");
        }
        a
    })?;
    let (tx, rx) = oneshot::channel();
    let beam = (c.beam.two_materials()).then(|| (c.beam.clone(), c.quantity));
    st.worker().submit(Job {
        field,
        geo: c.geo,
        poses: c.poses.clone(),
        fallback: c.fallback,
        beam,
        reply: tx,
    })?;
    rx.await.map_err(|_| {
        ApiError::unavailable("the GPU worker stopped before answering", 1)
            .with_cause(WORKER_STOPPED)
    })?
}

/// A request's field (its session and error estimate), the request checked against that field
/// under the limits of `max_poses`, what the worker rendered, and the images in the requested
/// quantity: what `lfdrr render` writes, in f32 (the worker maps a beam through two materials
/// itself).
async fn render_checked<'a>(
    st: &'a ServiceState,
    req: &BatchRequest,
    max_poses: usize,
) -> Result<(&'a FieldSession, &'a str, CheckedRender, Rendered, Vec<f32>), ApiError> {
    let (field, session, estimate) = lookup(st, &req.field)?;
    let limits = st.config.limits.request(max_poses);
    let c = req.check(&session.meta, session.has_ct(), &limits, &st.config.spectra)?;
    let mut r = render(st, field, session, &c).await?;
    let mut images = std::mem::take(&mut r.images);
    if !c.beam.two_materials() {
        c.quantity.apply(&mut images, c.mu_water as f32);
    }
    Ok((session, estimate, c, r, images))
}

/// A response body of f32 values without copying them (the bytes are the vector's own).
struct F32Body(Vec<f32>);

impl AsRef<[u8]> for F32Body {
    fn as_ref(&self) -> &[u8] {
        bytemuck::cast_slice(&self.0)
    }
}

/// Counts a request's host copies of its images (`bytes` each) and says how many in a header.
fn count_copies(st: &ServiceState, h: &mut HeaderMap, copies: u32, bytes: u64) {
    st.metrics.record_host_copies(copies, bytes);
    h.insert("x-host-copies", copies.into());
}

fn hv(s: &str) -> HeaderValue {
    HeaderValue::from_str(s).unwrap_or_else(|_| HeaderValue::from_static("invalid"))
}

/// Headers every image response has.
fn image_headers(
    session: &FieldSession,
    c: &CheckedRender,
    r: &Rendered,
    estimate: &str,
    dtype: &str,
    content_type: &'static str,
) -> HeaderMap {
    let mut h = HeaderMap::new();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    h.insert("x-width", c.geo.detector.cols.into());
    h.insert("x-height", c.geo.detector.rows.into());
    h.insert("x-dtype", hv(dtype));
    h.insert("x-quantity", hv(c.quantity.name()));
    let methods: Vec<String> = r
        .how
        .iter()
        .map(|m| method_name(*m, &session.meta.parameterization))
        .collect();
    h.insert("x-method", hv(&methods.join(",")));
    let est = if r.how.contains(&RenderedBy::LightField) {
        estimate
    } else {
        "unknown"
    };
    h.insert("x-error-estimate", hv(est));
    h.insert("x-gpu-ms", hv(&format!("{:.3}", r.gpu_seconds * 1e3)));
    h.insert("x-batched-with", (r.batched_with as u64).into());
    h
}

/// Encoded image bytes, the PNG window when the format is PNG, and the host copies encoding
/// made (0 for f32: the body is the images' own memory).
type Encoded = (Bytes, Option<(f32, f32)>, u32);

/// `POST /v1/drr`: one DRR.
async fn drr(
    State(st): State<ServiceState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let req: DrrRequest = parse_within(st.config.limits.max_body_bytes, body)?;
    let (session, estimate, c, r, images) = render_checked(&st, &req.as_batch(), 1).await?;
    let (cols, rows) = (c.geo.detector.cols as usize, c.geo.detector.rows as usize);
    let format = req.format;
    let image_bytes = images.len() as u64 * 4;
    let (geo, pose, quantity) = (c.geo, c.poses[0], c.quantity.name());
    let method = method_name(r.how[0], &session.meta.parameterization);
    let encoded = tokio::task::spawn_blocking(move || -> Result<Encoded, ApiError> {
        Ok(match format {
            ImageFormatName::F32 => (Bytes::from_owner(F32Body(images)), None, 0),
            ImageFormatName::Npy => (output::npy_bytes(&images, &[rows, cols]).into(), None, 1),
            ImageFormatName::Exr => (
                output::exr_bytes(&images, cols, rows)
                    .map_err(|e| ApiError::internal(e.to_string()))?
                    .into(),
                None,
                1,
            ),
            ImageFormatName::Png => {
                let w = output::min_max(&images);
                let png = output::png_bytes(&images, cols, rows, None);
                (png.into(), Some(w), 1)
            }
            ImageFormatName::Dcm => {
                let info = lfdrr::clinical::rtimage::RtImageInfo {
                    geo: &geo,
                    pose,
                    quantity,
                    beam: None,
                    ct: None,
                    method: &method,
                };
                let dcm = lfdrr::clinical::rtimage::rt_image_bytes(&images, &info)
                    .map_err(|e| ApiError::from_lib(&e))?;
                (dcm.into(), None, 1)
            }
        })
    })
    .await
    .map_err(|e| ApiError::internal(format!("encoding failed: {e}")))??;
    let (bytes, window, encode_copies) = encoded;
    let (dtype, ctype) = match format {
        ImageFormatName::F32 => ("float32", "application/octet-stream"),
        ImageFormatName::Npy => ("float32", "application/x-npy"),
        ImageFormatName::Exr => ("float32", "image/x-exr"),
        ImageFormatName::Png => ("uint16", "image/png"),
        ImageFormatName::Dcm => ("uint16", "application/dicom"),
    };
    let mut h = image_headers(session, &c, &r, estimate, dtype, ctype);
    if let Some((lo, hi)) = window {
        h.insert("x-window", hv(&format!("{lo},{hi}")));
    }
    count_copies(&st, &mut h, r.host_copies + encode_copies, image_bytes);
    Ok((StatusCode::OK, h, bytes).into_response())
}

/// `POST /v1/drr/batch`: many poses, one submission, one contiguous float32 array.
async fn drr_batch(
    State(st): State<ServiceState>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let req: BatchRequest = parse_within(st.config.limits.max_body_bytes, body)?;
    let max_poses = st.config.limits.max_batch;
    let (session, estimate, c, r, images) = render_checked(&st, &req, max_poses).await?;
    let (cols, rows) = (c.geo.detector.cols as usize, c.geo.detector.rows as usize);
    let n = c.poses.len();
    let format = req.format.unwrap_or_default();
    let image_bytes = images.len() as u64 * 4;
    let (bytes, encode_copies) = match format {
        BatchFormatName::Npy => (output::npy_bytes(&images, &[n, rows, cols]).into(), 1),
        BatchFormatName::F32 => (Bytes::from_owner(F32Body(images)), 0),
    };
    let ctype = match format {
        BatchFormatName::Npy => "application/x-npy",
        BatchFormatName::F32 => "application/octet-stream",
    };
    let mut h = image_headers(session, &c, &r, estimate, "float32", ctype);
    h.insert("x-count", (n as u64).into());
    count_copies(&st, &mut h, r.host_copies + encode_copies, image_bytes);
    Ok((StatusCode::OK, h, bytes).into_response())
}

/// `GET /v1/fields`.
async fn fields(State(st): State<ServiceState>) -> Response {
    let list: Vec<_> = st
        .fields
        .values()
        .map(|(_, info, _)| {
            let mut info = info.clone();
            if !st.config.expose_paths {
                info.path = None;
            }
            info
        })
        .collect();
    Json(serde_json::json!({ "fields": list })).into_response()
}

/// `GET /healthz`: 200 `ok` and what it serves with; 503 `unhealthy` (device lost, a GPU wait
/// timed out, worker stopped) or `draining` (shutting down), with the problems in words.
async fn healthz(State(st): State<ServiceState>) -> Response {
    let report = st.health_report();
    let status = if report.healthy() {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    let body = Json(serde_json::json!({
        "status": report.status(),
        "problems": report.problems(),
        "device_lost": report.device_lost.is_some(),
        "worker_running": report.worker_running,
        "adapter": st.adapter,
        "fields": st.fields.keys().collect::<Vec<_>>(),
        "queue_depth": st.metrics.queue_depth.load(Ordering::Relaxed),
        "queue_capacity": st.queue_capacity(),
        "uptime_s": st.started.elapsed().as_secs_f64(),
        "version": env!("CARGO_PKG_VERSION"),
    }));
    (status, body).into_response()
}

/// `GET /readyz`: 200 `ready` once every field is resident and the service can render (a load
/// balancer sends it requests); 503 otherwise, with `status` `unhealthy` or `draining` and the
/// problems. Before this router serves, while `lfdrr serve` loads its fields, the
/// [`loading_router`] answers 503 `loading`.
async fn readyz(State(st): State<ServiceState>) -> Response {
    let report = st.health_report();
    let (status, word) = if report.healthy() {
        (StatusCode::OK, "ready")
    } else {
        (StatusCode::SERVICE_UNAVAILABLE, report.status())
    };
    let fields = st.fields.keys().collect::<Vec<_>>();
    let body = Json(serde_json::json!({
        "status": word,
        "problems": report.problems(),
        "fields_loaded": fields.len(),
        "fields_total": fields.len(),
        "fields": fields,
    }));
    (status, body).into_response()
}

/// How far `lfdrr serve` is in loading its fields, for the [`loading_router`].
#[derive(Debug, Default)]
pub struct Loading {
    /// Fields resident so far.
    pub loaded: std::sync::atomic::AtomicUsize,
    /// Fields to load.
    pub total: usize,
}

/// What a replica answers while it loads its fields, before it serves: `GET /healthz` 200
/// (`status` `loading`: the process is alive), `GET /readyz` 503 `loading` (send it nothing
/// yet), every other request 503 `cause: loading` with `Retry-After`. Each says how many of
/// its fields are resident.
pub fn loading_router(loading: Arc<Loading>) -> Router {
    fn body(l: &Loading) -> serde_json::Value {
        let loaded = l.loaded.load(Ordering::Relaxed);
        serde_json::json!({
            "status": "loading",
            "problems": [format!("loading fields: {loaded} of {} resident", l.total)],
            "fields_loaded": loaded,
            "fields_total": l.total,
        })
    }
    let (a, b, c) = (loading.clone(), loading.clone(), loading);
    Router::new()
        .route(
            "/healthz",
            get(move || async move { Json(body(&a)).into_response() }),
        )
        .route(
            "/readyz",
            get(move || async move {
                (StatusCode::SERVICE_UNAVAILABLE, Json(body(&b))).into_response()
            }),
        )
        .fallback(move || async move {
            let loaded = c.loaded.load(Ordering::Relaxed);
            let err = ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!(
                    "loading fields: {loaded} of {} resident; retry when GET /readyz is 200",
                    c.total
                ),
            )
            .with_cause("loading");
            let mut resp = err.into_response();
            resp.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("5"));
            resp
        })
}

/// `GET /metrics`: Prometheus text.
async fn metrics(State(st): State<ServiceState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        st.metrics.render(st.queue_capacity(), &st.health_report()) + &pooled_gauge(&st),
    )
        .into_response()
}

/// `lfdrr_pooled_bytes`: output and staging buffers the fields' renderers keep for their next
/// render (a render's stay for reuse; a registration's are released when it ends).
fn pooled_gauge(st: &ServiceState) -> String {
    let bytes: u64 = st.fields.values().map(|(_, _, s)| s.pooled_bytes()).sum();
    format!(
        "# HELP lfdrr_pooled_bytes Output and staging buffers the renderers keep for their next \
         render.\n# TYPE lfdrr_pooled_bytes gauge\nlfdrr_pooled_bytes {bytes}\n"
    )
}

/// `GET /openapi.json`.
async fn openapi() -> Response {
    ([(header::CONTENT_TYPE, "application/json")], OPENAPI_JSON).into_response()
}

/// Cancels its token when dropped: a handler future dropped before it ends (past the request
/// timeout, or its connection seen closed) stops the registration it handed to the worker.
struct CancelOnDrop(Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

/// `POST /v1/register`: `lfdrr register` on loaded fields; answers `result.json`'s content
/// (200 also when it did not converge: `"converged": false` says so). The registration stops
/// within one evaluation once its request is dropped or past the request timeout.
async fn register(
    State(st): State<ServiceState>,
    peer: Option<axum::Extension<axum::extract::ConnectInfo<super::conn::Peer>>>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let req: RegisterRequest = parse_within(st.config.limits.max_register_body_bytes, body)?;
    let mut cancel = Cancel::new().with_deadline(Instant::now() + st.config.request_timeout);
    if let Some(axum::Extension(axum::extract::ConnectInfo(p))) = &peer {
        cancel = cancel.also_on(&p.closed, "its client closed the connection");
    }
    let field_of = |name: &str| {
        let (i, session, _) = lookup(&st, name)?;
        let meta = &session.meta;
        Ok((
            i,
            FieldRef {
                meta,
                has_ct: session.has_ct(),
            },
        ))
    };
    let (fields, checked) = req.check(
        field_of,
        &st.config.limits,
        &st.config.spectra,
        cancel.clone(),
    )?;
    let _guard = CancelOnDrop(cancel);
    let (tx, rx) = oneshot::channel();
    st.worker().submit_register(RegisterJob {
        fields,
        checked,
        reply: tx,
    })?;
    let result = rx.await.map_err(|_| {
        ApiError::unavailable("the GPU worker stopped before answering", 1)
            .with_cause(WORKER_STOPPED)
    })??;
    Ok(Json(result).into_response())
}
