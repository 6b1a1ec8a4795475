//! No build step: this script exists only so that cargo honours `[build-dependencies]` (see
//! Cargo.toml), which align the host-side features of the proc macros' `syn` with those of the
//! Python extension, so that `python/test.sh` reuses what `cargo test` compiled.

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
}
