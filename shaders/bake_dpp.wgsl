// DPP baker: one invocation per stored (direction, point) sample of one block of directions;
// each line is ray-marched through the CT with the ray-march's own kernel (shared/ray.wgsl).
// Host: src/lightfield/bake_dpp.rs (`GpuBakerDpp`); CPU twin: `bake_sample_dpp_cpu` there.
#include "shared/dpp.wgsl"
#include "SAMPLER"
#include "shared/ray.wgsl"

struct BakeParamsDpp {
    // Beam frame (mm) -> continuous voxel index of the CT.
    voxel_from_beam: mat4x4<f32>,
    dims: vec4<u32>,
    dpp: DppParams,
    // First direction (window index) of this block, directions in it, first flat sample.
    dir_begin: u32,
    n_dir: u32,
    block_start: u32,
    step_vox: f32,
};

@group(0) @binding(0) var<uniform> bake: BakeParamsDpp;
@group(0) @binding(1) var<storage, read> windows: array<WindowGpu>;
@group(0) @binding(2) var<storage, read_write> out_samples: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let dir_local = gid.y + gid.z * 65535u;
    if dir_local >= bake.n_dir {
        return;
    }
    // `windows` holds this block's records only; (i, j) come from the global direction index.
    let dir = bake.dir_begin + dir_local;
    let w = windows[dir_local];
    if gid.x >= w.nu * w.nv {
        return;
    }
    let n_phi = bake.dpp.dir_first.x + i32(dir % bake.dpp.dir_count.x);
    let n_w = bake.dpp.dir_first.y + i32(dir / bake.dpp.dir_count.x);
    let d = dpp_direction(bake.dpp, n_phi, n_w);
    let steps = dpp_steps(bake.dpp, n_phi, n_w);
    let k = w.u0 + i32(gid.x % w.nu);
    let l = w.v0 + i32(gid.x / w.nu);
    let p = vec3<f32>(f32(k) * steps.x, f32(l) * steps.y, 0.0);
    let origin = (bake.voxel_from_beam * vec4<f32>(p, 1.0)).xyz;
    let dir_vox = (bake.voxel_from_beam * vec4<f32>(d, 0.0)).xyz;
    let dims = vec3<f32>(bake.dims.xyz);
    out_samples[w.offset - bake.block_start + gid.x] =
        integrate_line(origin, dir_vox, length(d), dims, bake.step_vox);
}
