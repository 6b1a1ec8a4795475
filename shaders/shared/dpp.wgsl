// The DPP layout as the GPU sees it: the direction lattice and each direction's grid on the
// plane P (z_b = 0). Keep in sync with src/lightfield/layout/dpp.rs (`DppParams`). CPU twins
// (same names, f32) are there too (`dpp_theta_trig`, `dpp_direction`, `dpp_steps`,
// `dpp_dir_coords`); the f64 layout math is `DppConfig`.

struct DppParams {
    // First global lattice index along φ and w, and the direction counts.
    dir_first: vec2<i32>,
    dir_count: vec2<u32>,
    // Directional step: radians of φ and of the elevation e = 90° - θ (spherical), or units of
    // s = cos θ (equal-area).
    dir_step: f32,
    // Positional step h on the plane orthogonal to each direction, mm.
    pos_step_mm: f32,
    equal_area: u32,
    _pad: u32,
};

alias LatticeParams = DppParams;

// The grid is chosen by `select`, never by an `if` on `equal_area`: a branch whose condition
// is a uniform alone lets lavapipe (Mesa 22.3) inline that uniform and JIT-compile a new shader
// variant at every dispatch, never freed (memory and time grow with every DRR; see
// tests/resources.rs `repeated_renders_do_not_grow_the_process`). Both formulas are cheap.

// (cos θ, sin θ) at global axis-1 lattice index n.
fn dpp_theta_trig(p: DppParams, n: i32) -> vec2<f32> {
    let w = f32(n) * p.dir_step;
    let equal_area = vec2<f32>(w, sqrt(max(1.0 - w * w, 0.0)));
    return select(vec2<f32>(sin(w), cos(w)), equal_area, p.equal_area != 0u);
}

// Unit direction (toward the source) of global lattice indices (n_phi, n_w):
// d = (sin θ sin φ, cos θ, sin θ cos φ).
fn dpp_direction(p: DppParams, n_phi: i32, n_w: i32) -> vec3<f32> {
    let phi = f32(n_phi) * p.dir_step;
    let t = dpp_theta_trig(p, n_w);
    return vec3<f32>(t.y * sin(phi), t.x, t.y * cos(phi));
}

// Grid steps on P of direction (n_phi, n_w), mm: h / cos φ along x_b, h / sin θ along y_b, so
// that the cells reprojected onto the plane orthogonal to the direction are h x h.
fn dpp_steps(p: DppParams, n_phi: i32, n_w: i32) -> vec2<f32> {
    let phi = f32(n_phi) * p.dir_step;
    return vec2<f32>(p.pos_step_mm / cos(phi), p.pos_step_mm / dpp_theta_trig(p, n_w).y);
}

// Fractional direction index (φ, w), relative to the first direction, of a unit direction d
// (d.z > 0). The GPU's atan2; the CPU twin's is `atan2_f32` (f32 operations, within 3 ulp).
fn dpp_dir_coords(p: DppParams, d: vec3<f32>) -> vec2<f32> {
    let w = select(atan2(d.y, length(d.xz)), d.y, p.equal_area != 0u);
    return vec2<f32>(atan2(d.x, d.z), w) / p.dir_step - vec2<f32>(p.dir_first);
}
