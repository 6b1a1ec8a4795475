//! Light fields (DESIGN §4-§7): the layouts (the bounded two-plane slab,
//! 2PP, and the direction-and-point light field, DPP, behind one [`layout::Layout`] trait), and,
//! written once over it, the field and its metadata, the store, the baker, the renderer, the
//! planners and the resident session.
//!
//! - `layout/`: what each parameterization owns (its math, lattice uniform, CPU twins).
//! - `samples.rs`: the sample types and the flat sample array.
//! - `field.rs`: a field's metadata and loading ([`field::Field`], [`field::AnyField`]).
//! - `bake.rs`, `render.rs`: the GPU baker and renderer of any layout.
//! - `cpu_render.rs`: the native CPU renderer (bitwise the twin), for CPU-only adapters.
//! - `plan/`: the eps1 planners (shared search in `plan/mod.rs`).
//! - `session.rs`: a field resident on a device, with the ray-march fallback.
//! - `store.rs`: the Zarr store. The projection space is `geometry::space`.

pub mod bake;
pub mod cpu_render;
pub mod field;
pub mod layout;
pub mod parameterization;
pub mod plan;
pub mod render;
pub mod samples;
pub mod session;
pub mod store;
