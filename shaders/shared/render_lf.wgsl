// The part of every light-field renderer that does not depend on the parameterization: the
// uniform, the bindings, the per-pixel ray of a fan, the bilinear interpolation inside one
// window, and the entry point. The layout's render file (render_2pp.wgsl, render_dpp.wgsl)
// defines `LatticeParams` (its lattice uniform) and
//     fn lf_sample(lattice: LatticeParams, src: vec3<f32>, ray: vec3<f32>, ok: ptr<function, bool>) -> f32
// the WEPL (mm) of the line from `src` along `ray` (beam frame), `*ok` false when a tap falls
// outside the stored windows (the pixel is then NaN: a coverage failure the host reports).
// Host: src/lightfield/render.rs (`FieldRenderer`); CPU twin: `render_cpu` in
// src/lightfield/layout/mod.rs. Keep in sync with `RenderHeader` and `FanBeam` there.
#include "shared/window.wgsl"
#include "SAMPLES"

struct RenderParams {
    lattice: LatticeParams,
    cols: u32,
    rows: u32,
    n_fans: u32,
    // Multiplier turning a stored sample into mm (u16); 1 otherwise.
    scale: f32,
};

// One DRR's rays in the beam (light-field) frame, mm.
struct FanBeam {
    source: vec4<f32>,
    pixel00: vec4<f32>,
    col_step: vec4<f32>,
    row_step: vec4<f32>,
};

@group(0) @binding(0) var<uniform> params: RenderParams;
@group(0) @binding(1) var<storage, read> fans: array<FanBeam>;
@group(0) @binding(2) var<storage, read_write> out_wepl: array<f32>;
@group(0) @binding(3) var<storage, read> windows: array<WindowGpu>;

// Bilinear interpolation at lattice cell (k, l), fractions (fu, fv), inside window `win`;
// `*ok` false when the 2x2 footprint is not inside the window.
fn window_bilinear(win: u32, k: i32, l: i32, fu: f32, fv: f32, ok: ptr<function, bool>) -> f32 {
    let w = windows[win];
    let du = k - w.u0;
    let dv = l - w.v0;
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
    return mix(mix(a, b, fu), mix(c, d, fu), fv);
}

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= params.cols || gid.y >= params.rows || gid.z >= params.n_fans {
        return;
    }
    let fan = fans[gid.z];
    let src = fan.source.xyz;
    let pix = fan.pixel00.xyz + fan.col_step.xyz * f32(gid.x) + fan.row_step.xyz * f32(gid.y);
    var ok = true;
    let v = lf_sample(params.lattice, src, pix - src, &ok);
    let out_index = (gid.z * params.rows + gid.y) * params.cols + gid.x;
    out_wepl[out_index] = select(bitcast<f32>(0x7fc00000u), v, ok);
}
