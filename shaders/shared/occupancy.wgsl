// Empty-space skipping: a coarse occupancy grid of the density texture, one bit per block of
// B^3 voxels, set when any voxel within OCCUPANCY_MARGIN (2) voxels of the block is above 0 (air
// at or below -1000 HU and the outside of a reconstruction circle are exactly 0). Every sample in
// a clear block reads 8 texels that are all 0, so it is exactly 0 and skipping it leaves every
// line integral bit for bit as it was (acc + 0.0 == acc).
// Host: src/render/raymarch.rs (`Occupancy`: the buffer's layout, built from the densities;
// `Occupancy::run` is this file's CPU twin). Keep in sync with `Occupancy::words` there.
// Layout of `occupancy`: words 0..2 the grid in blocks (x, y, z), word 3 the block size B in
// voxels, then the bits, block index x + gx * (y + gy * z), bit i in word 4 + i / 32.
@group(0) @binding(4) var<storage, read> occupancy: array<u32>;

// The block of sample `k` of the line p0 + dp * k, whether it is occupied, and its samples
// around k: `first` the first sample of the block's run through k (at least `lo`, at most k),
// `end` the first sample past it (at least k + 1, at most n).
struct OccupancyRun {
    first: u32,
    end: u32,
    occupied: bool,
};

fn occupancy_run(p0: vec3<f32>, dp: vec3<f32>, k: u32, lo_k: u32, n: u32) -> OccupancyRun {
    let grid = vec3<i32>(i32(occupancy[0]), i32(occupancy[1]), i32(occupancy[2]));
    let bs = f32(occupancy[3]);
    let p = p0 + dp * f32(k);
    let b = clamp(vec3<i32>(floor((p + vec3<f32>(0.5)) / bs)), vec3<i32>(0), grid - vec3<i32>(1));
    let idx = u32(b.x + grid.x * (b.y + grid.y * b.z));
    let occupied = (occupancy[4u + (idx >> 5u)] & (1u << (idx & 31u))) != 0u;
    let lo = vec3<f32>(b) * bs - vec3<f32>(0.5);
    let hi = lo + vec3<f32>(bs);
    var t_enter = -3.0e38;
    var t_exit = 3.0e38;
    for (var a = 0u; a < 3u; a = a + 1u) {
        if dp[a] > 0.0 {
            t_enter = max(t_enter, (lo[a] - p0[a]) / dp[a]);
            t_exit = min(t_exit, (hi[a] - p0[a]) / dp[a]);
        } else if dp[a] < 0.0 {
            t_enter = max(t_enter, (hi[a] - p0[a]) / dp[a]);
            t_exit = min(t_exit, (lo[a] - p0[a]) / dp[a]);
        }
    }
    let first = u32(clamp(ceil(t_enter), f32(lo_k), f32(k)));
    let end = u32(clamp(floor(t_exit) + 1.0, f32(k + 1u), f32(n)));
    return OccupancyRun(first, end, occupied);
}

// The samples [first, end) of a line of n samples that may be nonzero: the leading and trailing
// runs of clear blocks are cut off (the samples between are all taken, clear blocks or not, so
// the loop over them is the plain loop of every sample).
fn occupied_span(p0: vec3<f32>, dp: vec3<f32>, n: u32) -> vec2<u32> {
    var first = 0u;
    loop {
        if first >= n {
            break;
        }
        let run = occupancy_run(p0, dp, first, first, n);
        if run.occupied {
            break;
        }
        first = run.end;
    }
    var end = n;
    loop {
        if end <= first {
            break;
        }
        let run = occupancy_run(p0, dp, end - 1u, first, n);
        if run.occupied {
            break;
        }
        end = run.first;
    }
    return vec2<u32>(first, end);
}
