// Similarity of DRRs to one X-ray, reduced on the GPU so that only sums come back
// (src/register/similarity.rs, whose CPU twin `moments_cpu` has the same math and names).
//
// For each image and workgroup, the weighted sums over the pixels it visits:
//   NCC (measure 0): a = (sum w d, sum w d^2, sum w d t0, 0)
//   GC  (measure 1): a = (sum w gx, sum w gx^2, sum w gx t0, 0),
//                    b = (sum w gy, sum w gy^2, sum w gy t1, 0)
// where d is the DRR, (gx, gy) its Sobel gradients, t0 (t1) the X-ray (its Sobel x, y
// gradients) and w the mask weight (zero on the one-pixel border for GC). b.w counts the
// non-finite DRR pixels (a read outside a light field). The host adds the workgroups in f64.

// Keep in sync with `SimParams` in src/register/similarity.rs.
struct SimParams {
    cols: u32,
    rows: u32,
    n_images: u32,
    measure: u32,
    groups_per_image: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

const WG: u32 = 256u;

@group(0) @binding(0) var<uniform> params: SimParams;
// The kernel layer's record slot; unused by this stage.
@group(0) @binding(1) var<storage, read> unused_records: array<f32>;
// Two vec4 per (image, workgroup): a, then b.
@group(0) @binding(2) var<storage, read_write> partials: array<vec4<f32>>;
// The DRRs, one after the other, row-major.
@group(0) @binding(3) var<storage, read> drrs: array<f32>;
// The X-ray level: t0, t1, w (each cols * rows).
@group(0) @binding(4) var<storage, read> xray: array<f32>;

var<workgroup> acc_a: array<vec4<f32>, 256>;
var<workgroup> acc_b: array<vec4<f32>, 256>;

fn is_finite_f32(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

fn drr(base: u32, row: u32, col: u32) -> f32 {
    return drrs[base + row * params.cols + col];
}

@compute @workgroup_size(256)
fn main(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let image = wid.y;
    let group = wid.x;
    let n_px = params.cols * params.rows;
    let base = image * n_px;
    var a = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    if (image < params.n_images) {
        let stride = params.groups_per_image * WG;
        for (var i = group * WG + lid; i < n_px; i = i + stride) {
            let d = drrs[base + i];
            if (!is_finite_f32(d)) {
                b.w = b.w + 1.0;
                continue;
            }
            let w = xray[2u * n_px + i];
            if (w == 0.0) {
                continue;
            }
            if (params.measure == 0u) {
                let t0 = xray[i];
                a = a + w * vec4<f32>(d, d * d, d * t0, 0.0);
            } else {
                // w > 0 only inside the one-pixel border (the host's mask).
                let row = i / params.cols;
                let col = i % params.cols;
                let up = row - 1u;
                let dn = row + 1u;
                let lf = col - 1u;
                let rt = col + 1u;
                let gx = (drr(base, up, rt) + 2.0 * drr(base, row, rt) + drr(base, dn, rt))
                    - (drr(base, up, lf) + 2.0 * drr(base, row, lf) + drr(base, dn, lf));
                let gy = (drr(base, dn, lf) + 2.0 * drr(base, dn, col) + drr(base, dn, rt))
                    - (drr(base, up, lf) + 2.0 * drr(base, up, col) + drr(base, up, rt));
                let t0 = xray[i];
                let t1 = xray[n_px + i];
                a = a + w * vec4<f32>(gx, gx * gx, gx * t0, 0.0);
                b = b + w * vec4<f32>(gy, gy * gy, gy * t1, 0.0);
            }
        }
    }
    acc_a[lid] = a;
    acc_b[lid] = b;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s >> 1u) {
        if (lid < s) {
            acc_a[lid] = acc_a[lid] + acc_a[lid + s];
            acc_b[lid] = acc_b[lid] + acc_b[lid + s];
        }
        workgroupBarrier();
    }
    if (lid == 0u && image < params.n_images) {
        let slot = (image * params.groups_per_image + group) * 2u;
        partials[slot] = acc_a[0];
        partials[slot + 1u] = acc_b[0];
    }
}
