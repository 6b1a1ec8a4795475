// A beam's pixels from the two path-length images of a two-material DRR, on the device
// (src/render/beam_map.rs; its CPU twin is `BeamMap` in src/physics/beam.rs, with the same math
// and names).
//
// Pixel i: the whole density's path `total[i]` and the bone part's `bone[i]` give the water
// part `water_part(total, bone)` (their difference, at least 0). `map` 0 is one energy:
// `mu.x L_w + mu.y L_b`; `map` 1 a spectrum's table (`LineIntegralLut::eval`): the first-order
// part `mu . (L_w, L_b)` plus the rest, interpolated bilinearly on a `side x side` grid regular
// in `u = sqrt(L / range)` along each axis and extrapolated linearly beyond `range`.
// `quantity` 0 writes the line integral `-ln(I / I0)`, 1 the intensity `I / I0`. A pixel whose
// whole path is not finite (a tap outside a light field) stays NaN.

// Keep in sync with `BeamParams` in src/render/beam_map.rs.
struct BeamParams {
    n_px: u32,
    map: u32,
    quantity: u32,
    side: u32,
    stride: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    range: vec2<f32>,
    mu: vec2<f32>,
}

@group(0) @binding(0) var<uniform> params: BeamParams;
// The kernel layer's record slot; unused by this stage.
@group(0) @binding(1) var<storage, read> unused_records: array<f32>;
@group(0) @binding(2) var<storage, read_write> pixels: array<f32>;
@group(0) @binding(3) var<storage, read> total: array<f32>;
@group(0) @binding(4) var<storage, read> bone: array<f32>;
// The spectrum's table, `values[iw + side * ib]` (one unused word for one energy).
@group(0) @binding(5) var<storage, read> values: array<f32>;

fn is_finite_f32(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

fn water_part(whole: f32, bone_part: f32) -> f32 {
    let w = whole - bone_part;
    return select(w, 0.0, w < 0.0);
}

// The path length of grid point `i` on an axis of `range`.
fn node(i: u32, range: f32) -> f32 {
    let u = f32(i) / f32(params.side - 1u);
    return range * u * u;
}

// The cell of `l` on an axis of `range` and the fraction across it (> 1 beyond `range`).
fn axis(l: f32, range: f32) -> vec2<f32> {
    let last = f32(params.side - 1u);
    let u = sqrt(max(l, 0.0) / range) * last;
    if (u < last) {
        let i = floor(u);
        return vec2<f32>(i, u - i);
    }
    let l0 = node(params.side - 2u, range);
    return vec2<f32>(f32(params.side - 2u), (l - l0) / (range - l0));
}

fn eval_table(l_w: f32, l_b: f32) -> f32 {
    let n = params.side;
    let a = axis(l_w, params.range.x);
    let b = axis(l_b, params.range.y);
    let k = u32(a.x) + n * u32(b.x);
    let fw = a.y;
    let lo = values[k] + fw * (values[k + 1u] - values[k]);
    let hi = values[k + n] + fw * (values[k + n + 1u] - values[k + n]);
    return params.mu.x * l_w + params.mu.y * l_b + (lo + b.y * (hi - lo));
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < params.n_px; i = i + params.stride) {
        let whole = total[i];
        if (!is_finite_f32(whole)) {
            pixels[i] = bitcast<f32>(0x7fc00000u);
            continue;
        }
        let l_b = bone[i];
        let l_w = water_part(whole, l_b);
        var v: f32;
        if (params.map == 0u) {
            v = params.mu.x * l_w + params.mu.y * l_b;
        } else {
            v = eval_table(l_w, l_b);
        }
        if (params.quantity == 1u) {
            v = exp(-v);
        }
        pixels[i] = v;
    }
}
