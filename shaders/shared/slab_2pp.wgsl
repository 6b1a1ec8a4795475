// The 2PP lattice as the GPU sees it. Keep in sync with src/lightfield/layout/two_plane.rs
// (`SlabParams`); the f64 layout math is `Slab2ppLayout` there.

struct SlabParams {
    // First st lattice index (s, t) and the st sample counts.
    st_first: vec2<i32>,
    st_count: vec2<u32>,
    // st and uv lattice steps, mm.
    st_step_mm: f32,
    uv_step_mm: f32,
    // Plane positions along z_b, mm.
    z_st_mm: f32,
    z_uv_mm: f32,
};

alias LatticeParams = SlabParams;
