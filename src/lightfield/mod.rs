//! Light fields: the projection space, the bounded two-plane slab (2PP), its baker, store and
//! renderer (DESIGN §4, §5, §7).

pub mod bake;
pub mod field;
pub mod gpu_types;
pub mod layout_2pp;
pub mod plan;
pub mod render_2pp;
pub mod session;
pub mod space;
pub mod store;
