// The adapter's floor for `lfdrr profile` (src/gpu/profile.rs, whose CPU twin `floor_cpu` has
// the same math): invocation t XORs words t, t + n_threads, t + 2 n_threads, ... of `words` (so
// the dispatch reads every word once) and writes its XOR. With n_threads = 0 every invocation
// returns at once: an empty dispatch.

// Keep in sync with `FloorParams` in src/gpu/profile.rs.
struct FloorParams {
    n_words: u32,
    n_threads: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: FloorParams;
// The kernel layer's record slot; unused by this stage.
@group(0) @binding(1) var<storage, read> unused_records: array<u32>;
@group(0) @binding(2) var<storage, read_write> out: array<u32>;
@group(0) @binding(3) var<storage, read> words: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let t = gid.x;
    if (t >= params.n_threads) {
        return;
    }
    var acc = 0u;
    for (var i = t; i < params.n_words; i = i + params.n_threads) {
        acc = acc ^ words[i];
    }
    out[t] = acc;
}
