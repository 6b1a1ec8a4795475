// The 2PP layout as the GPU sees it: window records and the storage pages of samples.
// Keep in sync with src/lightfield/gpu_2pp.rs (`WindowGpu`, `SlabParams`).

struct WindowGpu {
    offset: u32,
    u0: i32,
    v0: i32,
    nu: u32,
    nv: u32,
};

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
