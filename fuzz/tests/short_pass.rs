//! The short fixed-seed fuzz pass `.ci/run` runs: a few thousand inputs per target, failing on
//! any panic, hang, allocation beyond the bound or invalid success; and the seeds themselves
//! must read back as valid (else the mutations would start from refusals).

use std::time::Duration;

use lfdrr_fuzz::runner::{self, Config, Report};
use lfdrr_fuzz::targets::{Case, Kind, Outcome, Target};

/// Inputs per target (LFDRR_FUZZ_INPUTS overrides).
fn inputs() -> u64 {
    std::env::var("LFDRR_FUZZ_INPUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3000)
}

fn scratch(kind: Kind) -> std::path::PathBuf {
    runner::default_scratch().join(format!("test-{}", kind.name()))
}

fn pass(kind: Kind) -> Report {
    let dir = scratch(kind);
    let target = Target::new(kind, &dir.join("seeds")).expect("seeds");
    let mut config = Config::new(inputs(), 20_240_607);
    config.scratch = dir.clone();
    config.time_limit = Duration::from_secs(20);
    config.findings_dir = Some(std::env::temp_dir().join("lfdrr-fuzz-findings"));
    let rep = runner::run(target, &config).expect("the run");
    let _ = std::fs::remove_dir_all(&dir);
    eprintln!(
        "{}: {} inputs in {:.2} s ({:.0}/s): ok {}, refused {:?}, peak {} B per input (input {})",
        kind.name(),
        rep.inputs,
        rep.seconds,
        rep.inputs_per_second(),
        rep.ok,
        rep.refused,
        rep.peak_bytes,
        rep.peak_index
    );
    for (m, n) in rep.top_messages(5) {
        eprintln!("  {n:6} {m}");
    }
    assert_eq!(rep.inputs, inputs());
    assert!(
        rep.violations() == 0,
        "{}: {} panics, {} hangs, {} over the bound, {} invalid: {:#?}",
        kind.name(),
        rep.panics,
        rep.hangs,
        rep.over_bound,
        rep.invalid,
        rep.findings
    );
    // The mutations must not all die at the first check: some inputs still read, and the
    // refusals come from more than one check.
    assert!(rep.ok > 0, "{}: no input read as valid", kind.name());
    assert!(
        rep.messages.len() > 5,
        "{}: refusals {:?}",
        kind.name(),
        rep.messages
    );
    assert!(rep.peak_bytes <= rep.bound_bytes);
    rep
}

#[test]
fn every_seed_reads_back_valid() {
    let _alone = runner::exclusive();
    for kind in Kind::ALL {
        let dir = runner::default_scratch().join(format!("seeds-only-{}", kind.name()));
        let target = Target::new(kind, &dir.join("seeds")).expect("seeds");
        let root = dir.join("root");
        target.lay_out(&root).unwrap();
        for (i, s) in target.seeds.iter().enumerate() {
            let case = Case {
                seed: i,
                files: Vec::new(),
            };
            let o = target.run(&root, &case);
            assert_eq!(o, Outcome::Ok, "{} seed {}", kind.name(), s.name);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn table_chunks_round_trip() {
    let _alone = runner::exclusive();
    let v = vec![0i64, 5, -7, i64::MAX];
    let enc = lfdrr_fuzz::targets::encode_table_chunk(&v);
    assert_eq!(lfdrr_fuzz::targets::decode_table_chunk(&enc), Some(v));
}

#[test]
fn nifti() {
    pass(Kind::Nifti);
}

#[test]
fn metaimage() {
    pass(Kind::MetaImage);
}

#[test]
fn dicom() {
    pass(Kind::Dicom);
}

#[test]
fn store() {
    pass(Kind::Store);
}

#[test]
fn api() {
    pass(Kind::Api);
}

/// The byte-driven entry point of the cargo-fuzz targets: a seed's own bytes read as valid,
/// cut and junk bytes are refused.
#[test]
fn run_bytes_reads_seed_bytes() {
    let _alone = runner::exclusive();
    let dir = runner::default_scratch().join("bytes-check");
    let t = Target::new(Kind::Nifti, &dir).expect("seeds");
    let mut data = vec![0u8];
    data.extend_from_slice(&t.seeds[0].files[0].encoded());
    assert_eq!(
        lfdrr_fuzz::targets::run_bytes(Kind::Nifti, &data),
        Outcome::Ok
    );
    data.truncate(200);
    assert!(matches!(
        lfdrr_fuzz::targets::run_bytes(Kind::Nifti, &data),
        Outcome::Refused { .. }
    ));
    for kind in Kind::ALL {
        let o = lfdrr_fuzz::targets::run_bytes(kind, b"\x01junk");
        assert!(
            matches!(o, Outcome::Refused { .. }),
            "{}: {o:?}",
            kind.name()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
    for kind in Kind::ALL {
        let laid_out = runner::default_scratch().join(format!("bytes-{}", kind.name()));
        let _ = std::fs::remove_dir_all(laid_out);
    }
    let _ = std::fs::remove_dir(runner::default_scratch());
}
