//! The in-process runner: draws input `i` of a target from a generator seeded by `(seed, target,
//! i)`, runs the reader on it in a worker thread under `catch_unwind` with the allocation bound
//! armed, and waits for it at most the time limit (a watchdog: past it the input is a hang, the
//! stuck worker is abandoned and a fresh one takes over). Counts outcomes; keeps every finding
//! (panic, hang, over-bound allocation, invalid success) with the files that reproduce it.

use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use rand::SeedableRng;

use crate::alloc::{self, InputMemory};
use crate::mutate::Rand;
use crate::targets::{Case, Kind, Outcome, Target};

/// The memory bound per input: 256 MiB live above what was live before it (see
/// docs/results/fuzz-bench.md for why).
pub const DEFAULT_BOUND_BYTES: usize = 256 << 20;

/// How a run goes.
#[derive(Clone, Debug)]
pub struct Config {
    pub inputs: u64,
    /// The index of the first input (a run can continue another: inputs `first..first+inputs`).
    pub first: u64,
    pub seed: u64,
    /// An input still running after this long is a hang.
    pub time_limit: Duration,
    /// Live bytes one input may add (see [`DEFAULT_BOUND_BYTES`]).
    pub bound_bytes: usize,
    /// Where inputs are written (a tmpfs: /dev/shm when there is one).
    pub scratch: PathBuf,
    /// Where findings are saved (their files and a note), if anywhere.
    pub findings_dir: Option<PathBuf>,
    /// Progress lines every this many inputs (0: none).
    pub progress_every: u64,
    /// Stop after this long even if fewer inputs ran (the report says how many did).
    pub max_duration: Option<Duration>,
}

impl Config {
    /// `inputs` inputs from `seed`, 10 s per input, the default bound, under /dev/shm (or the
    /// temp dir).
    pub fn new(inputs: u64, seed: u64) -> Self {
        Config {
            inputs,
            first: 0,
            seed,
            time_limit: Duration::from_secs(10),
            bound_bytes: DEFAULT_BOUND_BYTES,
            scratch: default_scratch(),
            findings_dir: None,
            progress_every: 0,
            max_duration: None,
        }
    }
}

/// /dev/shm/lfdrr-fuzz-PID when /dev/shm is a folder, else the temp dir's.
pub fn default_scratch() -> PathBuf {
    let shm = Path::new("/dev/shm");
    let base = if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    base.join(format!("lfdrr-fuzz-{}", std::process::id()))
}

/// One property violation.
#[derive(Clone, Debug)]
pub struct Finding {
    pub index: u64,
    /// `panic`, `hang`, `over-bound` or `invalid`.
    pub what: &'static str,
    pub detail: String,
    /// The seed the input derives from.
    pub seed_name: String,
    /// Where its files were saved.
    pub saved: Option<PathBuf>,
}

/// What a run of one target found.
#[derive(Clone, Debug)]
pub struct Report {
    pub kind: Kind,
    pub seeds: usize,
    pub largest_seed_bytes: usize,
    pub inputs: u64,
    pub ok: u64,
    /// Refusals by kind (the `lfdrr::Error` variant, or the HTTP status).
    pub refused: BTreeMap<String, u64>,
    /// Refusal messages with numbers and paths blanked, counted (at most [`MAX_MESSAGES`]).
    pub messages: BTreeMap<String, u64>,
    pub panics: u64,
    pub hangs: u64,
    pub over_bound: u64,
    pub invalid: u64,
    pub findings: Vec<Finding>,
    /// The most live bytes any one input added, and that input.
    pub peak_bytes: usize,
    pub peak_index: u64,
    /// The largest single allocation of any input.
    pub largest_alloc: usize,
    /// The slowest input.
    pub slowest: Duration,
    pub seconds: f64,
    pub bound_bytes: usize,
}

/// Distinct messages kept per report.
pub const MAX_MESSAGES: usize = 4000;

impl Report {
    pub fn inputs_per_second(&self) -> f64 {
        self.inputs as f64 / self.seconds.max(1e-9)
    }

    /// Panics, hangs, over-bound allocations and invalid successes.
    pub fn violations(&self) -> u64 {
        self.panics + self.hangs + self.over_bound + self.invalid
    }

    /// The `n` most frequent refusal messages.
    pub fn top_messages(&self, n: usize) -> Vec<(String, u64)> {
        let mut v: Vec<(String, u64)> =
            self.messages.iter().map(|(m, c)| (m.clone(), *c)).collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v.truncate(n);
        v
    }
}

/// The generator of input `index` of `kind` in a run seeded with `seed`.
pub fn input_rng(seed: u64, kind: Kind, index: u64) -> Rand {
    let mut x = seed ^ ((kind as u64 + 1) << 56) ^ index.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    // splitmix64 finaliser, so that neighbouring indices give unrelated streams
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    Rand::seed_from_u64(x ^ (x >> 31))
}

/// Runs serialise: the allocator's counters and the panic hook are process-wide.
static RUN_LOCK: Mutex<()> = Mutex::new(());
/// The last panic's message and location (set by the hook installed during a run).
static LAST_PANIC: Mutex<Option<String>> = Mutex::new(None);

type Done = (
    u64,
    std::result::Result<Outcome, String>,
    InputMemory,
    Duration,
);

struct Worker {
    tx: Sender<(u64, Case)>,
    rx: Receiver<Done>,
    root: PathBuf,
}

fn spawn_worker(target: &Arc<Target>, root: PathBuf, bound: usize) -> Result<Worker> {
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).with_context(|| root.display().to_string())?;
    target.lay_out(&root)?;
    let (tx, in_rx) = channel::<(u64, Case)>();
    let (out_tx, rx) = channel::<Done>();
    let t = Arc::clone(target);
    let r = root.clone();
    std::thread::Builder::new()
        .name(format!("fuzz-{}", target.kind.name()))
        .spawn(move || {
            for (index, case) in in_rx {
                let start = Instant::now();
                let applied = t.apply(&r, &case);
                let base = alloc::begin_input(bound);
                let result = match applied {
                    Err(e) => Ok(Outcome::Refused {
                        kind: "harness-io".into(),
                        message: e.to_string(),
                    }),
                    Ok(()) => catch_unwind(AssertUnwindSafe(|| t.run(&r, &case))).map_err(|p| {
                        LAST_PANIC
                            .lock()
                            .unwrap_or_else(|e| e.into_inner())
                            .take()
                            .unwrap_or_else(|| panic_text(&p))
                    }),
                };
                let mem = alloc::end_input(base);
                let _ = t.restore(&r, &case);
                if out_tx.send((index, result, mem, start.elapsed())).is_err() {
                    break;
                }
            }
        })?;
    Ok(Worker { tx, rx, root })
}

fn panic_text(p: &Box<dyn std::any::Any + Send>) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(non-string panic)".into())
}

/// Builds input `index` of `target` (for a replay).
pub fn input(target: &Target, seed: u64, index: u64) -> Case {
    target.mutate(&mut input_rng(seed, target.kind, index))
}

/// Holds off every run while the guard lives (for code that must not allocate under another
/// run's bound, or be counted in its peak: e.g. a test beside the runs).
pub fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    RUN_LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs `config.inputs` inputs of `target`.
pub fn run(target: Target, config: &Config) -> Result<Report> {
    let _lock = exclusive();
    let kind = target.kind;
    let target = Arc::new(target);
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        *LAST_PANIC.lock().unwrap_or_else(|e| e.into_inner()) = Some(info.to_string());
    }));
    let result = run_locked(&target, kind, config);
    std::panic::set_hook(previous_hook);
    result
}

fn run_locked(target: &Arc<Target>, kind: Kind, config: &Config) -> Result<Report> {
    let base = config.scratch.join(kind.name());
    let mut generation = 0;
    let mut worker = spawn_worker(target, base.join("g0"), config.bound_bytes)?;
    let mut rep = Report {
        kind,
        seeds: target.seeds.len(),
        largest_seed_bytes: target.largest_seed_bytes(),
        inputs: 0,
        ok: 0,
        refused: BTreeMap::new(),
        messages: BTreeMap::new(),
        panics: 0,
        hangs: 0,
        over_bound: 0,
        invalid: 0,
        findings: Vec::new(),
        peak_bytes: 0,
        peak_index: 0,
        largest_alloc: 0,
        slowest: Duration::ZERO,
        seconds: 0.0,
        bound_bytes: config.bound_bytes,
    };
    // LFDRR_FUZZ_TRACE=1 names every input before it runs (to find one that aborts).
    let trace = std::env::var("LFDRR_FUZZ_TRACE").is_ok_and(|v| v == "1");
    let t0 = Instant::now();
    for index in config.first..config.first + config.inputs {
        if config.max_duration.is_some_and(|d| t0.elapsed() > d) {
            eprintln!(
                "{}: stopping after {} inputs (time budget)",
                kind.name(),
                index - config.first
            );
            break;
        }
        let case = input(target, config.seed, index);
        if trace {
            eprintln!("{} input {index}: {:?}", kind.name(), case_summary(&case));
        }
        worker
            .tx
            .send((index, case.clone()))
            .context("the worker is gone")?;
        let done = match worker.rx.recv_timeout(config.time_limit) {
            Ok(d) => d,
            Err(RecvTimeoutError::Timeout) => {
                rep.inputs += 1;
                rep.hangs += 1;
                let detail = format!("still running after {:?}", config.time_limit);
                record(&mut rep, config, target, index, "hang", detail, &case);
                // The stuck worker is left behind; a fresh one gets a fresh folder.
                generation += 1;
                let root = base.join(format!("g{generation}"));
                worker = spawn_worker(target, root, config.bound_bytes)?;
                if rep.hangs >= 5 {
                    anyhow::bail!("{}: 5 hangs, stopping: {:?}", kind.name(), rep.findings);
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => anyhow::bail!("the worker died"),
        };
        let (_, result, mem, took) = done;
        rep.inputs += 1;
        if mem.peak_bytes > rep.peak_bytes {
            rep.peak_bytes = mem.peak_bytes;
            rep.peak_index = index;
        }
        rep.largest_alloc = rep.largest_alloc.max(mem.largest_bytes);
        rep.slowest = rep.slowest.max(took);
        if mem.refused_bytes > 0 {
            rep.over_bound += 1;
            let detail = format!(
                "asked for {} bytes with {} live (bound {} bytes above the input's start); outcome \
                 {:?}",
                mem.refused_bytes,
                mem.peak_bytes,
                config.bound_bytes,
                result
                    .as_ref()
                    .map(|o| short(o, &worker.root))
                    .map_err(|p| p.clone())
            );
            record(&mut rep, config, target, index, "over-bound", detail, &case);
        }
        match result {
            Err(msg) => {
                rep.panics += 1;
                record(&mut rep, config, target, index, "panic", msg, &case);
            }
            Ok(Outcome::Ok) => rep.ok += 1,
            Ok(Outcome::Invalid(why)) => {
                rep.invalid += 1;
                record(&mut rep, config, target, index, "invalid", why, &case);
            }
            Ok(Outcome::Refused { kind, message }) => {
                *rep.refused.entry(kind).or_default() += 1;
                let m = normalise(&message, &worker.root);
                if rep.messages.len() < MAX_MESSAGES || rep.messages.contains_key(&m) {
                    *rep.messages.entry(m).or_default() += 1;
                } else {
                    *rep.messages.entry("(other messages)".into()).or_default() += 1;
                }
            }
        }
        if config.progress_every > 0 && (index + 1) % config.progress_every == 0 {
            eprintln!(
                "{}: {} inputs, {:.0}/s, ok {}, refused {:?}, violations {}",
                kind.name(),
                index + 1,
                (index + 1) as f64 / t0.elapsed().as_secs_f64(),
                rep.ok,
                rep.refused,
                rep.violations()
            );
        }
    }
    rep.seconds = t0.elapsed().as_secs_f64();
    drop(worker.tx);
    let _ = std::fs::remove_dir_all(&base);
    Ok(rep)
}

/// The files a case changes and their sizes.
pub fn case_summary(case: &Case) -> Vec<(String, Option<usize>)> {
    case.files
        .iter()
        .map(|(n, b)| (n.clone(), b.as_ref().map(Vec::len)))
        .collect()
}

fn short(o: &Outcome, root: &Path) -> String {
    match o {
        Outcome::Ok => "ok".into(),
        Outcome::Refused { kind, message } => format!("{kind}: {}", normalise(message, root)),
        Outcome::Invalid(w) => format!("invalid: {w}"),
    }
}

/// A message with the scratch folder removed and digits blanked (so that messages group).
pub fn normalise(message: &str, root: &Path) -> String {
    let m = message.replace(&format!("{}/", root.display()), "");
    let mut out = String::with_capacity(m.len());
    let mut last_digit = false;
    for c in m.chars() {
        if c.is_ascii_digit() {
            if !last_digit {
                out.push('#');
            }
            last_digit = true;
        } else {
            out.push(c);
            last_digit = false;
        }
    }
    out.chars().take(110).collect()
}

fn record(
    rep: &mut Report,
    config: &Config,
    target: &Target,
    index: u64,
    what: &'static str,
    detail: String,
    case: &Case,
) {
    let seed_name = target.seeds[case.seed].name.clone();
    eprintln!(
        "FINDING {} #{index} ({what}, seed {seed_name}): {detail}",
        target.kind.name()
    );
    let saved = config
        .findings_dir
        .as_ref()
        .and_then(|d| save(d, target, index, what, &detail, case).ok());
    if rep.findings.len() < 100 {
        rep.findings.push(Finding {
            index,
            what,
            detail,
            seed_name,
            saved,
        });
    }
}

/// Writes the input's whole seed folder with the case applied, and a note, under `dir`.
fn save(
    dir: &Path,
    target: &Target,
    index: u64,
    what: &str,
    detail: &str,
    case: &Case,
) -> Result<PathBuf> {
    let out = dir.join(format!("{}-{index}-{what}", target.kind.name()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out)?;
    let seed = &target.seeds[case.seed];
    for f in &seed.files {
        let p = out.join(&f.name);
        std::fs::create_dir_all(p.parent().expect("parent"))?;
        std::fs::write(&p, f.encoded())?;
    }
    for (name, bytes) in &case.files {
        let p = out.join(name);
        match bytes {
            Some(b) => {
                std::fs::create_dir_all(p.parent().expect("parent"))?;
                std::fs::write(&p, b)?;
            }
            None => {
                let _ = std::fs::remove_file(&p);
            }
        }
    }
    std::fs::write(
        out.join("FINDING.txt"),
        format!(
            "target {}\ninput {index}\nseed {}\nentry {}\n{what}: {detail}\n",
            target.kind.name(),
            seed.name,
            seed.entry
        ),
    )?;
    Ok(out)
}
