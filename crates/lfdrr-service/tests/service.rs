//! The DRR service end to end on a small phantom field baked here: every endpoint, the
//! bad-request matrix (each status and message), bitwise identity with a direct
//! `FieldSession::render` and with `lfdrr render --lf`, the ray-march fallback, concurrent
//! clients, the 503 path of a full queue, graceful shutdown (in-flight requests complete), the
//! start-up refusals, and `lfdrr serve` exiting 0 on SIGTERM. Servers bind 127.0.0.1:0.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use common::gpu;
use lfdrr::geometry::space::{ProjectionSpace, SplitMix};
use lfdrr::geometry::Frame;
use lfdrr::geometry::{BeamGeometry, Detector, Pose};
use lfdrr::gpu::shaders::Sampling;
use lfdrr::gpu::GpuContext;
use lfdrr::lightfield::bake::{bake, BakeCt, BakeOptions, GpuBaker};
use lfdrr::lightfield::layout::{DirGrid, DppConfig, DppLayout, Slab2ppConfig, Slab2ppLayout};
use lfdrr::lightfield::render::Renderers;
use lfdrr::lightfield::session::{DeviceChoice, FieldSession, RenderedBy};
use lfdrr::physics::Quantity;
use lfdrr::render::raymarch::{GpuVolume, TexelFormat};
use lfdrr::request::Fallback;
use lfdrr::volume::phantom::Phantom;
use lfdrr::volume::Volume;
use lfdrr_service::{self as service, Limits, ServiceConfig, ServiceError, ServiceState};

/// Test detector: 64x64 pixels over the space's 200x200 mm field.
const PX: u32 = 64;
const DET: &str = r#"{"pixels":[64,64],"field_mm":[200,200]}"#;

fn space() -> ProjectionSpace {
    ProjectionSpace {
        field_mm: [200.0, 200.0],
        d_si_mm: 1000.0,
        pd_max_mm: [10.0, 10.0, 10.0],
        tau_deg: 5.0,
    }
}

fn phantom() -> Volume {
    Phantom::thorax()
        .voxelize([48, 40, 48], [6.0, 5.0, 5.0], 1)
        .unwrap()
}

/// The field (baked once per test process) and the phantom it was baked from.
fn field() -> &'static (PathBuf, Volume) {
    static FIELD: OnceLock<(PathBuf, Volume)> = OnceLock::new();
    FIELD.get_or_init(|| {
        let ctx = gpu();
        let vol = phantom();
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
        // The fixture lives as long as the process (a static): at most one stays behind.
        let dir = common::process_scratch("test-service");
        let path = dir.join("thorax.zarr");
        let gv = GpuVolume::upload(&ctx.device, &ctx.queue, &vol, TexelFormat::R32Float).unwrap();
        let baker = GpuBaker::<Slab2ppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
        let t = Instant::now();
        bake(
            &ctx.device,
            &ctx.queue,
            &baker,
            &BakeCt::new(&vol, &gv, &Frame::of(&geo)),
            &layout,
            &path,
            &BakeOptions::default(),
        )
        .unwrap();
        eprintln!(
            "baked {} samples into {} in {:.1} s",
            layout.total_samples,
            path.display(),
            t.elapsed().as_secs_f64()
        );
        (path, vol)
    })
}

/// A server running on its own tokio runtime thread, stopped on drop.
struct Server {
    base: String,
    state: ServiceState,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    done: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl Server {
    fn start(ctx: &GpuContext, with_ct: bool, config: ServiceConfig) -> Server {
        let (path, vol) = field();
        let f = service::load_field(
            &ctx.device,
            &ctx.queue,
            "thorax",
            path,
            with_ct.then_some(vol),
        )
        .unwrap();
        Server::start_with(ctx, vec![f], config)
    }

    /// A server of `fields`.
    fn start_with(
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

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    fn begin_stop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }

    /// Stops the server and returns what `serve` returned.
    fn stop(mut self) -> std::io::Result<()> {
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

fn agent() -> ureq::Agent {
    ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(300)))
        .build()
        .into()
}

struct Reply {
    status: u16,
    headers: HashMap<String, String>,
    body: Vec<u8>,
}

impl Reply {
    fn header(&self, k: &str) -> &str {
        self.headers
            .get(k)
            .map(String::as_str)
            .unwrap_or_else(|| panic!("no header {k} in {:?}", self.headers))
    }
    fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
    /// The refusal's message, checking the JSON error body matches the status.
    fn error(&self) -> String {
        let j = self.json();
        assert_eq!(j["status"].as_u64(), Some(self.status as u64), "{j}");
        j["error"].as_str().unwrap().to_string()
    }
    fn f32s(&self) -> Vec<f32> {
        bytemuck::pod_collect_to_vec(&self.body)
    }
}

fn read(resp: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Reply {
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

fn post(a: &ureq::Agent, url: &str, body: &str) -> Reply {
    read(
        a.post(url)
            .header("content-type", "application/json")
            .send(body),
    )
}

fn get(a: &ureq::Agent, url: &str) -> Reply {
    read(a.get(url).call())
}

fn pose_json(p: &Pose) -> String {
    let [rx, ry, rz] = p.rotation_deg;
    let [tx, ty, tz] = p.translation_mm;
    serde_json::to_string(&[rx, ry, rz, tx, ty, tz]).unwrap()
}

/// `lfdrr render --lf PATH ARGS --out OUT` on the service tests' detector (64² over 200 mm), as
/// the bytes it wrote.
fn cli_render(path: &Path, args: &[&str], out: &Path) -> Vec<u8> {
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
fn cli_npy(path: &Path, device: &str, pose: &Pose, out: &Path) -> Vec<u8> {
    let pose = pose.to_string();
    let args = ["--device", device, "--quantity", "wepl", "--pose", &pose];
    cli_render(path, &args, out)
}

/// The `/v1/drr` body for field `name` at `pose` on the tests' detector, NPY of WEPL.
fn drr_npy_body(name: &str, pose: &Pose) -> String {
    format!(
        r#"{{"field":"{name}","pose":{},"detector":{DET},"format":"npy","quantity":"wepl"}}"#,
        pose_json(pose)
    )
}

fn drr_body(p: &Pose, extra: &str) -> String {
    format!(
        r#"{{"field":"thorax","pose":{},"detector":{DET}{extra}}}"#,
        pose_json(p)
    )
}

/// The field at `path` on the GPU renderer of `ctx` (with `ct`: for the fallback).
fn gpu_session(ctx: &GpuContext, path: &Path, ct: Option<&Volume>) -> FieldSession {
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
fn geo_64() -> BeamGeometry {
    let (path, _) = field();
    let meta = lfdrr::lightfield::field::read_common_meta(path).unwrap();
    let mut g = BeamGeometry::reference(glam::DVec3::from_array(meta.frame.isocenter_mm));
    g.detector = Detector::from_field(PX, PX, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    g
}

/// The fallback a test's `raymarch` flag asks for.
fn fallback_of(raymarch: bool) -> Fallback {
    if raymarch {
        Fallback::Raymarch
    } else {
        Fallback::Refuse
    }
}

/// The images a direct `FieldSession::render` gives, with the quantity applied as the CLI does.
fn direct(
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

fn random_poses(n: usize, seed: u64) -> Vec<Pose> {
    let mut rng = SplitMix(seed);
    (0..n).map(|_| space().sample_pose(&mut rng)).collect()
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

#[test]
fn every_endpoint_answers_and_images_match_a_direct_render() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let (path, _) = field();
    let session = gpu_session(&ctx, path, None);
    let geo = geo_64();

    let h = get(&a, &srv.url("/healthz"));
    assert_eq!(h.status, 200);
    let hj = h.json();
    assert_eq!(hj["status"], "ok");
    assert_eq!(hj["fields"][0], "thorax");
    assert!(hj["adapter"].as_str().unwrap().len() > 3, "{hj}");

    let f = get(&a, &srv.url("/v1/fields"));
    assert_eq!(f.status, 200);
    let fj = f.json();
    let info = &fj["fields"][0];
    assert_eq!(info["name"], "thorax");
    assert_eq!(info["parameterization"], "2pp");
    assert_eq!(info["space"]["tau_deg"], 5.0);
    assert_eq!(info["samples"].as_u64(), Some(session.total_samples));
    assert_eq!(
        info["bytes_on_device"].as_u64(),
        Some(session.device_bytes())
    );
    assert!(info["bytes_on_disk"].as_u64().unwrap() > 0);
    assert_eq!(info["ct_hash"], session.meta.ct.content_hash.as_str());
    assert_eq!(info["has_ct"], false);
    let estimate = info["error_estimate"].as_str().unwrap().to_string();
    assert!(estimate.starts_with("eps1-mean-dev-mm="), "{estimate}");
    // The server's paths are not shown unless asked for (`--expose-paths`).
    assert!(info.get("path").is_none(), "{info}");

    let o = get(&a, &srv.url("/openapi.json"));
    assert_eq!(o.status, 200);
    let oj = o.json();
    assert!(oj["openapi"].as_str().unwrap().starts_with("3."));
    for p in [
        "/v1/drr",
        "/v1/drr/batch",
        "/v1/fields",
        "/healthz",
        "/metrics",
        "/openapi.json",
    ] {
        assert!(oj["paths"].get(p).is_some(), "openapi lacks {p}");
    }

    // One pose in every format and quantity: the same bytes as the direct render.
    let pose = Pose::new([2.0, -1.5, 3.0], [4.0, -7.5, 6.0]);
    for (q, qname, mu) in [
        (Quantity::LineIntegral, None, 0.02),
        (Quantity::Wepl, Some("wepl"), 0.02),
        (Quantity::Intensity, Some("intensity"), 0.031),
    ] {
        let (want, how) = direct(&session, &ctx, &geo, &[pose], false, q, mu);
        assert_eq!(how, vec![RenderedBy::LightField]);
        let extra = |fmt: &str| {
            let mut s = format!(r#","format":"{fmt}""#);
            if let Some(n) = qname {
                s += &format!(r#","quantity":"{n}","mu_water":{mu}"#);
            }
            s
        };
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("f32")));
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(r.header("x-width"), "64");
        assert_eq!(r.header("x-height"), "64");
        assert_eq!(r.header("x-dtype"), "float32");
        assert_eq!(r.header("x-method"), "lightfield-2pp");
        assert_eq!(r.header("x-quantity"), q.name());
        assert_eq!(r.header("x-error-estimate"), estimate);
        assert_eq!(r.header("content-type"), "application/octet-stream");
        assert!(
            same_bits(&r.f32s(), &want),
            "{qname:?}: f32 differs from the direct render"
        );
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("npy")));
        assert_eq!(r.status, 200);
        assert_eq!(r.body, lfdrr::output::npy_bytes(&want, &[64, 64]));
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("exr")));
        assert_eq!(r.status, 200);
        assert_eq!(r.header("content-type"), "image/x-exr");
        assert_eq!(r.body, lfdrr::output::exr_bytes(&want, 64, 64).unwrap());
        let r = post(&a, &srv.url("/v1/drr"), &drr_body(&pose, &extra("png")));
        assert_eq!(r.status, 200);
        assert_eq!(r.header("x-dtype"), "uint16");
        assert_eq!(r.header("content-type"), "image/png");
        assert!(r.header("x-window").contains(','));
        assert_eq!(r.body, lfdrr::output::png_bytes(&want, 64, 64, None));
    }

    // The default detector is the reference one: 512x512 over 200x200 mm at SID 1600.
    let r = post(
        &a,
        &srv.url("/v1/drr"),
        &format!(
            r#"{{"field":"thorax","pose":{},"format":"f32"}}"#,
            pose_json(&pose)
        ),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!((r.header("x-width"), r.header("x-height")), ("512", "512"));
    let mut g512 = geo;
    g512.detector = Detector::from_field(512, 512, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let (want, _) = direct(
        &session,
        &ctx,
        &g512,
        &[pose],
        false,
        Quantity::LineIntegral,
        0.02,
    );
    assert!(same_bits(&r.f32s(), &want));

    // A batch: one contiguous array, npy [n, rows, cols] or raw f32.
    let poses = random_poses(7, 11);
    let list = serde_json::to_string(
        &poses
            .iter()
            .map(|p| serde_json::from_str::<serde_json::Value>(&pose_json(p)).unwrap())
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let (want, _) = direct(&session, &ctx, &geo, &poses, false, Quantity::Wepl, 0.02);
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(r#"{{"field":"thorax","poses":{list},"quantity":"wepl","detector":{DET}}}"#),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("x-count"), "7");
    assert_eq!(r.header("content-type"), "application/x-npy");
    assert_eq!(r.header("x-method"), ["lightfield-2pp"; 7].join(","));
    assert_eq!(r.body, lfdrr::output::npy_bytes(&want, &[7, 64, 64]));
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(
            r#"{{"field":"thorax","poses":{list},"quantity":"wepl","detector":{DET},"format":"f32"}}"#
        ),
    );
    assert_eq!(r.status, 200);
    assert!(same_bits(&r.f32s(), &want));

    // Metrics: Prometheus text with what was just served.
    let m = get(&a, &srv.url("/metrics"));
    assert_eq!(m.status, 200);
    assert!(m.header("content-type").starts_with("text/plain"));
    let text = String::from_utf8(m.body).unwrap();
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"/v1/drr\",status=\"200\"} 13"),
        "{text}"
    );
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"/v1/drr/batch\",status=\"200\"} 2"),
        "{text}"
    );
    assert!(
        text.contains(
            "lfdrr_http_request_duration_seconds_bucket{endpoint=\"/v1/drr\",le=\"+Inf\"} 13"
        ),
        "{text}"
    );
    assert!(
        text.contains("lfdrr_gpu_submission_seconds_count"),
        "{text}"
    );
    assert!(text.contains("lfdrr_gpu_poses_total 27"), "{text}");
    assert!(text.contains("lfdrr_queue_depth 0"), "{text}");
    assert!(text.contains("lfdrr_queue_capacity 64"), "{text}");
    srv.stop().unwrap();
}

#[test]
fn service_bytes_equal_the_cli_render_bitwise() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let (path, _) = field();
    let dir = path.parent().unwrap().join("cli");
    std::fs::create_dir_all(&dir).unwrap();
    let cli = |args: &[&str], out: &Path| cli_render(path, args, out);
    let pose = Pose::new([-3.0, 2.25, 1.0], [-8.0, 5.5, -9.0]);
    for (q, mu) in [
        ("line-integral", "0.02"),
        ("intensity", "0.027"),
        ("wepl", "0.02"),
    ] {
        let out = dir.join(format!("{q}.npy"));
        let want = cli(
            &[
                "--pose",
                &pose.to_string(),
                "--quantity",
                q,
                "--mu-water",
                mu,
            ],
            &out,
        );
        let r = post(
            &a,
            &srv.url("/v1/drr"),
            &drr_body(
                &pose,
                &format!(r#","format":"npy","quantity":"{q}","mu_water":{mu}"#),
            ),
        );
        assert_eq!(r.status, 200);
        assert_eq!(
            r.body, want,
            "{q}: service npy differs from `lfdrr render --lf`"
        );
        eprintln!("{q}: {} bytes identical to the CLI's", want.len());
    }
    // A batch against `--poses FILE` (an npy stack).
    let poses = random_poses(5, 77);
    let list_file = dir.join("poses.txt");
    std::fs::write(
        &list_file,
        poses.iter().map(|p| format!("{p}\n")).collect::<String>(),
    )
    .unwrap();
    let want = cli(
        &["--poses", list_file.to_str().unwrap()],
        &dir.join("stack.npy"),
    );
    let list: Vec<String> = poses.iter().map(pose_json).collect();
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(
            r#"{{"field":"thorax","poses":[{}],"detector":{DET}}}"#,
            list.join(",")
        ),
    );
    assert_eq!(r.status, 200);
    assert_eq!(
        r.body, want,
        "batch npy differs from `lfdrr render --lf --poses`"
    );
    srv.stop().unwrap();
}

#[test]
fn bad_requests_get_their_status_and_a_message() {
    let ctx = gpu();
    let config = ServiceConfig {
        limits: Limits {
            max_pixels: 128 * 128,
            max_batch: 4,
            max_batch_pixels: 3 * 64 * 64,
            max_body_bytes: 4096,
            max_register_body_bytes: 4096,
            ..Limits::default()
        },
        ..Default::default()
    };
    let srv = Server::start(&ctx, false, config);
    let a = agent();
    let drr = srv.url("/v1/drr");
    let batch = srv.url("/v1/drr/batch");
    let ok_pose = "[0,0,0,0,0,0]";
    let cases: Vec<(&str, String, String, u16, &str)> = vec![
        (
            "malformed JSON",
            drr.clone(),
            r#"{"field":"thorax","pose":[0,0,0,0,0,0]"#.into(),
            400,
            "invalid request body",
        ),
        (
            "not JSON at all",
            drr.clone(),
            "pose=1".into(),
            400,
            "invalid request body",
        ),
        (
            "unknown key",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","colour":"red"}}"#),
            400,
            "unknown field `colour`",
        ),
        (
            "unknown detector key",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[8,8],"field_mm":[100,100],"pitch":1}}}}"#
            ),
            400,
            "unknown field `pitch`",
        ),
        (
            "missing format",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose}}}"#),
            400,
            "missing field `format`",
        ),
        (
            "unknown format",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"jpeg"}}"#),
            400,
            "unknown variant `jpeg`",
        ),
        (
            "unknown quantity",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","quantity":"dose"}}"#),
            400,
            "unknown variant `dose`",
        ),
        (
            "five pose numbers",
            drr.clone(),
            r#"{"field":"thorax","pose":[0,0,0,0,0],"format":"f32"}"#.into(),
            400,
            "invalid request body",
        ),
        (
            "pose as a string",
            drr.clone(),
            r#"{"field":"thorax","pose":"0,0,0,0,0,0","format":"f32"}"#.into(),
            400,
            "invalid type",
        ),
        (
            "NaN literal",
            drr.clone(),
            r#"{"field":"thorax","pose":[NaN,0,0,0,0,0],"format":"f32"}"#.into(),
            400,
            "invalid request body",
        ),
        (
            "overflowing number",
            drr.clone(),
            r#"{"field":"thorax","pose":[0,0,0,1e999,0,0],"format":"f32"}"#.into(),
            400,
            "invalid request body",
        ),
        (
            "unknown field name",
            drr.clone(),
            format!(r#"{{"field":"abdomen","pose":{ok_pose},"format":"f32"}}"#),
            404,
            "unknown field `abdomen`; loaded: thorax",
        ),
        (
            "translation outside the space",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":[0,0,0,0,12.5,0],"format":"f32","detector":{DET}}}"#
            ),
            422,
            "|ty| = 12.5000 mm exceeds pd_max 10 mm",
        ),
        (
            "rotation outside the space",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":[0,0,6,0,0,0],"format":"f32","detector":{DET}}}"#),
            422,
            "rotation angle 6.0000 deg exceeds tau 5 deg",
        ),
        (
            "fallback without a CT",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":[0,0,6,0,0,0],"format":"f32","detector":{DET},"fallback":"raymarch"}}"#
            ),
            422,
            "invalid parameter `fallback`: raymarch needs the CT the light field was baked from; none is loaded",
        ),
        (
            "detector beyond the field",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[64,64],"field_mm":[260,200]}}}}"#
            ),
            422,
            "beyond the field's +-100 mm",
        ),
        (
            "too many pixels",
            drr.clone(),
            format!(r#"{{"field":"thorax","pose":{ok_pose},"format":"f32"}}"#),
            422,
            "invalid parameter `pixels`: 512x512 = 262144 pixels exceeds the limit of 16384 pixels per image",
        ),
        (
            "zero pixels",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[0,64],"field_mm":[100,100]}}}}"#
            ),
            422,
            "invalid parameter `pixels`: [0, 64]: whole numbers between 1 and 16384 (cols, rows)",
        ),
        (
            "mu_water not positive",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{DET},"mu_water":0}}"#
            ),
            422,
            "invalid parameter `mu_water`: 0 /mm must be finite and > 0",
        ),
        (
            "a source distance no f32 holds",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[64,64],"field_mm":[200,200],"sid_mm":1e300}}}}"#
            ),
            422,
            "invalid parameter `sid_mm`: 1e300 is beyond what the GPU's 32-bit floats hold",
        ),
        (
            "a mu_water no f32 holds",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{DET},"mu_water":1e39}}"#
            ),
            422,
            "invalid parameter `mu_water`: 1e39 is beyond what the GPU's 32-bit floats hold",
        ),
        (
            "negative pixel count",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","detector":{{"pixels":[-1,64],"field_mm":[100,100]}}}}"#
            ),
            400,
            "invalid request body",
        ),
        (
            "body too large",
            drr.clone(),
            format!(
                r#"{{"field":"thorax","pose":{ok_pose},"format":"f32","pad":"{}"}}"#,
                "x".repeat(5000)
            ),
            413,
            "request body exceeds this service's limit of 4096 bytes",
        ),
        (
            "batch too large",
            batch.clone(),
            format!(
                r#"{{"field":"thorax","poses":[{ok_pose},{ok_pose},{ok_pose},{ok_pose},{ok_pose}],"detector":{DET}}}"#
            ),
            413,
            "over the limit of `poses`: 5 poses exceed the limit of 4 per request",
        ),
        (
            "empty batch",
            batch.clone(),
            format!(r#"{{"field":"thorax","poses":[],"detector":{DET}}}"#),
            422,
            "invalid parameter `poses`: no poses",
        ),
        (
            "one batch pose outside",
            batch.clone(),
            format!(r#"{{"field":"thorax","poses":[{ok_pose},[0,0,0,0,0,-11]],"detector":{DET}}}"#),
            422,
            "|tz| = 11.0000 mm exceeds pd_max 10 mm",
        ),
        (
            "batch format png",
            batch.clone(),
            format!(r#"{{"field":"thorax","poses":[{ok_pose}],"format":"png"}}"#),
            400,
            "unknown variant `png`",
        ),
    ];
    for (what, url, body, status, msg) in &cases {
        let r = post(&a, url, body);
        assert_eq!(
            r.status,
            *status,
            "{what}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert_eq!(r.header("content-type"), "application/json", "{what}");
        let e = r.error();
        assert!(e.contains(msg), "{what}: `{e}` lacks `{msg}`");
        eprintln!("{what}: {status} {e}");
    }
    // The outside-space refusal says how to get the pose rendered anyway.
    let r = post(
        &a,
        &drr,
        &format!(r#"{{"field":"thorax","pose":[0,0,0,0,12.5,0],"format":"f32","detector":{DET}}}"#),
    );
    assert!(r
        .error()
        .contains("outside the light field's projection space"));
    assert!(r.error().contains("\"fallback\": \"raymarch\""));
    // Unknown paths and methods get JSON too.
    let r = get(&a, &srv.url("/v2/drr"));
    assert_eq!(r.status, 404);
    assert!(r.error().contains("no such endpoint"));
    let r = get(&a, &drr);
    assert_eq!(r.status, 405);
    assert!(r.error().contains("GET is not allowed on /v1/drr"));
    // Nothing reached the GPU, and the service still answers.
    assert_eq!(srv.state.metrics.request_count("/v1/drr", 200), 0);
    let r = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(r.status, 200);
    let text = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"/v1/drr\",status=\"400\"} 12"),
        "{text}"
    );
    assert!(
        text.contains("lfdrr_http_requests_total{endpoint=\"other\",status=\"404\"} 1"),
        "{text}"
    );
    assert!(text.contains("lfdrr_gpu_poses_total 1\n"), "{text}");
    srv.stop().unwrap();
}

/// The shared refusal table (`tests/refusals.json`) through the HTTP API: every case the JSON
/// API can express is refused with the library's words (status 422), as the CLI and Python
/// refuse it.
#[test]
fn the_service_refuses_with_the_table_words() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let drr = srv.url("/v1/drr");
    let view = r#"{"field":"thorax","xray":""}"#;
    for case in common::refusals() {
        if case.not_in.contains_key("service") {
            continue;
        }
        let (url, body) = match case.id.as_str() {
            "mu_water-negative" => (
                drr.clone(),
                format!(r#"{{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{DET},"mu_water":-1}}"#),
            ),
            "three-views" => (
                srv.url("/v1/register"),
                format!(r#"{{"views":[{view},{view},{view}]}}"#),
            ),
            "pixels-over-limit" => (
                drr.clone(),
                r#"{"field":"thorax","pose":[0,0,0,0,0,0],"format":"f32","detector":{"pixels":[20000,20000],"field_mm":[200,200]}}"#.to_string(),
            ),
            "pose-outside-refuse" => (
                drr.clone(),
                format!(r#"{{"field":"thorax","pose":[0,0,0,0,0,60],"format":"f32","detector":{DET},"fallback":"refuse"}}"#),
            ),
            id => panic!("refusals.json case `{id}` has no service request: add one"),
        };
        let r = post(&a, &url, &body);
        assert_eq!(r.status, 422, "{}: {}", case.id, r.error());
        case.assert_refused("service", &r.error());
    }
    srv.stop().unwrap();
}

#[test]
fn fallback_raymarches_outside_poses_when_the_ct_is_loaded() {
    let ctx = gpu();
    let srv = Server::start(&ctx, true, ServiceConfig::default());
    let a = agent();
    let (path, vol) = field();
    let session = gpu_session(&ctx, path, Some(vol));
    let geo = geo_64();
    let fj = get(&a, &srv.url("/v1/fields")).json();
    assert_eq!(fj["fields"][0]["has_ct"], true);
    let outside = Pose::new([0.0, 0.0, 7.0], [0.0, 0.0, 0.0]);
    // Without asking: still refused, naming the bound.
    let r = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&outside, r#","format":"f32""#),
    );
    assert_eq!(r.status, 422);
    assert!(r.error().contains("exceeds tau 5 deg"));
    // Asking: ray-marched, and the response says so.
    let r = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&outside, r#","format":"f32","fallback":"raymarch""#),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.header("x-method"), "raymarch-fallback");
    assert_eq!(r.header("x-error-estimate"), "unknown");
    let (want, how) = direct(
        &session,
        &ctx,
        &geo,
        &[outside],
        true,
        Quantity::LineIntegral,
        0.02,
    );
    assert_eq!(how, vec![RenderedBy::RaymarchFallback]);
    assert!(same_bits(&r.f32s(), &want));
    // A batch mixing both: per-pose methods, and the same bits as one direct render.
    let inside = Pose::new([1.0, 1.0, 1.0], [2.0, 3.0, 4.0]);
    let r = post(
        &a,
        &srv.url("/v1/drr/batch"),
        &format!(
            r#"{{"field":"thorax","poses":[{},{}],"detector":{DET},"fallback":"raymarch","format":"f32"}}"#,
            pose_json(&inside),
            pose_json(&outside)
        ),
    );
    assert_eq!(r.status, 200);
    assert_eq!(r.header("x-method"), "lightfield-2pp,raymarch-fallback");
    assert!(r.header("x-error-estimate").starts_with("eps1-"));
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &[inside, outside],
        true,
        Quantity::LineIntegral,
        0.02,
    );
    assert!(same_bits(&r.f32s(), &want));
    srv.stop().unwrap();
}

#[test]
fn concurrent_clients_get_the_direct_render_bits() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let (path, _) = field();
    let session = gpu_session(&ctx, path, None);
    let geo = geo_64();
    const CLIENTS: usize = 6;
    const PER: usize = 8;
    let poses = random_poses(CLIENTS * PER, 4242);
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &poses,
        false,
        Quantity::LineIntegral,
        0.02,
    );
    let n_px = (PX * PX) as usize;
    let url = srv.url("/v1/drr");
    let t = Instant::now();
    let results: Vec<Vec<(usize, Reply)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..CLIENTS)
            .map(|c| {
                let (url, poses) = (&url, &poses);
                s.spawn(move || {
                    let a = agent();
                    (0..PER)
                        .map(|k| {
                            let i = c * PER + k;
                            (i, post(&a, url, &drr_body(&poses[i], r#","format":"f32""#)))
                        })
                        .collect()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut max_batched = 0;
    for (i, r) in results.into_iter().flatten() {
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert!(
            same_bits(&r.f32s(), &want[i * n_px..(i + 1) * n_px]),
            "pose {i}: differs from the direct render"
        );
        max_batched = max_batched.max(r.header("x-batched-with").parse::<usize>().unwrap());
    }
    eprintln!(
        "{} requests from {CLIENTS} clients in {:.2} s; up to {max_batched} requests per GPU submission",
        CLIENTS * PER,
        t.elapsed().as_secs_f64()
    );
    assert_eq!(
        srv.state.metrics.request_count("/v1/drr", 200),
        (CLIENTS * PER) as u64
    );
    srv.stop().unwrap();
}

#[test]
fn a_full_queue_answers_503_with_retry_after() {
    let ctx = gpu();
    let config = ServiceConfig {
        queue_capacity: 1,
        expose_paths: true,
        ..Default::default()
    };
    let srv = Server::start(&ctx, false, config);
    let (path, _) = field();
    let fj = get(&agent(), &srv.url("/v1/fields")).json();
    assert_eq!(
        fj["fields"][0]["path"].as_str(),
        Some(path.display().to_string().as_str()),
        "--expose-paths shows them"
    );
    let session = gpu_session(&ctx, path, None);
    let geo = geo_64();
    let pose = Pose::new([1.0, 0.0, -1.0], [3.0, 2.0, 1.0]);
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &[pose],
        false,
        Quantity::LineIntegral,
        0.02,
    );
    // Keep the worker busy with a large batch of 512x512 DRRs, then burst.
    let big: Vec<String> = random_poses(64, 5).iter().map(pose_json).collect();
    let big_body = format!(
        r#"{{"field":"thorax","poses":[{}],"format":"f32"}}"#,
        big.join(",")
    );
    // A fast device may finish the batch before the burst lands: try a few rounds.
    let (mut ok, mut busy, mut rounds) = (0, 0, 0);
    while busy == 0 && rounds < 5 {
        rounds += 1;
        let replies = std::thread::scope(|s| {
            let big_reply = s.spawn(|| post(&agent(), &srv.url("/v1/drr/batch"), &big_body));
            let t = Instant::now();
            while srv.state.metrics.worker_busy.load(Ordering::SeqCst) == 0 {
                assert!(
                    t.elapsed() < Duration::from_secs(60),
                    "the worker never started"
                );
                std::thread::sleep(Duration::from_millis(1));
            }
            let burst: Vec<_> = (0..8)
                .map(|_| {
                    s.spawn(|| {
                        post(
                            &agent(),
                            &srv.url("/v1/drr"),
                            &drr_body(&pose, r#","format":"f32""#),
                        )
                    })
                })
                .collect();
            let mut out: Vec<Reply> = burst.into_iter().map(|h| h.join().unwrap()).collect();
            let b = big_reply.join().unwrap();
            assert_eq!(b.status, 200);
            assert_eq!(b.body.len(), 64 * 512 * 512 * 4);
            // After the burst the service answers again.
            let after = post(
                &agent(),
                &srv.url("/v1/drr"),
                &drr_body(&pose, r#","format":"f32""#),
            );
            assert_eq!(after.status, 200, "the service recovers after the burst");
            out.push(after);
            out
        });
        for r in &replies {
            match r.status {
                200 => {
                    assert!(same_bits(&r.f32s(), &want));
                    ok += 1;
                }
                503 => {
                    assert_eq!(r.header("retry-after"), "1");
                    assert!(r.error().contains("the GPU queue is full"), "{}", r.error());
                    busy += 1;
                }
                s => panic!("status {s}: {}", String::from_utf8_lossy(&r.body)),
            }
        }
    }
    eprintln!("{rounds} burst(s) of 8 on a queue of 1: {ok} answered (incl. one after each), {busy} refused with 503");
    assert!(
        busy >= 1,
        "no 503 from a queue of one under {rounds} bursts of 8"
    );
    assert!(
        ok >= 2 * rounds,
        "the queued request and the one after each burst must be answered"
    );
    srv.stop().unwrap();
}

#[test]
fn shutdown_finishes_in_flight_requests() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let (path, _) = field();
    let session = gpu_session(&ctx, path, None);
    let poses = random_poses(16, 99);
    let mut geo = geo_64();
    geo.detector = Detector::from_field(256, 256, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let (want, _) = direct(
        &session,
        &ctx,
        &geo,
        &poses,
        false,
        Quantity::LineIntegral,
        0.02,
    );
    let list: Vec<String> = poses.iter().map(pose_json).collect();
    let body = format!(
        r#"{{"field":"thorax","poses":[{}],"format":"f32","detector":{{"pixels":[256,256],"field_mm":[200,200]}}}}"#,
        list.join(",")
    );
    let url = srv.url("/v1/drr/batch");
    let mut srv = srv;
    let replies = std::thread::scope(|s| {
        let clients: Vec<_> = (0..4)
            .map(|_| s.spawn(|| post(&agent(), &url, &body)))
            .collect();
        let t = Instant::now();
        while srv.state.metrics.in_flight.load(Ordering::SeqCst) < 4 {
            assert!(
                t.elapsed() < Duration::from_secs(60),
                "clients never arrived"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        srv.begin_stop();
        clients
            .into_iter()
            .map(|h| h.join().unwrap())
            .collect::<Vec<_>>()
    });
    for r in &replies {
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert!(
            same_bits(&r.f32s(), &want),
            "an in-flight request was answered wrongly"
        );
    }
    let state = srv.state.clone();
    srv.stop()
        .expect("serve returns Ok after a graceful shutdown");
    assert_eq!(state.metrics.queue_depth.load(Ordering::SeqCst), 0);
    assert_eq!(state.metrics.request_count("/v1/drr/batch", 200), 4);
    // The worker is gone: a job now is refused, not lost.
    let (tx, _rx) = tokio::sync::oneshot::channel();
    let e = state
        .worker()
        .submit(lfdrr_service::worker::Job {
            field: 0,
            geo,
            poses: vec![Pose::IDENTITY],
            fallback: Fallback::Refuse,
            reply: tx,
        })
        .expect_err("the queue is closed");
    assert_eq!(e.status.as_u16(), 503);
    assert!(e.message.contains("shutting down"), "{}", e.message);
}

#[test]
fn startup_refuses_bad_fields_with_a_clear_message() {
    let ctx = gpu();
    let (path, _) = field();
    let wrong_ct = common::constant_volume([8, 8, 8], [2.0; 3], 0.0);
    let e =
        service::load_field(&ctx.device, &ctx.queue, "thorax", path, Some(&wrong_ct)).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("field `thorax`") && msg.contains("re-bake the field for this CT"),
        "{msg}"
    );
    let e = service::load_field(
        &ctx.device,
        &ctx.queue,
        "nope",
        Path::new("/nonexistent/nope.zarr"),
        None,
    )
    .unwrap_err();
    assert!(matches!(e, ServiceError::Field { .. }), "{e}");
    assert!(e.to_string().contains("/nonexistent/nope.zarr"), "{e}");
    let e = service::load_field(&ctx.device, &ctx.queue, "bad name!", path, None).unwrap_err();
    assert!(matches!(e, ServiceError::Name(..)), "{e}");
    let a = service::load_field(&ctx.device, &ctx.queue, "x", path, None).unwrap();
    let b = service::load_field(&ctx.device, &ctx.queue, "x", path, None).unwrap();
    let e = ServiceState::start(
        ctx.device.clone(),
        ctx.queue.clone(),
        String::new(),
        vec![a, b],
        ServiceConfig::default(),
    )
    .err()
    .expect("duplicate names are refused");
    assert!(e.to_string().contains("given twice"), "{e}");
    assert_eq!(
        service::name_from_path(Path::new("/data/chest.zarr")),
        "chest"
    );
}

#[cfg(unix)]
type LogLines = std::io::Lines<std::io::BufReader<std::process::ChildStderr>>;

/// `lfdrr serve --lf lung=FIELD --listen 127.0.0.1:0 ARGS` with `env`: the child, its base URL,
/// its log so far and the rest of its log.
fn spawn_serve(
    args: &[&str],
    env: &[(&str, &str)],
) -> (std::process::Child, String, String, LogLines) {
    use std::io::{BufRead, BufReader};
    let (path, _) = field();
    let mut child = common::lfdrr()
        .arg("serve")
        .arg("--lf")
        .arg(format!("lung={}", path.display()))
        .args(["--listen", "127.0.0.1:0"])
        .args(args)
        .env("RUST_LOG", "lfdrr=info,lfdrr_service=info")
        .env("NO_COLOR", "1")
        .envs(env.iter().copied())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
    let mut log = String::new();
    let base = loop {
        let line = lines
            .next()
            .expect("serve exited before listening")
            .unwrap();
        log += &line;
        log.push('\n');
        if let Some(i) = line.find("http://") {
            let rest = &line[i..];
            break rest[..rest.find(' ').unwrap_or(rest.len())].to_string();
        }
    };
    (child, base, log, lines)
}

#[test]
fn lfdrr_serve_answers_and_exits_0_on_sigterm() {
    let (mut child, base, log, lines) = spawn_serve(&[], &[]);
    assert!(log.contains("field `lung`"), "{log}");
    // `--device auto`: the renderer the adapter calls for, named in the log.
    let want = if gpu().info.device_type == wgpu::DeviceType::Cpu {
        "CPU renderer"
    } else {
        "GPU renderer"
    };
    assert!(log.contains(want), "{want}: {log}");
    eprint!(
        "{}",
        log.lines()
            .filter(|l| l.contains("adapter"))
            .map(|l| format!("lfdrr serve {l}\n"))
            .collect::<String>()
    );
    let a = agent();
    let r = post(
        &a,
        &format!("{base}/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#).replace("thorax", "lung"),
    );
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.body.len(), 64 * 64 * 4);
    let kill = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    // Drain the log so the child never blocks on a full pipe.
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = child.wait().unwrap();
    assert!(
        status.success(),
        "exit {status:?}; log:\n{log}{}",
        rest.join("\n")
    );
    assert!(
        rest.iter().any(|l| l.contains("SIGTERM")),
        "{}",
        rest.join("\n")
    );
}

/// A DPP field of each direction grid of the phantom (baked once per test process).
fn dpp_fields() -> &'static Vec<(String, PathBuf)> {
    static FIELDS: OnceLock<Vec<(String, PathBuf)>> = OnceLock::new();
    FIELDS.get_or_init(|| {
        let ctx = gpu();
        let (path2, vol) = field();
        let geo = BeamGeometry::reference(vol.center_mm());
        let gv = GpuVolume::upload(&ctx.device, &ctx.queue, vol, TexelFormat::R32Float).unwrap();
        let baker = GpuBaker::<DppLayout>::new(&ctx.device, Sampling::Manual).unwrap();
        let frame = Frame::of(&geo);
        let mut out = Vec::new();
        for grid in [DirGrid::Spherical, DirGrid::EqualArea] {
            let layout = DppLayout::new(
                &space(),
                DppConfig {
                    grid,
                    dir_step_deg: 2.0,
                    pos_step_mm: 6.0,
                },
            )
            .unwrap();
            let name = grid.parameterization().to_string();
            let path = path2.parent().unwrap().join(format!("{name}.zarr"));
            bake(
                &ctx.device,
                &ctx.queue,
                &baker,
                &BakeCt::new(vol, &gv, &frame),
                &layout,
                &path,
                &BakeOptions::default(),
            )
            .unwrap();
            out.push((name, path));
        }
        out
    })
}

/// Fields loaded for the native CPU renderer (`lfdrr serve --device cpu`): described so, held
/// in host memory, and answered bitwise as `lfdrr render --lf --device cpu` renders them, for
/// every parameterization.
#[test]
fn the_service_serves_cpu_rendered_fields_bitwise_equal_to_the_cli() {
    let ctx = gpu();
    let renderers = lfdrr::lightfield::render::Renderers::default();
    let mut all: Vec<(String, PathBuf)> = dpp_fields().clone();
    all.push(("thorax".into(), field().0.clone()));
    let fields: Vec<_> = all
        .iter()
        .map(|(name, path)| {
            service::load_field_on(
                &ctx.device,
                &ctx.queue,
                name,
                path,
                None,
                &renderers,
                DeviceChoice::Cpu,
            )
            .unwrap()
        })
        .collect();
    let srv = Server::start_with(&ctx, fields, ServiceConfig::default());
    let a = agent();
    let fj = get(&a, &srv.url("/v1/fields")).json();
    let pose = Pose::new([2.0, -1.5, 1.0], [6.0, -4.0, 3.0]);
    for (name, path) in &all {
        let info = fj["fields"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["name"] == name.as_str())
            .unwrap_or_else(|| panic!("{name} not in {fj}"));
        assert_eq!(info["renderer"], "cpu", "{info}");
        assert_eq!(info["bytes_on_device"], 0, "{info}");
        let want = cli_npy(path, "cpu", &pose, &path.with_extension("cpu.npy"));
        let r = post(&a, &srv.url("/v1/drr"), &drr_npy_body(name, &pose));
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(
            r.body, want,
            "{name}: service npy (CPU renderer) differs from `lfdrr render --lf --device cpu`"
        );
    }
}

#[test]
fn the_service_serves_dpp_fields_bitwise_equal_to_the_cli() {
    let ctx = gpu();
    let fields: Vec<_> = dpp_fields()
        .iter()
        .map(|(name, path)| service::load_field(&ctx.device, &ctx.queue, name, path, None).unwrap())
        .collect();
    let srv = Server::start_with(&ctx, fields, ServiceConfig::default());
    let a = agent();
    let fj = get(&a, &srv.url("/v1/fields")).json();
    let pose = Pose::new([2.0, -1.5, 1.0], [6.0, -4.0, 3.0]);
    for (name, path) in dpp_fields() {
        let info = fj["fields"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["name"] == name.as_str())
            .unwrap_or_else(|| panic!("{name} not in {fj}"));
        assert_eq!(info["parameterization"], name.as_str());
        // The layout is described, and the error estimate comes from the DPP's own eps1.
        assert_eq!(info["layout"]["config"]["dir_step_deg"], 2.0, "{info}");
        assert!(
            info["layout"]["dir_count"][0].as_u64().unwrap() > 2,
            "{info}"
        );
        let est = info["error_estimate"].as_str().unwrap();
        assert!(est.starts_with("eps1-mean-dev-mm="), "{est}");
        let mean: f64 = est["eps1-mean-dev-mm=".len()..]
            .split(';')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert!(mean > 0.0 && mean < 10.0, "{est}");

        // `lfdrr render --lf` of the same pose, through the binary, on the GPU device as the
        // service renders (`--device auto` picks the CPU renderer on lavapipe, whose DPP trig
        // is the CPU twin's, not the adapter's).
        let want = cli_npy(path, "gpu", &pose, &path.with_extension("npy"));
        let r = post(&a, &srv.url("/v1/drr"), &drr_npy_body(name, &pose));
        assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
        assert_eq!(r.header("x-method"), format!("lightfield-{name}"));
        assert_eq!(
            r.body, want,
            "{name}: service npy differs from `lfdrr render --lf`"
        );
        // And both equal the session's own render, with finite, positive path lengths.
        let session = gpu_session(&ctx, path, None);
        let (img, _) = direct(
            &session,
            &ctx,
            &geo_64(),
            &[pose],
            false,
            Quantity::Wepl,
            0.02,
        );
        let npy = lfdrr::output::npy_bytes(&img, &[PX as usize, PX as usize]);
        assert_eq!(npy, want, "{name}: the CLI differs from the session");
        assert!(img.iter().all(|v| v.is_finite()) && img.iter().sum::<f32>() > 0.0);
        eprintln!(
            "{name}: {} bytes identical (service, CLI, session)",
            want.len()
        );
    }
    srv.stop().unwrap();
}

#[test]
fn the_register_route_answers_the_pose_the_cli_answers_and_refuses_bad_views() {
    use base64::Engine;
    let ctx = gpu();
    let (path, vol) = field();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let url = srv.url("/v1/register");
    // The X-ray: the exact renderer at a known pose, in the field's frame and the test detector.
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(PX, PX, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let truth = Pose::new([1.0, -0.5, 0.5], [2.0, -1.5, 1.0]);
    let xray = lfdrr::render::exact::ExactRenderer::new(vol).render(&geo.ray_fan(&truth));
    let npy = lfdrr::output::npy_bytes(&xray, &[PX as usize, PX as usize]);
    let b64 = |b: &[u8]| base64::engine::general_purpose::STANDARD.encode(b);
    let init = "[0,0,0,0,0,0]";
    let body = |xray: &str, extra: &str| {
        format!(
            r#"{{"views":[{{"field":"thorax","xray":"{xray}","detector":{DET}}}],"init":{init}{extra}}}"#
        )
    };
    let r = post(&a, &url, &body(&b64(&npy), ""));
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    for key in [
        "pose",
        "similarity",
        "converged",
        "iterations",
        "drrs",
        "seconds",
        "views",
    ] {
        assert!(j.get(key).is_some(), "no {key} in {j}");
    }
    let served: Vec<f64> = j["pose"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // The CLI on the same field and X-ray.
    let dir = common::scratch("test-service-reg", "cli");
    let xray_path = dir.join("xray.npy");
    std::fs::write(&xray_path, &npy).unwrap();
    let out = dir.join("result.json");
    let st = common::lfdrr()
        .args(["register", "--lf"])
        .arg(path)
        .arg("--xray")
        .arg(&xray_path)
        // The service renders on the GPU renderer; the CLI's `auto` would pick the CPU one on
        // a CPU adapter (same images, scores summed in another order).
        .args([
            "--pixels",
            "64",
            "--field",
            "200",
            "--init",
            "0,0,0,0,0,0",
            "--device",
            "gpu",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let cli: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let cli_pose: Vec<f64> = cli["pose"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    println!("service {served:?}\ncli     {cli_pose:?}");
    assert_eq!(
        served, cli_pose,
        "the service and the CLI answer the same pose"
    );
    assert_eq!(j["drrs"], cli["drrs"]);
    // Raw float32 pixels are the same request.
    let raw = post(
        &a,
        &url,
        &body(&b64(bytemuck::cast_slice(&xray)), "")
            .replace(r#""xray":"#, r#""xray_encoding":"f32","xray":"#),
    );
    assert_eq!(raw.status, 200, "{}", String::from_utf8_lossy(&raw.body));
    assert_eq!(raw.json()["pose"], j["pose"]);

    let mut nan = xray.clone();
    nan[10] = f32::NAN;
    let small = lfdrr::output::npy_bytes(&xray[..32 * 32], &[32, 32]);
    let cases: Vec<(String, u16, &str)> = vec![
        (r#"{"views":[]}"#.into(), 422, "one or two views"),
        (
            body(&b64(&npy), "").replace("thorax", "lung"),
            404,
            "unknown field `lung`",
        ),
        (body("%%%", ""), 400, "not base64"),
        (
            body(&b64(&small), ""),
            422,
            "the image is 32x32 pixels, its detector 64x64",
        ),
        (
            body(&b64(&lfdrr::output::npy_bytes(&nan, &[64, 64])), ""),
            422,
            "pixel (row 0, col 10) is NaN",
        ),
        (
            body(&b64(&npy), "").replace(init, "[0,0,0,25,0,0]"),
            422,
            "pd_max",
        ),
        (
            body(&b64(&npy), r#","max_iters":1000000"#),
            422,
            "max_iters",
        ),
        (
            body(&b64(&npy), r#","similarity":"mi""#),
            422,
            "expected ncc or gc",
        ),
        (
            body(&b64(&npy), r#","levels":[3]"#),
            422,
            "cannot be downsampled by 3",
        ),
        (
            body(&b64(&npy), r#","xray_quantity":"intensity""#),
            422,
            "an intensity image must be > 0",
        ),
        (
            body(&b64(&npy), r#","levels":[2,2,1]"#),
            422,
            "invalid parameter `levels`: [2, 2, 1]: at most 6 factors, strictly decreasing",
        ),
        (
            body(&b64(&npy), r#","levels":[64,32,16,8,4,2,1]"#),
            422,
            "invalid parameter `levels`",
        ),
        (
            body(&b64(&npy), r#","tolerance":1e-300"#),
            422,
            "invalid parameter `tolerance`: 1e-300: must lie between 1e-12 and 0.1",
        ),
        (
            body(&b64(&npy), r#","max_drrs":1000000"#),
            422,
            "invalid parameter `max_drrs`: 1000000 DRRs exceeds the limit of 20000",
        ),
    ];
    for (b, status, needle) in cases {
        let r = post(&a, &url, &b);
        assert_eq!(
            r.status,
            status,
            "{needle}: {}",
            String::from_utf8_lossy(&r.body)
        );
        let e = r.error();
        assert!(e.contains(needle), "wanted `{needle}` in {e}");
    }
}

/// A 256² X-ray of the test field's CT at a small offset, base64 of its NPY.
fn xray_256_b64() -> String {
    use base64::Engine;
    let (_, vol) = field();
    let mut geo = BeamGeometry::reference(vol.center_mm());
    geo.detector = Detector::from_field(256, 256, [200.0, 200.0], 1000.0, 1600.0).unwrap();
    let truth = Pose::new([1.0, -0.5, 0.5], [2.0, -1.5, 1.0]);
    let xray = lfdrr::render::exact::ExactRenderer::new(vol).render(&geo.ray_fan(&truth));
    let npy = lfdrr::output::npy_bytes(&xray, &[256, 256]);
    base64::engine::general_purpose::STANDARD.encode(npy)
}

#[test]
fn a_registration_past_its_deadline_is_cancelled_and_frees_the_worker() {
    let ctx = gpu();
    let config = ServiceConfig {
        request_timeout: Duration::from_secs(1),
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let a = agent();
    // Full resolution only, the tightest tolerance and the most iterations: a minute or more
    // of the only worker, were it not stopped.
    let body = format!(
        r#"{{"views":[{{"field":"thorax","xray":"{}","detector":{{"pixels":[256,256],"field_mm":[200,200]}}}}],"levels":[1],"tolerance":1e-12,"max_iters":5000,"initial_step":[4,4]}}"#,
        xray_256_b64()
    );
    let t = Instant::now();
    let r = post(&a, &srv.url("/v1/register"), &body);
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    assert!(r.error().contains("request timeout"), "{}", r.error());
    println!("register answered 503 after {:?}", t.elapsed());
    // The worker is free again within one evaluation: a render is answered at once.
    let t = Instant::now();
    let d = post(
        &a,
        &srv.url("/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#),
    );
    let waited = t.elapsed();
    println!("the next /v1/drr was answered after {waited:?}");
    assert_eq!(d.status, 200, "{}", String::from_utf8_lossy(&d.body));
    assert!(waited < Duration::from_secs(5), "the DRR waited {waited:?}");
}

/// Polls `/healthz` until it answers `status` (at most 30 s) and returns that reply.
fn healthz_until(srv: &Server, status: u16) -> Reply {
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
fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no metric {name} in\n{text}"))
}

#[test]
fn a_lost_device_makes_healthz_unhealthy_and_renders_answer_503() {
    // Its own device: destroying it must not disturb the other tests.
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let r = get(&a, &srv.url("/healthz"));
    assert_eq!(r.status, 200, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["status"], "ok");
    assert_eq!(r.json()["worker_running"], true);
    let drr = srv.url("/v1/drr");
    let ok = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(ok.status, 200, "{}", String::from_utf8_lossy(&ok.body));

    // What a driver reset looks like to wgpu: the device is lost; its callback fires on a poll.
    ctx.device.destroy();
    let _ = ctx.device.poll(wgpu::PollType::Poll);
    let h = healthz_until(&srv, 503);
    assert_eq!(h.status, 503, "{}", String::from_utf8_lossy(&h.body));
    let j = h.json();
    assert_eq!(j["status"], "unhealthy", "{j}");
    assert_eq!(j["device_lost"], true, "{j}");
    assert!(
        j["problems"][0]
            .as_str()
            .unwrap()
            .contains("device was lost"),
        "{j}"
    );

    // A render is refused at once, naming the cause; nothing touches the lost device.
    let r = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["cause"], "device-lost", "{}", r.json());
    assert!(r.error().contains("device was lost"), "{}", r.error());
    assert!(r.headers.contains_key("retry-after"));

    let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_device_lost"), 1.0);
    assert_eq!(metric(&m, "lfdrr_healthy"), 0.0);
    assert!(metric(&m, "lfdrr_gpu_failures_total{cause=\"device_lost\"}") >= 1.0);
    assert_eq!(srv.state.metrics.request_count("/v1/drr", 503), 1);
}

#[test]
fn healthz_reports_a_stopped_worker_and_host_copies_are_counted() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let drr = srv.url("/v1/drr");
    // Host copies: the readback, plus one for an encoding (f32 bodies are the images' memory).
    let f32s = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(f32s.status, 200);
    assert_eq!(f32s.header("x-host-copies"), "1");
    let npy = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"npy""#));
    assert_eq!(npy.status, 200);
    assert_eq!(npy.header("x-host-copies"), "2");
    let px_bytes = (PX * PX * 4) as u64;
    assert_eq!(srv.state.metrics.host_copies(), (3, 3 * px_bytes));
    let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_host_copies_total"), 3.0);
    assert_eq!(metric(&m, "lfdrr_worker_running"), 1.0);

    // The worker stops (as at the end of a shutdown, or when its thread ends): unhealthy.
    srv.state.shutdown_worker();
    let h = get(&a, &srv.url("/healthz"));
    assert_eq!(h.status, 503, "{}", String::from_utf8_lossy(&h.body));
    let j = h.json();
    assert_eq!(j["status"], "unhealthy", "{j}");
    assert_eq!(j["worker_running"], false, "{j}");
    assert!(
        j["problems"]
            .as_array()
            .unwrap()
            .iter()
            .any(|p| p.as_str().unwrap().contains("GPU worker has stopped")),
        "{j}"
    );
    let r = post(&a, &drr, &drr_body(&Pose::IDENTITY, r#","format":"f32""#));
    assert_eq!(r.status, 503, "{}", String::from_utf8_lossy(&r.body));
    let m = String::from_utf8(get(&a, &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_worker_running"), 0.0);
    assert_eq!(metric(&m, "lfdrr_healthy"), 0.0);
}

/// Opens a connection and sends a `/v1/drr` request whose body never completes (a stuck
/// client): the request stays in flight.
fn stuck_request(srv: &Server) -> std::net::TcpStream {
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

#[test]
fn a_request_past_the_request_timeout_is_answered_503() {
    use std::io::Read;
    let ctx = gpu();
    let config = ServiceConfig {
        request_timeout: Duration::from_secs(1),
        ..ServiceConfig::default()
    };
    let srv = Server::start(&ctx, false, config);
    let t = Instant::now();
    let mut s = stuck_request(&srv);
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut buf = vec![0u8; 4096];
    let n = s.read(&mut buf).expect("an answer, not a hang");
    let text = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(text.starts_with("HTTP/1.1 503"), "{text}");
    assert!(text.contains("request-timeout"), "{text}");
    assert!(text.contains("request timeout of 1.0 s"), "{text}");
    assert!(t.elapsed() < Duration::from_secs(15), "{:?}", t.elapsed());
    assert_eq!(srv.state.metrics.request_count("/v1/drr", 503), 1);
    let m = String::from_utf8(get(&agent(), &srv.url("/metrics")).body).unwrap();
    assert_eq!(metric(&m, "lfdrr_request_timeouts_total"), 1.0);
}

#[test]
fn the_drain_timeout_bounds_a_shutdown_that_a_stuck_request_holds() {
    let ctx = gpu();
    let config = ServiceConfig {
        drain_timeout: Duration::from_secs(1),
        ..ServiceConfig::default()
    };
    let mut srv = Server::start(&ctx, false, config);
    let _held = stuck_request(&srv);
    let t = Instant::now();
    while srv.state.metrics.in_flight.load(Ordering::SeqCst) < 1 {
        assert!(
            t.elapsed() < Duration::from_secs(30),
            "the request never arrived"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let state = srv.state.clone();
    let done = srv.done.take().unwrap();
    let t = Instant::now();
    srv.begin_stop();
    // Without a deadline the graceful shutdown waits for the stuck client for ever (until the
    // 300-s request timeout).
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || tx.send(done.join().unwrap()));
    let served = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("serve returned within the drain timeout");
    served.expect("serve returns Ok after the drain deadline");
    let took = t.elapsed();
    assert!(took >= Duration::from_millis(900), "{took:?}");
    assert!(took < Duration::from_secs(10), "{took:?}");
    let h = state.health_report();
    assert!(h.draining && !h.healthy(), "{h:?}");
}

#[test]
fn a_gpu_wait_past_its_timeout_is_a_500_naming_it_and_healthz_says_stalled() {
    // A GPU timeout of 1 us: every readback times out, as on a hung device.
    // The GPU renderer (readbacks to time out, whatever the adapter).
    let (mut child, base, log, lines) =
        spawn_serve(&["--device", "gpu"], &[("LFDRR_GPU_TIMEOUT_S", "0.000001")]);
    let a = agent();
    let r = post(
        &a,
        &format!("{base}/v1/drr"),
        &drr_body(&Pose::IDENTITY, r#","format":"f32""#).replace("thorax", "lung"),
    );
    assert_eq!(r.status, 500, "{}", String::from_utf8_lossy(&r.body));
    let j = r.json();
    assert_eq!(j["cause"], "gpu-timeout", "{j}");
    // The body carries no internal text: the log has it under the request id.
    let id = j["request_id"].as_str().unwrap().to_string();
    assert!(!r.error().contains("LFDRR_GPU_TIMEOUT_S"), "{j}");
    let h = get(&a, &format!("{base}/healthz"));
    assert_eq!(h.status, 503, "{}", String::from_utf8_lossy(&h.body));
    assert!(
        h.json()["problems"][0]
            .as_str()
            .unwrap()
            .contains("timed out"),
        "{}",
        h.json()
    );
    let m = String::from_utf8(get(&a, &format!("{base}/metrics")).body).unwrap();
    assert_eq!(
        metric(&m, "lfdrr_gpu_failures_total{cause=\"timeout\"}"),
        1.0
    );
    assert_eq!(metric(&m, "lfdrr_gpu_stalled"), 1.0);
    let kill = std::process::Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let status = child.wait().unwrap();
    let log = format!("{log}{}", rest.join("\n"));
    assert!(status.success(), "exit {status:?}; log:\n{log}");
    assert!(
        log.lines()
            .any(|l| l.contains(&id) && l.contains("timed out")),
        "the log names the cause under {id}:\n{log}"
    );
}

#[test]
fn the_service_answers_an_rt_image_of_the_drr() {
    let ctx = gpu();
    let srv = Server::start(&ctx, false, ServiceConfig::default());
    let a = agent();
    let p = random_poses(1, 5)[0];
    let f32s = post(&a, &srv.url("/v1/drr"), &drr_body(&p, r#","format":"f32""#));
    let dcm = post(&a, &srv.url("/v1/drr"), &drr_body(&p, r#","format":"dcm""#));
    assert_eq!(dcm.status, 200, "{}", String::from_utf8_lossy(&dcm.body));
    assert_eq!(dcm.header("content-type"), "application/dicom");
    let path = std::env::temp_dir().join(format!("lfdrr-service-{}.dcm", std::process::id()));
    std::fs::write(&path, &dcm.body).unwrap();
    let x = lfdrr::register::xray::read_xray(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    let want = f32s.f32s();
    let (slope, _) = lfdrr::clinical::rtimage::rescale_of(&want).unwrap();
    let max_d = x
        .image
        .pixels
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs() as f64)
        .fold(0.0, f64::max);
    assert!(
        max_d <= slope / 2.0 + 1e-6,
        "max |d| {max_d}, slope {slope}"
    );
    assert_eq!((x.image.cols, x.image.rows), (PX, PX));
    assert_eq!(x.tags.sid_mm, Some(1600.0));
    assert_eq!(x.tags.gantry_deg, Some(0.0));
}
