// Line integral of the water-equivalent density along a voxel-space line.
// CPU twin: src/render/raymarch.rs (`clip_to_box_f32`, `integrate_line`): same math, same names.
// Needs `line_sampler(p0, dp)` and `sample_line(s, k)` from a SAMPLER include; skips the clear blocks of
// shared/occupancy.wgsl (exactly: their samples are 0).
#include "shared/occupancy.wgsl"

// Clips origin + t*dir to the voxel box [-0.5, n-0.5]^3. Returns (t0, t1); t1 <= t0 means a miss.
// Axes with dir == 0 constrain by position only (half-open box, as the exact renderer).
fn clip_to_box(origin: vec3<f32>, dir: vec3<f32>, dims: vec3<f32>) -> vec2<f32> {
    var t0 = -3.0e38;
    var t1 = 3.0e38;
    let lo = vec3<f32>(-0.5);
    let hi = dims - vec3<f32>(0.5);
    for (var a = 0u; a < 3u; a = a + 1u) {
        let o = origin[a];
        let d = dir[a];
        if d == 0.0 {
            if o < lo[a] || o >= hi[a] {
                return vec2<f32>(1.0, 0.0);
            }
        } else {
            let ta = (lo[a] - o) / d;
            let tb = (hi[a] - o) / d;
            t0 = max(t0, min(ta, tb));
            t1 = min(t1, max(ta, tb));
        }
    }
    return vec2<f32>(t0, t1);
}

// Midpoint rule on n equal sub-steps no longer than step_vox: every sample has the same weight,
// so the first and last partial steps are not biased. Returns mm of water. The leading and
// trailing samples in clear blocks (`occupied_span`) are 0 and skipped; the others are added in
// order, so the sum is that of every sample, bit for bit.
fn integrate_line(origin: vec3<f32>, dir: vec3<f32>, mm_per_t: f32, dims: vec3<f32>, step_vox: f32) -> f32 {
    let span = clip_to_box(origin, dir, dims);
    if !(span.y > span.x) {
        return 0.0;
    }
    let len_vox = (span.y - span.x) * length(dir);
    let n = max(1u, u32(ceil(len_vox / step_vox)));
    let dt = (span.y - span.x) / f32(n);
    let p0 = origin + dir * (span.x + 0.5 * dt);
    let dp = dir * dt;
    var acc = 0.0;
    let span_k = occupied_span(p0, dp, n);
    let line = line_sampler(p0, dp);
    for (var k = span_k.x; k < span_k.y; k = k + 1u) {
        acc = acc + sample_line(line, f32(k));
    }
    return acc * dt * mm_per_t;
}
