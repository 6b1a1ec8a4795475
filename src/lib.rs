//! lfdrr: digitally reconstructed radiographs (DRRs) for 2D/3D registration, rendered on the GPU
//! through wgpu, exactly (CPU Siddon) or by ray-marching a CT texture.
//!
//! Layout (arrows point one way): `geometry`, `physics` <- `volume` <- `render` <- CLI.
//! `gpu` is a leaf used by `render`. See `DESIGN.md` for the frames and units.

pub mod error;
pub mod geometry;
pub mod gpu;
pub mod lightfield;
pub mod metrics;
pub mod output;
pub mod physics;
pub mod render;
pub mod service;
pub mod volume;

pub use error::{Error, Result};
