// 2PP renderer: per pixel, the ray from the (moved) source through the pixel crosses the st- and
// uv-planes (a homography of the pixel grid: perspective texture mapping); quadrilinear
// interpolation of the 16 neighbouring samples (thesis eq. 3.13, 3.14).
// Shared entry point and bindings: shared/render_lf.wgsl. CPU twin: `Slab2ppLayout::render_ray`
// in src/lightfield/layout/two_plane.rs.
#include "shared/slab_2pp.wgsl"
#include "shared/render_lf.wgsl"

fn lf_sample(slab: SlabParams, src: vec3<f32>, d: vec3<f32>, ok: ptr<function, bool>) -> f32 {
    let st = (src.xy + d.xy * ((slab.z_st_mm - src.z) / d.z)) / slab.st_step_mm
        - vec2<f32>(slab.st_first);
    let uv = (src.xy + d.xy * ((slab.z_uv_mm - src.z) / d.z)) / slab.uv_step_mm;
    let st0 = floor(st);
    let fst = st - st0;
    let uv0 = floor(uv);
    let fuv = uv - uv0;
    if st0.x < 0.0 || st0.y < 0.0 || st0.x + 1.0 >= f32(slab.st_count.x)
        || st0.y + 1.0 >= f32(slab.st_count.y) {
        *ok = false;
        return 0.0;
    }
    let i = u32(st0.x);
    let j = u32(st0.y);
    let k = i32(uv0.x);
    let l = i32(uv0.y);
    let row = slab.st_count.x;
    let v00 = window_bilinear(j * row + i, k, l, fuv.x, fuv.y, ok);
    let v10 = window_bilinear(j * row + i + 1u, k, l, fuv.x, fuv.y, ok);
    let v01 = window_bilinear((j + 1u) * row + i, k, l, fuv.x, fuv.y, ok);
    let v11 = window_bilinear((j + 1u) * row + i + 1u, k, l, fuv.x, fuv.y, ok);
    return mix(mix(v00, v10, fst.x), mix(v01, v11, fst.x), fst.y);
}
