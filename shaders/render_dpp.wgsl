// DPP renderer: per pixel, the ray from the (moved) source through the pixel gives a direction
// -> fractional (φ, w) lattice indices, and a crossing with the plane P (z_b = 0) -> (u, v) in
// each of the four neighbouring directions' own grids; bilinear interpolation in each, then
// bilinear across the directions: 4 x 4 = 16 taps (thesis §3.2.4, §5.3). A tap outside the
// stored windows writes NaN, which the host reports as a coverage failure.
// Host: src/lightfield/render_dpp.rs (`GpuDpp`, `DppRenderer`); CPU twin: `render_dpp_cpu` there.
#include "shared/dpp.wgsl"
#include "SAMPLES"

struct RenderParamsDpp {
    dpp: DppParams,
    cols: u32,
    rows: u32,
    n_fans: u32,
    // Multiplier turning a stored sample into mm (u16); 1 otherwise.
    scale: f32,
};

// One DRR's rays in the beam (light-field) frame, mm (the same record as render_2pp.wgsl's).
struct FanBeam {
    source: vec4<f32>,
    pixel00: vec4<f32>,
    col_step: vec4<f32>,
    row_step: vec4<f32>,
};

@group(0) @binding(0) var<uniform> params: RenderParamsDpp;
@group(0) @binding(1) var<storage, read> fans: array<FanBeam>;
@group(0) @binding(2) var<storage, read_write> out_wepl: array<f32>;
@group(0) @binding(3) var<storage, read> windows: array<WindowGpu>;

// Bilinear interpolation at `pos` (mm on P) in direction `dir`'s grid of `steps`; `ok` false
// when a tap is outside its window.
fn bilinear(dir: u32, pos: vec2<f32>, steps: vec2<f32>, ok: ptr<function, bool>) -> f32 {
    let w = windows[dir];
    let uv = pos / steps;
    let uv0 = floor(uv);
    let f = uv - uv0;
    let du = i32(uv0.x) - w.u0;
    let dv = i32(uv0.y) - w.v0;
    if du < 0 || dv < 0 || du + 1 >= i32(w.nu) || dv + 1 >= i32(w.nv) {
        *ok = false;
        return 0.0;
    }
    let base = w.offset + u32(dv) * w.nu + u32(du);
    let s = params.scale;
    let a = fetch_sample(base, s);
    let b = fetch_sample(base + 1u, s);
    let c = fetch_sample(base + w.nu, s);
    let d = fetch_sample(base + w.nu + 1u, s);
    return mix(mix(a, b, f.x), mix(c, d, f.x), f.y);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.cols || gid.y >= params.rows || gid.z >= params.n_fans {
        return;
    }
    let fan = fans[gid.z];
    let src = fan.source.xyz;
    let pix = fan.pixel00.xyz + fan.col_step.xyz * f32(gid.x) + fan.row_step.xyz * f32(gid.y);
    let ray = pix - src;
    let dpp = params.dpp;
    // Directions are kept toward the source (d.z > 0).
    let fd = dpp_dir_coords(dpp, normalize(select(ray, -ray, ray.z < 0.0)));
    let fd0 = floor(fd);
    let f = fd - fd0;
    let out_index = (gid.z * params.rows + gid.y) * params.cols + gid.x;
    let nan = bitcast<f32>(0x7fc00000u);
    if fd0.x < 0.0 || fd0.y < 0.0 || fd0.x + 1.0 >= f32(dpp.dir_count.x)
        || fd0.y + 1.0 >= f32(dpp.dir_count.y) {
        out_wepl[out_index] = nan;
        return;
    }
    let pos = src.xy + ray.xy * ((0.0 - src.z) / ray.z);
    let j = u32(fd0.x);
    let i = u32(fd0.y);
    let n_phi = dpp.dir_first.x + i32(j);
    let n_w = dpp.dir_first.y + i32(i);
    let row = dpp.dir_count.x;
    var ok = true;
    let v00 = bilinear(i * row + j, pos, dpp_steps(dpp, n_phi, n_w), &ok);
    let v10 = bilinear(i * row + j + 1u, pos, dpp_steps(dpp, n_phi + 1, n_w), &ok);
    let v01 = bilinear((i + 1u) * row + j, pos, dpp_steps(dpp, n_phi, n_w + 1), &ok);
    let v11 = bilinear((i + 1u) * row + j + 1u, pos, dpp_steps(dpp, n_phi + 1, n_w + 1), &ok);
    if !ok {
        out_wepl[out_index] = nan;
        return;
    }
    out_wepl[out_index] = mix(mix(v00, v10, f.x), mix(v01, v11, f.x), f.y);
}
