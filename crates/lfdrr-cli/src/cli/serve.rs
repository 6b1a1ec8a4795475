//! `lfdrr serve`: load the fields (and CTs) onto one GPU device, then serve DRRs over HTTP until
//! SIGTERM or Ctrl-C, finishing in-flight and queued requests (for at most `--drain-timeout`)
//! before exiting 0.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;

use lfdrr::lightfield::session::DeviceChoice;
use lfdrr::volume::Volume;
use lfdrr_service::{self as service, Limits, ServiceConfig, ServiceState};

#[derive(Args)]
pub struct ServeArgs {
    /// A baked light field to serve: PATH (named by its file stem, `chest.zarr` -> `chest`) or
    /// NAME=PATH. Repeat for several fields; all are uploaded at start.
    #[arg(
        long = "light-field",
        visible_alias = "lf",
        required = true,
        value_name = "[NAME=]PATH"
    )]
    fields: Vec<String>,
    /// A CT the fields were baked from (repeatable): each field is checked against the CT whose
    /// content hash it pins (refused when none matches) and can then ray-march poses outside
    /// its space for requests that ask `"fallback": "raymarch"`.
    #[arg(long)]
    ct: Vec<PathBuf>,
    #[command(flatten)]
    hu_table: super::HuTableArgs,
    /// With --ct: how each HU splits into bone, as `lfdrr bake --bone-fraction` split it for
    /// the two-material fields: `default` or a CSV file of `hu,bone_fraction` rows (a field of
    /// two materials baked with another curve refuses the CT).
    #[arg(
        long = "bone-fraction",
        value_name = "default|FILE.csv",
        default_value = "default"
    )]
    bone_fraction: String,
    /// Where the fields are rendered: `auto` (the native CPU renderer when the GPU adapter is
    /// itself a CPU, e.g. lavapipe; the GPU otherwise), `gpu` (uploaded, the WGSL renderer) or
    /// `cpu` (host memory). `GET /v1/fields` says which (`renderer`). The ray-march fallback
    /// and the registration's ray-march run on the adapter.
    #[arg(long, default_value = "auto", value_parser = |s: &str| s.parse::<DeviceChoice>())]
    device: DeviceChoice,
    /// Address to listen on. Loopback by default; another address should come with
    /// --token-file.
    #[arg(long, default_value = "127.0.0.1:8765")]
    listen: SocketAddr,
    /// A host name requests may name in `Host` besides the loopback names and the listening
    /// address (repeatable; `*` allows any). Others get 421: a web page that rebinds its own
    /// name to this machine cannot read the service.
    #[arg(long, value_name = "NAME")]
    allow_host: Vec<String>,
    /// A file holding a bearer token (its first line) that every request but `GET /healthz`
    /// and `GET /readyz` must send as `Authorization: Bearer TOKEN`; others get 401.
    #[arg(long, value_name = "PATH")]
    token_file: Option<PathBuf>,
    /// Most pixels (cols x rows) of one DRR; larger requests get 422.
    #[arg(long, default_value_t = Limits::default().max_pixels)]
    max_pixels: u64,
    /// Most poses of one batch request; more get 413.
    #[arg(long, default_value_t = Limits::default().max_batch)]
    max_batch: usize,
    /// Most pixels of one batch request in all (poses x cols x rows); more get 413.
    #[arg(long, default_value_t = Limits::default().max_batch_pixels)]
    max_batch_pixels: u64,
    /// Largest request body (e.g. 1MiB); larger get 413.
    #[arg(long, default_value = "1MiB")]
    max_body: String,
    /// Largest `POST /v1/register` body (it carries the X-rays, base64); larger get 413.
    #[arg(long, default_value = "64MiB")]
    max_register_body: String,
    /// Nelder-Mead iterations of each run (a level restarts up to 6 times) a `/v1/register`
    /// request may ask for.
    #[arg(long, default_value_t = Limits::default().max_register_iters)]
    max_register_iters: u64,
    /// DRRs one `/v1/register` request may render: its default budget and the most its
    /// `max_drrs` may ask (a registration that spends it answers its best pose so far).
    #[arg(long, default_value_t = Limits::default().max_register_drrs)]
    max_register_drrs: u64,
    /// Requests handled at once (reading, queued, rendering or sending); more get 503.
    #[arg(long, default_value_t = ServiceConfig::default().max_in_flight)]
    max_in_flight: usize,
    /// Bytes of request bodies in flight at once (e.g. 256MiB); a request that would pass it
    /// gets 503 before its body is read.
    #[arg(long, default_value = "256MiB")]
    max_in_flight_body: String,
    /// Jobs (renders and registrations) waiting for the GPU worker at most; beyond it requests
    /// get 503 with Retry-After.
    #[arg(long, default_value_t = ServiceConfig::default().queue_capacity)]
    queue: usize,
    /// Most poses the GPU worker renders in one submission when it batches queued requests.
    #[arg(long, default_value_t = ServiceConfig::default().max_submission_poses)]
    submission_poses: usize,
    /// Most output pixels the worker renders in one submission when it batches requests (4
    /// bytes each on the device, in the staging copy and on the host).
    #[arg(long, default_value_t = ServiceConfig::default().max_submission_pixels)]
    submission_pixels: u64,
    /// Ray-march step of the fallback, voxels (the same default as `lfdrr render`).
    #[arg(long, default_value_t = lfdrr::render::raymarch::STEP_DEFAULT_VOX)]
    step: f32,
    /// Show each field's path on this machine in `GET /v1/fields` (hidden by default).
    #[arg(long)]
    expose_paths: bool,
    /// Seconds a request may take before it is answered 503 (`cause: request-timeout`).
    #[arg(long, value_name = "SECONDS", default_value_t = ServiceConfig::default().request_timeout.as_secs_f64())]
    request_timeout: f64,
    /// Seconds a shutdown (SIGTERM, Ctrl-C) waits for in-flight requests and queued jobs
    /// before exiting anyway.
    #[arg(long, value_name = "SECONDS", default_value_t = ServiceConfig::default().drain_timeout.as_secs_f64())]
    drain_timeout: f64,
    /// A connection waiting for a request that sends nothing for this long is closed.
    #[arg(long, value_name = "SECONDS", default_value_t = ServiceConfig::default().read_timeout.as_secs_f64())]
    read_timeout: f64,
    /// A connection whose client takes none of its response for this long is closed.
    #[arg(long, value_name = "SECONDS", default_value_t = ServiceConfig::default().write_timeout.as_secs_f64())]
    write_timeout: f64,
    /// A tube spectrum a request may name (besides the built-ins 70kvp and 120kvp), a CSV file
    /// of `energy_kev,fluence` rows named by its file stem; repeatable. Requests may also give
    /// a spectrum inline. Fields baked with --materials water,bone render it.
    #[arg(long = "spectrum", value_name = "FILE.csv")]
    spectra: Vec<PathBuf>,
}

/// A positive number of seconds from flag `name`.
fn seconds(name: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("{name} {s}: must be a positive number of seconds"))
}

/// `NAME=PATH` or `PATH` (named by its stem).
fn field_spec(s: &str) -> (String, PathBuf) {
    match s.split_once('=') {
        Some((n, p)) if !n.is_empty() && !n.contains('/') => (n.to_string(), PathBuf::from(p)),
        _ => {
            let p = PathBuf::from(s);
            (service::name_from_path(&p), p)
        }
    }
}

pub fn run(a: ServeArgs) -> Result<()> {
    let max_body = super::field::parse_bytes(&a.max_body).context("--max-body")?;
    anyhow::ensure!(a.queue >= 1, "--queue must be at least 1");
    anyhow::ensure!(a.max_batch >= 1, "--max-batch must be at least 1");
    anyhow::ensure!(
        a.step.is_finite() && a.step > 0.0,
        "--step must be > 0 voxels"
    );
    let token = a.token_file.as_deref().map(read_token).transpose()?;
    let spectra = (a.spectra.iter())
        .map(|p| -> Result<lfdrr::physics::Spectrum> {
            let mut s = lfdrr::physics::Spectrum::parse(&p.display().to_string())?;
            s.name = service::name_from_path(p);
            Ok(s)
        })
        .collect::<Result<Vec<_>>>()?;
    let config = ServiceConfig {
        spectra,
        limits: Limits {
            max_pixels: a.max_pixels,
            max_batch: a.max_batch,
            max_batch_pixels: a.max_batch_pixels,
            max_body_bytes: usize::try_from(max_body).context("--max-body")?,
            max_register_body_bytes: usize::try_from(
                super::field::parse_bytes(&a.max_register_body).context("--max-register-body")?,
            )
            .context("--max-register-body")?,
            max_register_iters: a.max_register_iters,
            max_register_drrs: a.max_register_drrs,
        },
        queue_capacity: a.queue,
        max_in_flight: a.max_in_flight.max(1),
        max_in_flight_body_bytes: super::field::parse_bytes(&a.max_in_flight_body)
            .context("--max-in-flight-body")?,
        max_submission_poses: a.submission_poses.max(1),
        max_submission_pixels: a.submission_pixels.max(1),
        step_vox: a.step,
        expose_paths: a.expose_paths,
        request_timeout: seconds("--request-timeout", a.request_timeout)?,
        drain_timeout: seconds("--drain-timeout", a.drain_timeout)?,
        read_timeout: seconds("--read-timeout", a.read_timeout)?,
        write_timeout: seconds("--write-timeout", a.write_timeout)?,
        access: service::access::Access {
            allowed_hosts: a.allow_host.clone(),
            token,
        },
    };
    let specs: Vec<(String, PathBuf)> = a.fields.iter().map(|s| field_spec(s)).collect();
    for (name, _) in &specs {
        service::check_name(name)?;
    }
    if !a.listen.ip().is_loopback() && config.access.token.is_none() {
        tracing::warn!(
            "listening on {} (not loopback) without --token-file: anyone who reaches this \
             address can render from the fields and occupy the GPU",
            a.listen
        );
    }

    // Listening from here on: while the CTs and fields load, /healthz is 200 `loading` and
    // /readyz 503 (a load balancer sends nothing yet); then the service takes the socket over.
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("lfdrr-http")
        .build()
        .context("tokio runtime")?;
    let socket = std::net::TcpListener::bind(a.listen)
        .with_context(|| format!("cannot listen on {}", a.listen))?;
    socket.set_nonblocking(true).context("listener")?;
    tracing::info!(
        "listening on {}; loading {} field(s): GET /readyz is 503 until they are resident",
        socket.local_addr().context("listener")?,
        specs.len()
    );
    let loading = Arc::new(service::Loading {
        total: specs.len(),
        ..Default::default()
    });
    let (stop_loading, loading_server) = serve_loading(&rt, &socket, loading.clone())?;

    let state = load_service(&a, &specs, config, &loading)?;
    let _ = stop_loading.send(());
    if let Ok(Err(e)) = rt.block_on(loading_server) {
        tracing::warn!("the loading-phase listener ended with {e}");
    }
    let served = rt.block_on(async move {
        let listener = tokio::net::TcpListener::from_std(socket)?;
        tracing::info!(
            "serving {} field(s) on http://{} (POST /v1/drr, /v1/drr/batch; GET /v1/fields, /healthz, /readyz, /metrics, /openapi.json)",
            state.fields.len(),
            listener.local_addr()?
        );
        service::serve(listener, state, shutdown_signal()).await?;
        anyhow::Ok(())
    });
    // Past the drain deadline, connections or encodings still running are abandoned: the
    // runtime does not wait for them.
    rt.shutdown_timeout(Duration::from_millis(500));
    served
}

/// Serves [`service::loading_router`] on a clone of `socket` until told to stop.
#[allow(clippy::type_complexity)]
fn serve_loading(
    rt: &tokio::runtime::Runtime,
    socket: &std::net::TcpListener,
    loading: Arc<service::Loading>,
) -> Result<(
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<std::io::Result<()>>,
)> {
    let early = socket.try_clone().context("listener")?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = rt.spawn(async move {
        let listener = tokio::net::TcpListener::from_std(early)?;
        service::serve_loading(listener, loading, async {
            let _ = stop_rx.await;
        })
        .await
    });
    Ok((stop_tx, server))
}

/// Loads the CTs and uploads the fields (counting them in `loading`), then starts the service.
fn load_service(
    a: &ServeArgs,
    specs: &[(String, PathBuf)],
    config: ServiceConfig,
    loading: &service::Loading,
) -> Result<ServiceState> {
    let bone_fraction = lfdrr::physics::BoneFraction::parse(&a.bone_fraction)?;
    let cts: Vec<(PathBuf, Volume)> =
        a.ct.iter()
            .map(|p| {
                let t = Instant::now();
                let v = a
                    .hu_table
                    .load(p)?
                    .with_bone_fraction(bone_fraction.clone());
                tracing::info!(
                    "CT {} ({:?} voxels) loaded in {:.2} s",
                    p.display(),
                    v.dims,
                    t.elapsed().as_secs_f64()
                );
                Ok((p.clone(), v))
            })
            .collect::<Result<_>>()?;
    let hashes: Vec<String> = cts.iter().map(|(_, v)| v.content_hash()).collect();

    let ctx = super::gpu()?;
    let adapter = ctx.adapter_line();
    tracing::info!("adapter: {adapter}");
    let renderers = lfdrr::lightfield::render::Renderers::default();
    let mut loaded = Vec::new();
    for (i, (name, path)) in specs.iter().enumerate() {
        tracing::info!(
            "loading field {}/{}: `{name}` from {}",
            i + 1,
            specs.len(),
            path.display()
        );
        let ct = if cts.is_empty() {
            None
        } else {
            let meta = lfdrr::lightfield::field::read_common_meta(path)
                .with_context(|| format!("field `{name}`"))?;
            match hashes.iter().position(|h| *h == meta.ct.content_hash) {
                Some(k) => Some(&cts[k].1),
                None => anyhow::bail!(
                    "field `{name}` ({}) was baked from a CT with content hash {}, but none of the CTs given \
                     matches ({}): give its CT, or re-bake the field",
                    path.display(),
                    meta.ct.content_hash,
                    cts.iter()
                        .zip(&hashes)
                        .map(|((p, _), h)| format!("{} -> {h}", p.display()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }
        };
        loaded.push(service::load_field_on(
            &ctx.device,
            &ctx.queue,
            name,
            path,
            ct,
            &renderers,
            a.device,
        )?);
        loading
            .loaded
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
    drop(cts);
    Ok(ServiceState::start(
        ctx.device.clone(),
        ctx.queue.clone(),
        adapter,
        loaded,
        config,
    )?)
}

/// Resolves on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!("cannot listen for Ctrl-C: {e}");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::error!("cannot listen for SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("Ctrl-C"),
        _ = term => tracing::info!("SIGTERM"),
    }
}

/// The token of `--token-file`: its first line, trimmed; refused when empty.
fn read_token(path: &std::path::Path) -> Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--token-file {}", path.display()))?;
    let token = text.lines().next().unwrap_or("").trim().to_string();
    anyhow::ensure!(
        !token.is_empty(),
        "--token-file {}: the first line is empty (it holds the bearer token)",
        path.display()
    );
    Ok(token)
}
