// One window record of a light field (a 2PP st sample's uv window, a DPP direction's grid
// window): samples `offset .. offset + nu * nv`, row-major in v, lattice origin (u0, v0).
// Keep in sync with src/lightfield/layout/mod.rs (`WindowGpu`).

struct WindowGpu {
    offset: u32,
    u0: i32,
    v0: i32,
    nu: u32,
    nv: u32,
};
