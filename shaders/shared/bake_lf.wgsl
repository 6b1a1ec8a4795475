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
    // The walk over the block (host: `bake::WindowOrder`): workgroup (x, y, z) bakes samples
    // 64 y .. 64 y + 63 of window x of run (z * run_stride) % n_runs (x and y swapped when
    // across_windows is 0), the runs being run_windows neighbouring windows each. llvmpipe
    // runs x fastest and hands each thread one contiguous share of the workgroups: for the
    // 2PP consecutive workgroups are then the same uv samples of neighbouring st points, lines
    // a voxel or two apart that read the same cache lines; the runs' stride (coprime with
    // n_runs, near n_runs / golden ratio) spreads every thread's share over the whole block,
    // so that no thread gets only the lines that cross the most tissue.
    run_windows: u32,
    n_runs: u32,
    run_stride: u32,
    across_windows: u32,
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
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    var in_run = wg.x;
    var chunk = wg.y;
    if bake.across_windows == 0u {
        in_run = wg.y;
        chunk = wg.x;
    }
    let run = (wg.z * bake.run_stride) % bake.n_runs;
    let local_win = run * bake.run_windows + in_run;
    if local_win >= bake.n_windows {
        return;
    }
    // `block_windows` holds this block's records only.
    let w = block_windows[local_win];
    let local = chunk * 64u + lane;
    if local >= w.nu * w.nv {
        return;
    }
    let line = lf_bake_line(bake.lattice, bake.first_window + local_win, w, local);
    let origin = (bake.voxel_from_beam * vec4<f32>(line.origin, 1.0)).xyz;
    let dir = (bake.voxel_from_beam * vec4<f32>(line.dir, 0.0)).xyz;
    let dims = vec3<f32>(bake.dims.xyz);
    out_samples[w.offset - bake.block_start + local] =
        integrate_line(origin, dir, length(line.dir), dims, bake.step_vox);
}
