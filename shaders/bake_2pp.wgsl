// 2PP baker: the line of stored sample (st sample `win`, uv lattice point of `local`) joins the
// st lattice point on z_st and the uv lattice point on z_uv.
// Shared entry point and bindings: shared/bake_lf.wgsl. CPU twin: `Slab2ppLayout::bake_line`
// in src/lightfield/layout/two_plane.rs.
#include "shared/slab_2pp.wgsl"
#include "shared/bake_lf.wgsl"

fn lf_bake_line(slab: SlabParams, win: u32, w: WindowGpu, local: u32) -> BakeLine {
    let i = win % slab.st_count.x;
    let j = win / slab.st_count.x;
    let k = w.u0 + i32(local % w.nu);
    let l = w.v0 + i32(local / w.nu);
    let p = vec3<f32>(
        f32(slab.st_first.x + i32(i)) * slab.st_step_mm,
        f32(slab.st_first.y + i32(j)) * slab.st_step_mm,
        slab.z_st_mm,
    );
    let q = vec3<f32>(f32(k) * slab.uv_step_mm, f32(l) * slab.uv_step_mm, slab.z_uv_mm);
    return BakeLine(p, q - p);
}
