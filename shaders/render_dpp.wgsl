// DPP renderer: per pixel, the ray from the (moved) source through the pixel gives a direction
// -> fractional (φ, w) lattice indices, and a crossing with the plane P (z_b = 0) -> (u, v) in
// each of the four neighbouring directions' own grids; bilinear interpolation in each, then
// bilinear across the directions: 4 x 4 = 16 taps (thesis §3.2.4, §5.3).
// Shared entry point and bindings: shared/render_lf.wgsl. CPU twin: `DppLayout::render_ray` in
// src/lightfield/layout/dpp.rs.
#include "shared/dpp.wgsl"
#include "shared/render_lf.wgsl"

// Bilinear interpolation at `pos` (mm on P) in direction `dir`'s grid of `steps`.
fn dir_bilinear(dir: u32, pos: vec2<f32>, steps: vec2<f32>, ok: ptr<function, bool>) -> f32 {
    let uv = pos / steps;
    let uv0 = floor(uv);
    let f = uv - uv0;
    return window_bilinear(dir, i32(uv0.x), i32(uv0.y), f.x, f.y, ok);
}

fn lf_sample(dpp: DppParams, src: vec3<f32>, ray: vec3<f32>, ok: ptr<function, bool>) -> f32 {
    // Directions are kept toward the source (d.z > 0).
    let fd = dpp_dir_coords(dpp, normalize(select(ray, -ray, ray.z < 0.0)));
    let fd0 = floor(fd);
    let f = fd - fd0;
    if fd0.x < 0.0 || fd0.y < 0.0 || fd0.x + 1.0 >= f32(dpp.dir_count.x)
        || fd0.y + 1.0 >= f32(dpp.dir_count.y) {
        *ok = false;
        return 0.0;
    }
    let pos = src.xy + ray.xy * ((0.0 - src.z) / ray.z);
    let j = u32(fd0.x);
    let i = u32(fd0.y);
    let n_phi = dpp.dir_first.x + i32(j);
    let n_w = dpp.dir_first.y + i32(i);
    let row = dpp.dir_count.x;
    let v00 = dir_bilinear(i * row + j, pos, dpp_steps(dpp, n_phi, n_w), ok);
    let v10 = dir_bilinear(i * row + j + 1u, pos, dpp_steps(dpp, n_phi + 1, n_w), ok);
    let v01 = dir_bilinear((i + 1u) * row + j, pos, dpp_steps(dpp, n_phi, n_w + 1), ok);
    let v11 = dir_bilinear((i + 1u) * row + j + 1u, pos, dpp_steps(dpp, n_phi + 1, n_w + 1), ok);
    return mix(mix(v00, v10, f.x), mix(v01, v11, f.x), f.y);
}
