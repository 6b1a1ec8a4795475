//! Light fields on S3-compatible object storage, against a real S3 server (moto's server mode,
//! started here on a free port): a bake to `s3://` holds the same objects, byte for byte, as
//! the same bake into a folder, and renders the same DRRs bit for bit; a bake killed (SIGKILL)
//! in the middle resumes and finishes equal; shards on object storage finish equal.
//!
//! moto is found as `LFDRR_MOTO_PYTHON -m moto.server` (default `python3`); `.ci/run` installs
//! it and sets `LFDRR_REQUIRE_MOTO=1`, so there the tests must run. Elsewhere they say why they
//! did not and return.

#[path = "../../../tests/common/mod.rs"]
mod common;

use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::lfdrr;

/// A moto S3 server on loopback, killed when dropped.
struct S3Server {
    child: Child,
    port: u16,
}

impl Drop for S3Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl S3Server {
    /// Starts one, or returns None (saying why) where moto is not installed and not required.
    fn start() -> Option<S3Server> {
        let python = std::env::var("LFDRR_MOTO_PYTHON").unwrap_or_else(|_| "python3".into());
        let has_moto = Command::new(&python)
            .args(["-c", "import moto.server, flask"])
            .status()
            .is_ok_and(|s| s.success());
        if !has_moto {
            let why =
                format!("`{python} -m moto.server` is not available (pip install 'moto[server]')");
            assert!(
                std::env::var("LFDRR_REQUIRE_MOTO").as_deref() != Ok("1"),
                "moto is required here (LFDRR_REQUIRE_MOTO=1): {why}"
            );
            eprintln!("SKIPPED: {why}");
            return None;
        }
        let port = TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let child = Command::new(&python)
            .args([
                "-m",
                "moto.server",
                "-H",
                "127.0.0.1",
                "-p",
                &port.to_string(),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("moto starts");
        let server = S3Server { child, port };
        let t = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(t.elapsed() < Duration::from_secs(60), "moto did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        Some(server)
    }

    fn endpoint(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// Runs `script` with boto3 (moto's own dependency) configured for this server.
    fn boto3(&self, script: &str) -> String {
        let python = std::env::var("LFDRR_MOTO_PYTHON").unwrap_or_else(|_| "python3".into());
        let prelude = format!(
            "import boto3, os, sys\ns3 = boto3.client('s3', endpoint_url='{}', \
             aws_access_key_id='testing', aws_secret_access_key='testing', \
             region_name='us-east-1')\n",
            self.endpoint()
        );
        let out = Command::new(python)
            .args(["-c", &(prelude + script)])
            .output()
            .expect("python runs");
        assert!(
            out.status.success(),
            "boto3: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn create_bucket(&self, name: &str) {
        self.boto3(&format!("s3.create_bucket(Bucket='{name}')"));
    }

    /// The keys under `prefix/`, relative to it.
    fn keys(&self, bucket: &str, prefix: &str) -> Vec<String> {
        let listed = self.boto3(&format!(
            "p = s3.get_paginator('list_objects_v2')\n\
             for page in p.paginate(Bucket='{bucket}', Prefix='{prefix}/'):\n    \
             for o in page.get('Contents', []): print(o['Key'][len('{prefix}/'):])"
        ));
        listed.lines().map(str::to_string).collect()
    }

    /// Every object under `prefix/` with its bytes, relative to it, sorted (downloaded into
    /// `scratch`).
    fn objects(&self, bucket: &str, prefix: &str, scratch: &Path) -> Vec<(String, Vec<u8>)> {
        let dest = scratch.join(format!("download-{}", prefix.replace('/', "_")));
        let _ = std::fs::remove_dir_all(&dest);
        std::fs::create_dir_all(&dest).unwrap();
        self.boto3(&format!(
            "p = s3.get_paginator('list_objects_v2')\n\
             for page in p.paginate(Bucket='{bucket}', Prefix='{prefix}/'):\n    \
             for o in page.get('Contents', []):\n        \
             f = os.path.join('{}', o['Key'][len('{prefix}/'):])\n        \
             os.makedirs(os.path.dirname(f), exist_ok=True)\n        \
             s3.download_file('{bucket}', o['Key'], f)",
            dest.display()
        ));
        common::files(&dest)
    }

    /// `lfdrr` with the standard AWS variables pointing at this server.
    fn lfdrr(&self) -> Command {
        let mut cmd = lfdrr();
        cmd.env("AWS_ENDPOINT_URL", self.endpoint())
            .env("AWS_ACCESS_KEY_ID", "testing")
            .env("AWS_SECRET_ACCESS_KEY", "testing")
            .env("AWS_REGION", "us-east-1");
        cmd
    }
}

fn assert_same(local: &[(String, Vec<u8>)], remote: &[(String, Vec<u8>)]) {
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|f| f.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(local), names(remote), "the same objects as files");
    for ((name, a), (_, b)) in local.iter().zip(remote) {
        assert!(a == b, "{name} differs");
    }
}

/// The arguments of a small fixed 2PP bake in blocks of `block` rays.
fn bake_args(ct: &Path, block: u32, step_mm: u32) -> Vec<String> {
    let mut v: Vec<String> = ["bake", "--ct"].map(String::from).to_vec();
    v.push(ct.display().to_string());
    for (k, x) in [
        ("--z-st", "-60".to_string()),
        ("--z-uv", "60".to_string()),
        ("--st-step", step_mm.to_string()),
        ("--uv-step", step_mm.to_string()),
        ("--sample", "u16".to_string()),
        ("--block-samples", block.to_string()),
    ] {
        v.push(k.into());
        v.push(x);
    }
    v
}

fn ok(cmd: &mut Command) -> String {
    let out = cmd.output().expect("lfdrr runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{text}");
    text
}

#[test]
fn bake_to_s3_renders_and_stores_as_a_folder_does() {
    let Some(s3) = S3Server::start() else { return };
    s3.create_bucket("fields");
    let d = common::scratch("object-store", "equal");
    let ct = common::thorax_mha(&d);
    let local = d.join("f.zarr");
    ok(lfdrr()
        .args(bake_args(&ct, 4000, 12))
        .arg("--out")
        .arg(&local));
    ok(s3
        .lfdrr()
        .args(bake_args(&ct, 4000, 12))
        .args(["--out", "s3://fields/ct/f.zarr"]));
    assert_same(
        &common::files(&local),
        &s3.objects("fields", "ct/f.zarr", &d),
    );
    assert!(
        s3.keys("fields", "ct/f.zarr.partial").is_empty(),
        "nothing left of the partial"
    );

    let render = |cmd: &mut Command, lf: &str, out: &Path| {
        ok(cmd
            .args(["render", "--lf", lf, "--pixels", "48"])
            .args(["--pose", "2,-3,1,8,-6,10", "--out"])
            .arg(out))
    };
    let (a, b) = (d.join("local.npy"), d.join("s3.npy"));
    render(&mut lfdrr(), local.to_str().unwrap(), &a);
    render(&mut s3.lfdrr(), "s3://fields/ct/f.zarr", &b);
    let (a, b) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    assert!(a.len() > 48 * 48 * 4 && a == b, "the same DRR bit for bit");

    // Refusals name the location: a store that is not there, a URL without a key, another
    // bake's settings, and a finished store with mode create.
    let out = s3
        .lfdrr()
        .args([
            "render",
            "--lf",
            "s3://fields/none.zarr",
            "--pose",
            "0,0,0,0,0,0",
        ])
        .args(["--out"])
        .arg(d.join("x.npy"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("s3://fields/none.zarr")
            && err.contains("no light-field store"),
        "{err}"
    );
    let out = s3
        .lfdrr()
        .args(bake_args(&ct, 4000, 12))
        .args(["--out", "s3://fields"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("s3://BUCKET/KEY"),
        "{err}"
    );
    let out = s3
        .lfdrr()
        .args(bake_args(&ct, 4000, 12))
        .args(["--out", "s3://fields/ct/f.zarr"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("already exists") && err.contains("mode resume"),
        "{err}"
    );
    let kept = ok(s3.lfdrr().args(bake_args(&ct, 4000, 12)).args([
        "--mode",
        "resume",
        "--out",
        "s3://fields/ct/f.zarr",
    ]));
    assert!(kept.contains("kept s3://fields/ct/f.zarr"), "{kept}");
}

#[test]
fn a_killed_bake_on_s3_resumes_and_shards_finish_there() {
    let Some(s3) = S3Server::start() else { return };
    s3.create_bucket("fields");
    let d = common::scratch("object-store", "resume");
    let ct = common::thorax_mha(&d);
    // 6 mm steps, a block per row of windows: tens of blocks.
    let local = d.join("f.zarr");
    ok(lfdrr()
        .args(bake_args(&ct, 500, 6))
        .arg("--out")
        .arg(&local));
    let want = common::files(&local);
    let n_blocks = want
        .iter()
        .filter(|f| f.0.starts_with("samples/c/"))
        .count();
    assert!(n_blocks > 40, "{n_blocks} blocks");

    // Killed (SIGKILL) once its log says the fifth block is written.
    let mut child = s3
        .lfdrr()
        .args(bake_args(&ct, 500, 6))
        .args(["--out", "s3://fields/k.zarr"])
        .env("RUST_LOG", "lfdrr=debug")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let log = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut written = 0;
    for line in std::io::BufRead::lines(log) {
        if line.unwrap().contains(" written (") {
            written += 1;
            if written == 5 {
                break;
            }
        }
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let on_s3 = s3
        .keys("fields", "k.zarr.partial")
        .iter()
        .filter(|k| k.starts_with("samples/c/"))
        .count();
    assert!(
        written == 5 && (5..n_blocks).contains(&on_s3),
        "killed midway: {on_s3} of {n_blocks} blocks on S3"
    );
    let log = ok(s3
        .lfdrr()
        .args(bake_args(&ct, 500, 6))
        .args(["--out", "s3://fields/k.zarr"]));
    assert!(log.contains("resuming"), "{log}");
    assert_same(&want, &s3.objects("fields", "k.zarr", &d));

    // Two shards at once into the bucket, then --finish: the same objects again.
    let shards: Vec<_> = ["1/2", "2/2"]
        .iter()
        .map(|sh| {
            s3.lfdrr()
                .args(bake_args(&ct, 500, 6))
                .args(["--shard", sh, "--out", "s3://fields/s.zarr"])
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for c in shards {
        let out = c.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = ok(s3.lfdrr().args(["bake", "--finish", "s3://fields/s.zarr"]));
    assert!(text.contains("finished s3://fields/s.zarr"), "{text}");
    assert_same(&want, &s3.objects("fields", "s.zarr", &d));
}

/// `lfdrr serve` of `lf` on a free port: the child and its base URL, once its log says where
/// it listens (it answers `/readyz` 503 until its fields are resident).
fn spawn_replica(s3: &S3Server, lf: &str) -> (Child, String) {
    use std::io::BufRead;
    let mut child = s3
        .lfdrr()
        .args(["serve", "--lf", lf, "--listen", "127.0.0.1:0"])
        .env("RUST_LOG", "lfdrr=info,lfdrr_service=info")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = std::io::BufReader::new(child.stderr.take().unwrap()).lines();
    let addr = loop {
        let line = lines
            .next()
            .expect("serve exited before listening")
            .unwrap();
        if let Some(rest) = line.split("listening on ").nth(1) {
            break rest.split(';').next().unwrap().to_string();
        }
    };
    // Keep draining its log so that it never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (child, format!("http://{addr}"))
}

#[test]
fn replicas_on_one_s3_field_serve_the_same_drrs() {
    let Some(s3) = S3Server::start() else { return };
    s3.create_bucket("fields");
    let d = common::scratch("object-store", "replicas");
    let ct = common::thorax_mha(&d);
    ok(s3
        .lfdrr()
        .args(bake_args(&ct, 4000, 12))
        .args(["--out", "s3://fields/r/chest.zarr"]));
    let replicas: Vec<(Child, String)> = (0..2)
        .map(|_| spawn_replica(&s3, "chest=s3://fields/r/chest.zarr"))
        .collect();
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    for (_, base) in &replicas {
        // Not ready until its field is resident: 503 `loading`, then 200 `ready`.
        let t = Instant::now();
        loop {
            let mut resp = agent.get(format!("{base}/readyz")).call().unwrap();
            let status = resp.status().as_u16();
            let body = resp.body_mut().read_to_string().unwrap();
            if status == 200 {
                assert!(
                    body.contains("\"ready\"") && body.contains("chest"),
                    "{body}"
                );
                break;
            }
            assert!(
                status == 503 && body.contains("\"loading\""),
                "{status} {body}"
            );
            assert!(t.elapsed() < Duration::from_secs(120), "never ready");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let body = r#"{"field":"chest","pose":[2,-3,1,8,-6,10],"format":"npy","quantity":"wepl","detector":{"pixels":[48,40],"field_mm":[200,200]}}"#;
    let drrs: Vec<Vec<u8>> = replicas
        .iter()
        .map(|(_, base)| {
            let mut resp = agent
                .post(format!("{base}/v1/drr"))
                .header("Content-Type", "application/json")
                .send(body)
                .unwrap();
            assert_eq!(resp.status().as_u16(), 200);
            resp.body_mut().read_to_vec().unwrap()
        })
        .collect();
    assert!(
        drrs[0].len() > 48 * 40 * 4 && drrs[0] == drrs[1],
        "byte-identical DRRs"
    );
    let cli = d.join("cli.npy");
    ok(s3
        .lfdrr()
        .args([
            "render",
            "--lf",
            "s3://fields/r/chest.zarr",
            "--pixels",
            "48,40",
        ])
        .args(["--field", "200", "--quantity", "wepl"])
        .args(["--pose", "2,-3,1,8,-6,10", "--out"])
        .arg(&cli));
    assert_eq!(std::fs::read(cli).unwrap(), drrs[0], "the CLI's DRR too");
    for (mut child, _) in replicas {
        let _ = child.kill();
        let _ = child.wait();
    }
}
