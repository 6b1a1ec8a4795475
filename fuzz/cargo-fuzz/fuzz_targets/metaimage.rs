#![no_main]
//! `cargo +nightly fuzz run metaimage`: libFuzzer's bytes as one file of a metaimage seed.

use lfdrr_fuzz::targets::{run_bytes, Kind, Outcome};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Outcome::Invalid(why) = run_bytes(Kind::MetaImage, data) {
        assert!(data.is_empty(), "an invalid success: {why}");
    }
});
