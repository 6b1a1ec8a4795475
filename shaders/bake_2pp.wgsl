// 2PP baker: one invocation per stored (s,t,u,v) sample of one block of st samples; each line is
// ray-marched through the CT with the ray-march's own kernel (shared/ray.wgsl).
// Host: src/lightfield/bake.rs (`GpuBaker2pp`); CPU twin: `bake_sample_cpu` there.
#include "shared/slab_2pp.wgsl"
#include "SAMPLER"
#include "shared/ray.wgsl"

struct BakeParams {
    // Beam frame (mm) -> continuous voxel index of the CT.
    voxel_from_beam: mat4x4<f32>,
    dims: vec4<u32>,
    slab: SlabParams,
    // First st sample (linear index) of this block, st samples in it, first flat sample.
    st_begin: u32,
    n_st: u32,
    block_start: u32,
    step_vox: f32,
};

@group(0) @binding(0) var<uniform> bake: BakeParams;
@group(0) @binding(1) var<storage, read> windows: array<WindowGpu>;
@group(0) @binding(2) var<storage, read_write> out_samples: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let st_local = gid.y + gid.z * 65535u;
    if st_local >= bake.n_st {
        return;
    }
    // `windows` holds this block's records only; (i, j) come from the global st index.
    let st = bake.st_begin + st_local;
    let w = windows[st_local];
    let n = w.nu * w.nv;
    if gid.x >= n {
        return;
    }
    let i = st % bake.slab.st_count.x;
    let j = st / bake.slab.st_count.x;
    let k = w.u0 + i32(gid.x % w.nu);
    let l = w.v0 + i32(gid.x / w.nu);
    let p = vec3<f32>(
        f32(bake.slab.st_first.x + i32(i)) * bake.slab.st_step_mm,
        f32(bake.slab.st_first.y + i32(j)) * bake.slab.st_step_mm,
        bake.slab.z_st_mm,
    );
    let q = vec3<f32>(f32(k) * bake.slab.uv_step_mm, f32(l) * bake.slab.uv_step_mm, bake.slab.z_uv_mm);
    let origin = (bake.voxel_from_beam * vec4<f32>(p, 1.0)).xyz;
    let dir = (bake.voxel_from_beam * vec4<f32>(q - p, 0.0)).xyz;
    let dims = vec3<f32>(bake.dims.xyz);
    out_samples[w.offset - bake.block_start + gid.x] =
        integrate_line(origin, dir, length(q - p), dims, bake.step_vox);
}
