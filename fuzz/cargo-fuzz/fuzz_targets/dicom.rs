#![no_main]
//! `cargo +nightly fuzz run dicom`: libFuzzer's bytes as one file of a dicom seed.

use lfdrr_fuzz::targets::{run_bytes, Kind, Outcome};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Outcome::Invalid(why) = run_bytes(Kind::Dicom, data) {
        assert!(data.is_empty(), "an invalid success: {why}");
    }
});
