//! The documentation's commands run. Every `lfdrr` and `curl` line of a `sh` block in README.md
//! and the guides is run, document by document in a directory of its own, on small data this
//! test makes: the thorax phantom at 8 mm stands for the CT (as MetaImage and as a DICOM series),
//! with a label map, an RT Plan on the series' frame, a list of poses and an X-ray rendered at a
//! known pose. Paths and budgets are the fixture's (`--budget` becomes 2 MiB); every flag is the
//! document's, so a renamed flag or a removed command fails here. `lfdrr serve` is started on a
//! free port and the `curl` lines after it are sent to it. Every `lfdrr ...` span in the text
//! (outside blocks) must name a command and flags that exist (checked against the CLI
//! reference, itself checked against the definitions).

#[path = "../../../tests/common/mod.rs"]
mod common;
#[path = "../../../tests/common/plan.rs"]
mod plan;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use lfdrr::geometry::{BeamGeometry, Pose};

/// The documents whose `sh` blocks run, in the order they run.
const DOCS: &[&str] = &[
    "README.md",
    "docs/getting-started.md",
    "docs/light-fields.md",
    "docs/registration.md",
    "docs/service.md",
    "docs/scale.md",
    "docs/python.md",
    "docs/geometry.md",
    "docs/formats.md",
    "docs/physics.md",
    "docs/troubleshooting.md",
    "docs/performance.md",
];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The lines of the `sh` blocks of `text`, continuation lines joined, comments dropped.
fn sh_lines(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_sh = false;
    let mut pending = String::new();
    for line in text.lines() {
        let t = line.trim_start();
        if t.starts_with("```") {
            in_sh = !in_sh && t.trim_start_matches('`').trim() == "sh";
            continue;
        }
        if !in_sh {
            continue;
        }
        let line = strip_comment(line);
        if let Some(head) = line.trim_end().strip_suffix('\\') {
            pending.push_str(head);
            pending.push(' ');
            continue;
        }
        pending.push_str(&line);
        let full = std::mem::take(&mut pending).trim().to_string();
        if !full.is_empty() {
            out.push(full);
        }
    }
    out
}

/// `line` without a trailing `# comment` (a `#` outside quotes, after a space).
fn strip_comment(line: &str) -> String {
    let (mut single, mut double) = (false, false);
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '#' if !single && !double && prev.is_whitespace() => return line[..i].to_string(),
            _ => {}
        }
        prev = c;
    }
    line.to_string()
}

/// Splits a shell line into words (single and double quotes, no expansion).
fn words(line: &str) -> Vec<String> {
    let (mut out, mut cur, mut any) = (Vec::new(), String::new(), false);
    let (mut single, mut double) = (false, false);
    for c in line.chars() {
        match c {
            '\'' if !double => {
                single = !single;
                any = true;
            }
            '"' if !single => {
                double = !double;
                any = true;
            }
            c if c.is_whitespace() && !single && !double => {
                if any || !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                }
                any = false;
            }
            c => cur.push(c),
        }
    }
    if any || !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The data the documents name, made small.
struct Fixture {
    /// Document word -> the fixture's path.
    paths: HashMap<&'static str, PathBuf>,
}

impl Fixture {
    fn make(dir: &Path) -> Fixture {
        let vol = lfdrr::volume::phantom::Phantom::thorax()
            .voxelize([40, 28, 32], [8.0; 3], 1)
            .unwrap();
        let ct = dir.join("chest.mha");
        lfdrr::volume::metaimage::write_mha(&ct, &vol).unwrap();
        let series = dir.join("ct_series");
        lfdrr::volume::dicom::write_series(&series, &vol).unwrap();
        // Labels on the CT's grid: 2 and 3 on the left and right, 25-50 in the middle.
        let mut labels = vol.clone();
        let [nx, ny, _] = vol.dims;
        for (n, v) in labels.hu.iter_mut().enumerate() {
            let i = n % nx;
            let j = (n / nx) % ny;
            *v = match i * 3 / nx {
                0 => 2.0,
                1 => (25 + j % 26) as f32,
                _ => 3.0,
            };
        }
        let label_map = dir.join("labels.mha");
        lfdrr::volume::metaimage::write_mha(&label_map, &labels).unwrap();
        let frame = frame_of_reference(&series);
        let rp = dir.join("RP.dcm");
        let iso = vol.center_mm().to_array();
        plan::write_ap_lat_plan(&rp, &frame, iso);
        let poses = dir.join("poses.txt");
        std::fs::write(
            &poses,
            "# rx,ry,rz (deg), tx,ty,tz (mm)\n0,0,0,0,0,0\n2,-1,0.5,3,-4,2\n-1,1,0,-2,2,1\n",
        )
        .unwrap();
        // The X-ray: the exact DRR at a pose near the documents' start (2,-1,0,3,-4,2), on the
        // default detector (512² over 200 mm).
        let geo = BeamGeometry::reference(vol.center_mm());
        let truth = Pose::new([1.0, -0.5, 0.5], [2.0, -3.0, 1.5]);
        let xray = lfdrr::render::exact::ExactRenderer::new(&vol).render(&geo.ray_fan(&truth));
        let kv = dir.join("kv.npy");
        std::fs::write(&kv, lfdrr::output::npy_bytes(&xray, &[512, 512])).unwrap();
        let paths = HashMap::from([
            ("chest.nii.gz", ct.clone()),
            ("chest_ct.nii.gz", ct.clone()),
            ("../shared/data/chest_ct.nii.gz", ct),
            ("dicom_dir/", series.clone()),
            ("CT_DIR/", series),
            ("chest_labels.nii.gz", label_map),
            ("RP.dcm", rp),
            ("poses.txt", poses),
            ("kv.npy", kv),
        ]);
        Fixture { paths }
    }

    /// `w` with the fixture's path for a document's file.
    fn word(&self, w: &str) -> String {
        self.paths
            .get(w)
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| w.to_string())
    }
}

/// The FrameOfReferenceUID of the series in `dir`.
fn frame_of_reference(dir: &Path) -> String {
    let first = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .min()
        .unwrap();
    let obj = dicom_object::open_file(&first).unwrap();
    obj.element(dicom_dictionary_std::tags::FRAME_OF_REFERENCE_UID)
        .unwrap()
        .to_str()
        .unwrap()
        .trim_end_matches('\0')
        .trim()
        .to_string()
}

/// A running `lfdrr serve` and the port it listens on.
struct Server {
    child: Child,
    port: u16,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts `args` (a `serve` command) on a free port and waits until `/readyz` answers 200.
fn serve(args: Vec<String>, cwd: &Path, line: &str) -> Server {
    let port = free_port();
    let mut args = args;
    match args.iter().position(|a| a == "--listen") {
        Some(i) => args[i + 1] = format!("127.0.0.1:{port}"),
        None => args.extend(["--listen".into(), format!("127.0.0.1:{port}")]),
    }
    let child = common::lfdrr()
        .args(&args)
        .current_dir(cwd)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let server = Server { child, port };
    let agent = ureq::Agent::new_with_defaults();
    let t = Instant::now();
    loop {
        let url = format!("http://127.0.0.1:{port}/readyz");
        if agent.get(&url).call().is_ok_and(|r| r.status() == 200) {
            return server;
        }
        assert!(t.elapsed() < Duration::from_secs(60), "never ready: {line}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Sends a documented `curl` line to the running server, as curl would, and writes `-o`.
fn curl(words: &[String], server: Option<&Server>, cwd: &Path, line: &str) {
    let server = server.unwrap_or_else(|| panic!("no `lfdrr serve` before: {line}"));
    let (mut method, mut headers, mut body, mut out, mut url) =
        ("GET".to_string(), Vec::new(), None, None, None);
    let mut it = words[1..].iter();
    while let Some(w) = it.next() {
        match w.as_str() {
            "-s" | "-S" | "-f" => {}
            "-X" => method = it.next().unwrap().clone(),
            "-H" => headers.push(it.next().unwrap().clone()),
            "-d" | "--data" => body = Some(it.next().unwrap().clone()),
            "-o" => out = Some(it.next().unwrap().clone()),
            u if u.contains(":8765") || u.starts_with("http") => url = Some(u.to_string()),
            other => panic!("a curl flag this test does not know ({other}): {line}"),
        }
    }
    let url = url.unwrap_or_else(|| panic!("no URL: {line}"));
    let path = url
        .split_once(":8765")
        .map(|(_, p)| p.to_string())
        .unwrap_or_else(|| panic!("not the service's port 8765: {line}"));
    let url = format!("http://127.0.0.1:{}{path}", server.port);
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let mut req = ureq::http::Request::builder()
        .method(method.as_str())
        .uri(&url);
    for h in &headers {
        let (k, v) = h.split_once(':').unwrap();
        req = req.header(k.trim(), v.trim());
    }
    let resp = agent
        .run(req.body(body.unwrap_or_default()).unwrap())
        .unwrap_or_else(|e| panic!("{line}: {e}"));
    let status = resp.status();
    let bytes = resp.into_body().read_to_vec().unwrap();
    assert_eq!(
        status,
        200,
        "{line}: {}",
        String::from_utf8_lossy(&bytes[..bytes.len().min(400)])
    );
    if let Some(o) = out {
        std::fs::write(cwd.join(o), bytes).unwrap();
    }
}

/// Runs the document's `sh` lines in `cwd`; returns how many ran.
fn run_document(doc: &str, fixture: &Fixture, cwd: &Path) -> usize {
    let text = std::fs::read_to_string(root().join(doc)).unwrap();
    let mut server: Option<Server> = None;
    let mut ran = 0;
    for line in sh_lines(&text) {
        let w = words(&line);
        match w[0].as_str() {
            "lfdrr" => {}
            "curl" => {
                curl(&w, server.as_ref(), cwd, &line);
                println!("{doc}: ok: {line}");
                ran += 1;
                continue;
            }
            // Set-up lines (apt-get, python3 -m venv, cargo, tools/...) are the machine's,
            // run by .ci/run and the README's quick start.
            _ => continue,
        }
        let mut args: Vec<String> = Vec::new();
        let mut it = w[1..].iter();
        while let Some(a) = it.next() {
            args.push(fixture.word(a));
            if a == "--budget" {
                it.next();
                args.push("2MiB".into());
            }
        }
        if args[0] == "serve" {
            drop(server.take()); // the previous one stops first
            server = Some(serve(args, cwd, &line));
            println!("{doc}: ok (serving): {line}");
            ran += 1;
            continue;
        }
        let t = Instant::now();
        let (ok, err) = common::run_status(common::lfdrr().args(&args).current_dir(cwd));
        assert!(ok, "{doc}: `{line}` failed:\n{err}");
        println!("{doc}: ok in {:.1} s: {line}", t.elapsed().as_secs_f64());
        ran += 1;
    }
    ran
}

#[test]
fn every_documented_command_runs_on_small_data() {
    let dir = common::scratch("docs", "examples");
    let data = dir.join("fixture");
    std::fs::create_dir_all(&data).unwrap();
    let fixture = Fixture::make(&data);
    let mut total = 0;
    for doc in DOCS {
        let cwd = dir.join(doc.replace('/', "_"));
        std::fs::create_dir_all(&cwd).unwrap();
        total += run_document(doc, &fixture, &cwd);
    }
    println!("{total} documented commands ran");
    assert!(total >= 20, "only {total} commands found in the documents");
}

/// The flags of each command in the CLI reference (`## lfdrr NAME` sections, `| `--flag`` rows).
fn reference_flags() -> HashMap<String, Vec<String>> {
    let text = std::fs::read_to_string(root().join("docs/reference/cli.md")).unwrap();
    let mut out: HashMap<String, Vec<String>> = HashMap::new();
    let mut current = None;
    for line in text.lines() {
        if let Some(name) = line.strip_prefix("## lfdrr ") {
            current = Some(name.trim().to_string());
            out.entry(name.trim().to_string()).or_default();
        } else if let (Some(c), Some(row)) = (&current, line.strip_prefix("| `--")) {
            let flags = out.get_mut(c).unwrap();
            // `--a`, `--alias` in the first cell.
            let cell = row.split(" | ").next().unwrap();
            for f in cell.split(", ") {
                flags.push(format!(
                    "--{}",
                    f.trim_matches('`').trim_start_matches("--")
                ));
            }
        }
    }
    out
}

#[test]
fn every_lfdrr_span_in_the_text_names_real_flags() {
    let flags = reference_flags();
    let mut checked = 0;
    for doc in DOCS {
        let text = std::fs::read_to_string(root().join(doc)).unwrap();
        for (i, span) in text.split('`').enumerate() {
            // Odd pieces are inside backticks.
            if i % 2 == 0 || !span.starts_with("lfdrr ") {
                continue;
            }
            let w = words(span);
            let Some(cmd) = w.get(1).filter(|c| !c.starts_with('-')) else {
                continue;
            };
            // `lfdrr experiment registration`: the subcommand's section.
            let sub = w.get(2).filter(|s| !s.starts_with('-'));
            let name = match sub {
                Some(s) if flags.contains_key(&format!("{cmd} {s}")) => format!("{cmd} {s}"),
                _ => cmd.clone(),
            };
            let known = flags
                .get(&name)
                .unwrap_or_else(|| panic!("{doc}: `{span}`: no command `lfdrr {name}`"));
            for f in w.iter().filter(|w| w.starts_with("--")) {
                let f = f.split('=').next().unwrap();
                assert!(
                    known.iter().any(|k| k == f) || f == "--help" || f == "--version",
                    "{doc}: `{span}`: `lfdrr {name}` has no flag {f}"
                );
            }
            checked += 1;
        }
    }
    println!("{checked} inline commands checked");
    assert!(checked > 10);
}
