//! Light fields: the projection space, the bounded two-plane slab (2PP) and the
//! direction-and-point light field (DPP), their bakers, store and renderers (DESIGN §4-§7).

pub mod any;
pub mod bake;
pub mod bake_dpp;
pub mod field;
pub mod field_dpp;
pub mod gpu_types;
pub mod layout_2pp;
pub mod layout_dpp;
pub mod plan;
pub mod plan_dpp;
pub mod render_2pp;
pub mod render_dpp;
pub mod session;
pub mod space;
pub mod store;
