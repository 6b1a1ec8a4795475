//! The GPU leaf: headless device creation (binaries and tests only), WGSL composition and
//! validation, and helpers for buffers and readback. Library code takes `&wgpu::Device` /
//! `&wgpu::Queue` and never creates devices itself.

pub mod context;
pub mod kernel;
pub mod profile;
pub mod readback;
pub mod shaders;

pub use context::GpuContext;
