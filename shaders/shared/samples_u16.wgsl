// Light-field samples stored as u16 steps of a per-field scale (mm), two per word.
// CPU twin: `SampleData::fetch`.
#include "shared/pages.wgsl"

fn fetch_sample(idx: u32, scale: f32) -> f32 {
    let word = fetch_word(idx >> 25u, (idx & 0x1ffffffu) >> 1u);
    return f32(extractBits(word, (idx & 1u) * 16u, 16u)) * scale;
}
