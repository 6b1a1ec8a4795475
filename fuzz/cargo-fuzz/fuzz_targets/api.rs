#![no_main]
//! `cargo +nightly fuzz run api`: libFuzzer's bytes as one file of a api seed.

use lfdrr_fuzz::targets::{run_bytes, Kind, Outcome};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Outcome::Invalid(why) = run_bytes(Kind::Api, data) {
        assert!(data.is_empty(), "an invalid success: {why}");
    }
});
