// The part of every light-field baker that does not depend on the parameterization: the
// uniform, the bindings and the entry point, one invocation per stored sample of one block of
// windows; each line is ray-marched through the CT with the ray-march's own kernel
// (shared/ray.wgsl). The layout's bake file (bake_2pp.wgsl, bake_dpp.wgsl) defines
// `LatticeParams` and
//     fn lf_bake_line(lattice: LatticeParams, win: u32, w: WindowGpu, local: u32) -> BakeLine
// the beam-frame line of sample `local` of window `win` (global index).
// Host: src/lightfield/bake.rs (`GpuBaker`); CPU twin: `bake_sample_cpu` in
// src/lightfield/layout/mod.rs. Keep in sync with `BakeHeader` there.
#include "shared/window.wgsl"
#include "SAMPLER"
#include "shared/ray.wgsl"

struct BakeParams {
    lattice: LatticeParams,
    // Beam frame (mm) -> continuous voxel index of the CT.
    voxel_from_beam: mat4x4<f32>,
    dims: vec4<u32>,
    // First window (global index) of this block, windows in it, its first flat sample.
    first_window: u32,
    n_windows: u32,
    block_start: u32,
    step_vox: f32,
};

// A stored line in the beam frame: a point and a direction whose length is the mm per unit of
// the line parameter.
struct BakeLine {
    origin: vec3<f32>,
    dir: vec3<f32>,
};

@group(0) @binding(0) var<uniform> bake: BakeParams;
@group(0) @binding(1) var<storage, read> block_windows: array<WindowGpu>;
@group(0) @binding(2) var<storage, read_write> out_samples: array<f32>;

@compute @workgroup_size(64, 1, 1)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let local_win = gid.y + gid.z * 65535u;
    if local_win >= bake.n_windows {
        return;
    }
    // `block_windows` holds this block's records only.
    let w = block_windows[local_win];
    if gid.x >= w.nu * w.nv {
        return;
    }
    let line = lf_bake_line(bake.lattice, bake.first_window + local_win, w, gid.x);
    let origin = (bake.voxel_from_beam * vec4<f32>(line.origin, 1.0)).xyz;
    let dir = (bake.voxel_from_beam * vec4<f32>(line.dir, 0.0)).xyz;
    let dims = vec3<f32>(bake.dims.xyz);
    out_samples[w.offset - bake.block_start + gid.x] =
        integrate_line(origin, dir, length(line.dir), dims, bake.step_vox);
}
