// DRR ray-march: one invocation per pixel, one z-slice of the dispatch per pose (fan).
// Host: src/render/raymarch.rs (`GpuRaymarcher`); CPU twin: `raymarch_cpu` there.
#include "shared/params.wgsl"
#include "SAMPLER"
#include "shared/ray.wgsl"

@group(0) @binding(0) var<uniform> march: MarchParams;
@group(0) @binding(1) var<storage, read> fans: array<FanParams>;
@group(0) @binding(2) var<storage, read_write> out_wepl: array<f32>;

@compute @workgroup_size(8, 8, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if gid.x >= march.cols || gid.y >= march.rows || gid.z >= march.n_fans {
        return;
    }
    let fan = fans[gid.z];
    let c = f32(gid.x);
    let r = f32(gid.y);
    let pixel_vox = fan.pixel00_vox.xyz + fan.col_step_vox.xyz * c + fan.row_step_vox.xyz * r;
    let rel_mm = fan.pixel00_rel_mm.xyz + fan.col_step_mm.xyz * c + fan.row_step_mm.xyz * r;
    let dir = pixel_vox - fan.source_vox.xyz;
    let dims = vec3<f32>(march.dims.xyz);
    let w = integrate_line(fan.source_vox.xyz, dir, length(rel_mm), dims, march.step_vox);
    out_wepl[(gid.z * march.rows + gid.y) * march.cols + gid.x] = w;
}
