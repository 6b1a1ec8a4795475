//! The fuzz bench: N inputs per target, then a Markdown table of inputs per second, outcomes
//! (ok / refusals by kind), panics, hangs, over-bound allocations and peak memory per input
//! against the bound, with the machine and the commit.
//!
//! ```text
//! cargo run -p lfdrr-fuzz --bin fuzz-bench -- --inputs 1000000 --target all --out docs/results/fuzz-bench.md
//! cargo run -p lfdrr-fuzz --bin fuzz-bench -- --target dicom --replay 123   # one input, verbose
//! ```

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use lfdrr_fuzz::runner::{self, Config, Report};
use lfdrr_fuzz::targets::{Kind, Target};

struct Args {
    inputs: u64,
    first: u64,
    targets: Vec<Kind>,
    seed: u64,
    out: Option<PathBuf>,
    time_limit_s: f64,
    bound_mib: usize,
    replay: Option<u64>,
    findings: PathBuf,
    max_minutes: Option<f64>,
}

fn usage() -> &'static str {
    "fuzz-bench [--inputs N] [--first INDEX] [--target all|nifti,metaimage,dicom,store,api] [--seed S] \
     [--out FILE.md] [--time-limit-s T] [--bound-mib M] [--findings DIR] [--max-minutes M per \
     target] [--replay INDEX]"
}

fn parse_args() -> Result<Args> {
    let mut a = Args {
        inputs: 10_000,
        first: 0,
        targets: Kind::ALL.to_vec(),
        seed: 0x1fd_f022,
        out: None,
        time_limit_s: 10.0,
        bound_mib: runner::DEFAULT_BOUND_BYTES >> 20,
        replay: None,
        findings: PathBuf::from("target/fuzz-findings"),
        max_minutes: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || {
            it.next()
                .with_context(|| format!("{flag} needs a value\n{}", usage()))
        };
        match flag.as_str() {
            "--inputs" => a.inputs = value()?.replace('_', "").parse()?,
            "--target" => {
                let v = value()?;
                a.targets = if v == "all" {
                    Kind::ALL.to_vec()
                } else {
                    v.split(',')
                        .map(|t| Kind::parse(t).with_context(|| format!("unknown target {t}")))
                        .collect::<Result<_>>()?
                };
            }
            "--first" => a.first = value()?.replace('_', "").parse()?,
            "--seed" => a.seed = value()?.parse()?,
            "--out" => a.out = Some(value()?.into()),
            "--time-limit-s" => a.time_limit_s = value()?.parse()?,
            "--bound-mib" => a.bound_mib = value()?.parse()?,
            "--findings" => a.findings = value()?.into(),
            "--replay" => a.replay = Some(value()?.parse()?),
            "--max-minutes" => a.max_minutes = Some(value()?.parse()?),
            "-h" | "--help" => {
                println!("{}", usage());
                std::process::exit(0);
            }
            other => bail!("unknown argument {other}\n{}", usage()),
        }
    }
    Ok(a)
}

fn main() -> Result<()> {
    let a = parse_args()?;
    let scratch = runner::default_scratch();
    let mut config = Config::new(a.inputs, a.seed);
    config.time_limit = Duration::from_secs_f64(a.time_limit_s);
    config.bound_bytes = a.bound_mib << 20;
    config.scratch = scratch.clone();
    config.findings_dir = Some(a.findings.clone());
    config.progress_every = (a.inputs / 20).max(1000);
    config.first = a.first;
    config.max_duration = a.max_minutes.map(|m| Duration::from_secs_f64(m * 60.0));

    if let Some(index) = a.replay {
        let kind = a.targets[0];
        let target = Target::new(kind, &scratch.join("seeds"))?;
        let case = runner::input(&target, a.seed, index);
        eprintln!(
            "{} input {index}: seed {}, files {:?}",
            kind.name(),
            target.seeds[case.seed].name,
            case.files
                .iter()
                .map(|(n, b)| (n.clone(), b.as_ref().map(Vec::len)))
                .collect::<Vec<_>>()
        );
        let root = scratch.join("replay");
        std::fs::create_dir_all(&root)?;
        target.lay_out(&root)?;
        target.apply(&root, &case)?;
        eprintln!("files under {}", root.join(case.seed.to_string()).display());
        let outcome = target.run(&root, &case);
        println!("{outcome:?}");
        return Ok(());
    }

    eprintln!(
        "inputs under {} (an input that aborts the process stays there); findings to {}",
        scratch.display(),
        a.findings.display()
    );
    let mut reports = Vec::new();
    for kind in &a.targets {
        let target = Target::new(*kind, &scratch.join("seeds"))?;
        let rep = runner::run(target, &config)?;
        eprintln!(
            "{}: {} inputs in {:.1} s ({:.0}/s), ok {}, refused {:?}, panics {}, hangs {}, \
             over-bound {}, invalid {}, peak {} B/input",
            kind.name(),
            rep.inputs,
            rep.seconds,
            rep.inputs_per_second(),
            rep.ok,
            rep.refused,
            rep.panics,
            rep.hangs,
            rep.over_bound,
            rep.invalid,
            rep.peak_bytes
        );
        reports.push(rep);
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let md = markdown(&a, &reports);
    match &a.out {
        Some(p) => {
            std::fs::write(p, &md).with_context(|| p.display().to_string())?;
            eprintln!("wrote {}", p.display());
        }
        None => print!("{md}"),
    }
    if reports.iter().any(|r| r.violations() > 0) {
        bail!(
            "property violations found (see above and {})",
            a.findings.display()
        );
    }
    Ok(())
}

fn mib(b: usize) -> String {
    if b >= 1 << 20 {
        format!("{:.1} MiB", b as f64 / (1 << 20) as f64)
    } else {
        format!("{:.1} KiB", b as f64 / 1024.0)
    }
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

fn peak_rss() -> String {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM"))
                .map(|l| l.trim_start_matches("VmHWM:").trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn git(args: &[&str]) -> String {
    std::process::Command::new("git")
        .args(args)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

fn markdown(a: &Args, reports: &[Report]) -> String {
    let mut s = String::new();
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let dirty = if git(&["status", "--porcelain", "--untracked-files=no"]).is_empty() {
        ""
    } else {
        " (with uncommitted changes)"
    };
    let profile = if cfg!(debug_assertions) {
        "dev profile (opt-level 2, overflow checks and debug assertions on)"
    } else {
        "release profile"
    };
    let command: Vec<String> = std::env::args().skip(1).collect();
    let date = std::process::Command::new("date")
        .args(["-u", "+%Y-%m-%d %H:%M UTC"])
        .output()
        .ok()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown date".into());
    let _ = writeln!(s, "# Fuzzing the readers\n");
    let _ = writeln!(
        s,
        "Written by `cargo run -p lfdrr-fuzz --bin fuzz-bench -- {}` on {date}. What each target \
         feeds and the property it checks: [docs/fuzzing.md](../fuzzing.md). Every input is \
         held to: an error or a valid result; never a panic, a hang past the time limit, or an \
         allocation past the bound.\n",
        command.join(" ")
    );
    let _ = writeln!(s, "| target | reader | inputs | s | inputs/s | ok | refused by kind | panics | hangs | over bound | invalid ok | peak live / input | largest alloc | bound |");
    let _ = writeln!(
        s,
        "|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in reports {
        let kinds: Vec<String> = r.refused.iter().map(|(k, n)| format!("{k} {n}")).collect();
        let _ = writeln!(
            s,
            "| {} | `{}` | {} | {:.1} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.kind.name(),
            r.kind.entry_point(),
            r.inputs,
            r.seconds,
            r.inputs_per_second(),
            r.ok,
            kinds.join(", "),
            r.panics,
            r.hangs,
            r.over_bound,
            r.invalid,
            mib(r.peak_bytes),
            mib(r.largest_alloc),
            mib(r.bound_bytes),
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "Machine: {} ({cores} cores). Commit {}{dirty}, {profile}. Seed {:#x}, {} inputs per target \
         asked, time limit {} s per input. Process peak RSS {}.",
        cpu_model(),
        git(&["rev-parse", "--short", "HEAD"]),
        a.seed,
        a.inputs,
        a.time_limit_s,
        peak_rss()
    );
    let _ = writeln!(s);
    for r in reports {
        let _ = writeln!(
            s,
            "**{}** ({} seeds, largest {}; slowest input {:.1} ms; peak memory at input {}), most \
             frequent refusals:",
            r.kind.name(),
            r.seeds,
            mib(r.largest_seed_bytes),
            r.slowest.as_secs_f64() * 1e3,
            r.peak_index
        );
        let _ = writeln!(s);
        for (m, n) in r.top_messages(6) {
            let _ = writeln!(s, "- {n}: `{}`", m.replace('`', "'"));
        }
        for f in &r.findings {
            let _ = writeln!(
                s,
                "- FINDING input {} ({}, seed {}): {}",
                f.index, f.what, f.seed_name, f.detail
            );
        }
        let _ = writeln!(s);
    }
    s
}
