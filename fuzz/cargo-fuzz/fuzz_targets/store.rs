#![no_main]
//! `cargo +nightly fuzz run store`: libFuzzer's bytes as one file of a store seed.

use lfdrr_fuzz::targets::{run_bytes, Kind, Outcome};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Outcome::Invalid(why) = run_bytes(Kind::Store, data) {
        assert!(data.is_empty(), "an invalid success: {why}");
    }
});
