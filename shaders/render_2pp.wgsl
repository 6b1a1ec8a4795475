// 2PP renderer: per pixel, the ray from the (moved) source through the pixel crosses the st- and
// uv-planes (a homography of the pixel grid: perspective texture mapping); quadrilinear
// interpolation of the 16 neighbouring samples (thesis eq. 3.13, 3.14). A tap outside the stored
// windows writes NaN, which the host reports as a coverage failure.
// Host: src/lightfield/render_2pp.rs (`GpuSlab2pp`, `Slab2ppRenderer`); CPU twin:
// `render_2pp_cpu` there.
#include "shared/slab_2pp.wgsl"
#include "SAMPLES"

struct RenderParams {
    slab: SlabParams,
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

// Bilinear interpolation inside one st sample's window; `ok` false when a tap is outside.
fn bilinear(st: u32, k: i32, l: i32, fu: f32, fv: f32, ok: ptr<function, bool>) -> f32 {
    let w = windows[st];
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
    let d = pix - src;
    let slab = params.slab;
    let st = (src.xy + d.xy * ((slab.z_st_mm - src.z) / d.z)) / slab.st_step_mm
        - vec2<f32>(slab.st_first);
    let uv = (src.xy + d.xy * ((slab.z_uv_mm - src.z) / d.z)) / slab.uv_step_mm;
    let st0 = floor(st);
    let fst = st - st0;
    let uv0 = floor(uv);
    let fuv = uv - uv0;
    let out_index = (gid.z * params.rows + gid.y) * params.cols + gid.x;
    let nan = bitcast<f32>(0x7fc00000u);
    if st0.x < 0.0 || st0.y < 0.0 || st0.x + 1.0 >= f32(slab.st_count.x)
        || st0.y + 1.0 >= f32(slab.st_count.y) {
        out_wepl[out_index] = nan;
        return;
    }
    let i = u32(st0.x);
    let j = u32(st0.y);
    let k = i32(uv0.x);
    let l = i32(uv0.y);
    let row = slab.st_count.x;
    var ok = true;
    let v00 = bilinear(j * row + i, k, l, fuv.x, fuv.y, &ok);
    let v10 = bilinear(j * row + i + 1u, k, l, fuv.x, fuv.y, &ok);
    let v01 = bilinear((j + 1u) * row + i, k, l, fuv.x, fuv.y, &ok);
    let v11 = bilinear((j + 1u) * row + i + 1u, k, l, fuv.x, fuv.y, &ok);
    if !ok {
        out_wepl[out_index] = nan;
        return;
    }
    out_wepl[out_index] = mix(mix(v00, v10, fst.x), mix(v01, v11, fst.x), fst.y);
}
