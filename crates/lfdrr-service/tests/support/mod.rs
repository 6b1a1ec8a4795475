//! What the service's tests share: the phantom field (baked once per test process), a server
//! on its own runtime thread, an HTTP client and the requests the tests send.

// Each test binary uses some of what is here.
#![allow(dead_code, unused_imports)]

#[path = "../../../../tests/common/mod.rs"]
pub mod common;

pub use common::gpu;
pub use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
pub use lfdrr::geometry::Frame;
pub use lfdrr::geometry::{BeamGeometry, Detector, Pose};
pub use lfdrr::gpu::shaders::Sampling;
pub use lfdrr::gpu::GpuContext;
pub use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
pub use lfdrr::lightfield::layout::{DirGrid, DppConfig, DppLayout, Slab2ppConfig, Slab2ppLayout};
pub use lfdrr::lightfield::render::Renderers;
pub use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderedBy};
pub use lfdrr::physics::Quantity;
pub use lfdrr::render::raymarch::{GpuVolume, TexelFormat};
pub use lfdrr::request::Fallback;
pub use lfdrr::volume::phantom::Phantom;
pub use lfdrr::volume::Volume;
pub use lfdrr_service::{self as service, Limits, ServiceConfig, ServiceError, ServiceState};
pub use std::collections::HashMap;
pub use std::path::{Path, PathBuf};
pub use std::sync::atomic::Ordering;
pub use std::sync::OnceLock;
pub use std::time::{Duration, Instant};

/// Test detector: 64x64 pixels over the space's 200x200 mm field.
pub const PX: u32 = 64;
pub const DET: &str = r#"{"pixels":[64,64],"field_mm":[200,200]}"#;

pub fn space() -> ProjectionSpace {
    ProjectionSpace {
        field_mm: [200.0, 200.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    }
}

pub fn phantom() -> Volume {
    Phantom::thorax()
        .voxelize([48, 40, 48], [6.0, 5.0, 5.0], 1)
        .unwrap()
}

/// Opens `path` as field `name` for the GPU renderer ([`service::load_field_on`]).
pub fn load_field(
    ctx: &GpuContext,
    name: &str,
    path: &Path,
    ct: Option<&Volume>,
) -> Result<service::LoadedField, ServiceError> {
    let (dev, q, renderers) = (&ctx.device, &ctx.queue, Renderers::default());
    service::load_field_on(dev, q, name, path, ct, &renderers, DeviceChoice::Gpu)
}

/// The field (baked once per test process) and the phantom it was baked from.
pub fn field() -> &'static (PathBuf, Volume) {
    static FIELD: OnceLock<(PathBuf, Volume)> = OnceLock::new();
    FIELD.get_or_init(|| {
        let ctx = gpu();
        let vol = phantom();
        // The fixture lives as long as the process (a static): at most one stays behind.
        let dir = common::process_scratch("test-service");
        let path = dir.join("thorax.zarr");
        let t = Instant::now();
        bake_phantom(&ctx, &vol, &path, false);
        eprintln!(
            "baked {} in {:.1} s",
            path.display(),
            t.elapsed().as_secs_f64()
        );
        (path, vol)
    })
}

/// Bakes the tests' 2PP layout of `vol` at `path` in the reference frame about its centre, of
/// two materials (water and bone) when `two`.
pub fn bake_phantom(ctx: &GpuContext, vol: &Volume, path: &Path, two: bool) {
    let geo = BeamGeometry::reference(vol.center_mm());
    let layout = Slab2ppLayout::new(
        &space(),
        Slab2ppConfig {
            z_st_mm: 0.0,
            z_uv_mm: 150.0,
            st_step_mm: 8.0,
            uv_step_mm: 6.0,
        },
    )
    .unwrap();
    let (dev, q) = (&ctx.device, &ctx.queue);
    let gv = GpuVolume::upload(dev, q, vol, TexelFormat::R32Float).unwrap();
    let bone = lfdrr::render::DensityPart::Of(lfdrr::physics::Material::Bone);
    let bv = GpuVolume::upload_part(dev, q, vol, bone, TexelFormat::R32Float, true).unwrap();
    let baker = GpuBaker::<Slab2ppLayout>::new(dev, Sampling::Manual).unwrap();
    let frame = Frame::of(&geo);
    let mut ct = BakeCt::new(vol, &gv, &frame);
    if two {
        ct = ct.with_bone(&bv);
    }
    bake(dev, q, &baker, &ct, &layout, path, &BakeOptions::default()).unwrap();
}

/// A server running on its own tokio runtime thread, stopped on drop.
pub struct Server {
    pub base: String,
    pub state: ServiceState,
    pub stop: Option<tokio::sync::oneshot::Sender<()>>,
    pub done: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl Server {
    pub fn start(ctx: &GpuContext, with_ct: bool, config: ServiceConfig) -> Server {
        let (path, vol) = field();
        let f = load_field(ctx, "thorax", path, with_ct.then_some(vol)).unwrap();
        Server::start_with(ctx, vec![f], config)
    }

    /// A server of `fields`.
    pub fn start_with(
        ctx: &GpuContext,
        fields: Vec<service::LoadedField>,
        config: ServiceConfig,
    ) -> Server {
        let state = ServiceState::start(
            ctx.device.clone(),
            ctx.queue.clone(),
            ctx.adapter_line(),
            fields,
            config,
        )
        .unwrap();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let st = state.clone();
        let done = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()?;
            rt.block_on(async move {
                let l = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
                addr_tx.send(l.local_addr()?).unwrap();
                service::serve(l, st, async {
                    let _ = stop_rx.await;
                })
                .await
            })
        });
        let addr = addr_rx.recv_timeout(Duration::from_secs(30)).unwrap();
        Server {
            base: format!("http://{addr}"),
            state,
            stop: Some(stop_tx),
            done: Some(done),
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub fn begin_stop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }

    /// Stops the server and returns what `serve` returned.
    pub fn stop(mut self) -> std::io::Result<()> {
        self.begin_stop();
        self.done.take().unwrap().join().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.begin_stop();
        if let Some(d) = self.done.take() {
            let _ = d.join();
        }
    }
}

pub fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(300)))
        .build()
        .into()
}

pub struct Reply {
    pub status: u16,
    pub headers: HashMap<String, String>,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn header(&self, k: &str) -> &str {
        self.headers
            .get(k)
            .map(String::as_str)
            .unwrap_or_else(|| panic!("no header {k} in {:?}", self.headers))
    }
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
    /// The refusal's message, checking the JSON error body matches the status.
    pub fn error(&self) -> String {
        let j = self.json();
        assert_eq!(j["status"].as_u64(), Some(self.status as u64), "{j}");
        j["error"].as_str().unwrap().to_string()
    }
    pub fn f32s(&self) -> Vec<f32> {
        bytemuck::pod_collect_to_vec(&self.body)
    }
}

pub fn read(resp: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Reply {
    let mut resp = resp.expect("HTTP exchange");
    let headers = resp
        .headers()
        .iter()
        .map(|(k, v)| (k.as_str().to_string(), v.to_str().unwrap_or("").to_string()))
        .collect();
    let status = resp.status().as_u16();
    let body = resp
        .body_mut()
        .with_config()
        .limit(1 << 30)
        .read_to_vec()
        .unwrap();
    Reply {
        status,
        headers,
        body,
    }
}

pub fn post(a: &ureq::Agent, url: &str, body: &str) -> Reply {
    read(
        a.post(url)
            .header("content-type", "application/json")
            .send(body),
    )
}

pub fn get(a: &ureq::Agent, url: &str) -> Reply {
    read(a.get(url).call())
}

pub fn pose_json(p: &Pose) -> String {
    let [rx, ry, rz] = p.rotation_deg;
    let [tx, ty, tz] = p.translation_mm;
    serde_json::to_string(&[rx, ry, rz, tx, ty, tz]).unwrap()
}

/// `lfdrr render --lf PATH ARGS --out OUT` on the service tests' detector (64² over 200 mm), as
/// the bytes it wrote.
pub fn cli_render(path: &Path, args: &[&str], out: &Path) -> Vec<u8> {
    let st = common::lfdrr()
        .arg("render")
        .arg("--lf")
        .arg(path)
        .args(["--pixels", "64", "--field", "200"])
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    std::fs::read(out).unwrap()
}

/// [`cli_render`] of `pose` on `device`, WEPL as NPY: what a CLI user gets for the service's
/// `/v1/drr` of the pose ([`drr_npy_body`]).
pub fn cli_npy(path: &Path, device: &str, pose: &Pose, out: &Path) -> Vec<u8> {
    let pose = pose.to_string();
    let args = ["--device", device, "--quantity", "wepl", "--pose", &pose];
    cli_render(path, &args, out)
}

/// The `/v1/drr` body for field `name` at `pose` on the tests' detector, NPY of WEPL.
pub fn drr_npy_body(name: &str, pose: &Pose) -> String {
    format!(
        r#"{{"field":"{name}","pose":{},"detector":{DET},"format":"npy","quantity":"wepl"}}"#,
        pose_json(pose)
    )
}

pub fn drr_body(p: &Pose, extra: &str) -> String {
    format!(
        r#"{{"field":"thorax","pose":{},"detector":{DET}{extra}}}"#,
        pose_json(p)
    )
}

/// The field at `path` on the GPU renderer of `ctx` (with `ct`: for the fallback).
pub fn gpu_session(ctx: &GpuContext, path: &Path, ct: Option<&Volume>) -> FieldSession {
    FieldSession::open(
        &ctx.device,
        &ctx.queue,
        path,
        ct,
        &Renderers::default(),
        DeviceChoice::Gpu,
    )
    .unwrap()
}

/// The geometry the service builds for the test detector.
pub fn geo_64() -> BeamGeometry {
    let (path, _) = field();
    let meta = lfdrr::lightfield::field::read_common_meta(path).unwrap();
    let mut g = BeamGeometry::reference(glam::DVec3::from_array(meta.frame.isocenter_mm));
    g.detector = Detector::from_field(PX, PX, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    g
}

/// The fallback a test's `raymarch` flag asks for.
pub fn fallback_of(raymarch: bool) -> Fallback {
    if raymarch {
        Fallback::Raymarch
    } else {
        Fallback::Refuse
    }
}

/// The images a direct `FieldSession::render` gives, with the quantity applied as the CLI does.
pub fn direct(
    session: &FieldSession,
    ctx: &GpuContext,
    geo: &BeamGeometry,
    poses: &[Pose],
    fallback: bool,
    q: Quantity,
    mu: f64,
) -> (Vec<f32>, Vec<RenderedBy>) {
    let (mut img, how) = session
        .render(&ctx.device, &ctx.queue, geo, poses, fallback_of(fallback))
        .unwrap();
    q.apply(&mut img, mu as f32);
    (img, how)
}

pub fn random_poses(n: usize, seed: u64) -> Vec<Pose> {
    let mut rng = SplitMix(seed);
    (0..n).map(|_| space().sample_pose(&mut rng)).collect()
}

pub fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Polls `/healthz` until it answers `status` (at most 30 s) and returns that reply.
pub fn healthz_until(srv: &Server, status: u16) -> Reply {
    let a = agent();
    let t = Instant::now();
    loop {
        let r = get(&a, &srv.url("/healthz"));
        if r.status == status || t.elapsed() > Duration::from_secs(30) {
            return r;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The value of an unlabelled (or fully labelled) sample line `name` in Prometheus text.
pub fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no metric {name} in\n{text}"))
}

/// Opens a connection and sends a `/v1/drr` request whose body never completes (a stuck
/// client): the request stays in flight.
pub fn stuck_request(srv: &Server) -> std::net::TcpStream {
    use std::io::Write;
    let addr = srv.base.trim_start_matches("http://");
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(
        s,
        "POST /v1/drr HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: 1000\r\n\r\n{{\"field\":"
    )
    .unwrap();
    s.flush().unwrap();
    s
}

/// Waits (at most 10 s) until the worker has abandoned a job and is idle: a job whose request
/// went away is stopped within one submission or evaluation. Waited for, not timed: a render
/// behind it on a loaded machine may take a while itself.
pub fn wait_until_abandoned(srv: &Server, what: &str) -> Duration {
    let free = Instant::now();
    let busy = || srv.state.metrics.worker_busy.load(Ordering::SeqCst) != 0;
    while srv.state.metrics.abandoned() < 1 || busy() {
        assert!(
            free.elapsed() < Duration::from_secs(10),
            "the worker still works on {what} for nobody"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    free.elapsed()
}

/// Waits (at most 60 s) until the GPU worker is busy: a job it was given has started.
pub fn wait_until_worker_busy(srv: &Server) {
    let t = Instant::now();
    while srv.state.metrics.worker_busy.load(Ordering::SeqCst) == 0 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "the worker never started"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}
