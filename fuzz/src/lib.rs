//! A fuzz harness on stable Rust for lfdrr's readers and the service's request parser.
//!
//! Each target ([`targets::Kind`]) has small valid seeds ([`seeds`]) that a seeded mutator
//! ([`mutate`]) turns into inputs: bit flips, truncations, header fields set to 0 / -1 / huge /
//! NaN, swapped DICOM tags, crafted store tables with valid checksums, broken JSON. The runner
//! ([`runner`]) runs every input in-process under `catch_unwind`, with a watchdog for hangs and a
//! global allocator ([`alloc`]) that refuses (and reports) allocations beyond a stated bound. The
//! property: an error or a valid volume (field, checked request), never a panic, an allocation
//! beyond the bound, or a hang.
//!
//! `cargo test -p lfdrr-fuzz` runs a short fixed-seed pass (`tests/short_pass.rs`);
//! `cargo run -p lfdrr-fuzz --bin fuzz-bench -- --inputs 1000000` the bench
//! (docs/results/fuzz-bench.md).

pub mod alloc;
pub mod mutate;
pub mod runner;
pub mod seeds;
pub mod targets;

/// Every allocation of a binary or test linking this crate is counted and bounded.
#[global_allocator]
static GLOBAL: alloc::Tracking = alloc::Tracking;
