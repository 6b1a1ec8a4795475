// DPP baker: the line of stored sample (direction `win`, point `local` of its grid on P) has
// the lattice direction and passes through the grid point on P.
// Shared entry point and bindings: shared/bake_lf.wgsl. CPU twin: `DppLayout::bake_line` in
// src/lightfield/layout/dpp.rs.
#include "shared/dpp.wgsl"
#include "shared/bake_lf.wgsl"

fn lf_bake_line(dpp: DppParams, win: u32, w: WindowGpu, local: u32) -> BakeLine {
    let n_phi = dpp.dir_first.x + i32(win % dpp.dir_count.x);
    let n_w = dpp.dir_first.y + i32(win / dpp.dir_count.x);
    let d = dpp_direction(dpp, n_phi, n_w);
    let steps = dpp_steps(dpp, n_phi, n_w);
    let k = w.u0 + i32(local % w.nu);
    let l = w.v0 + i32(local / w.nu);
    return BakeLine(vec3<f32>(f32(k) * steps.x, f32(l) * steps.y, 0.0), d);
}
