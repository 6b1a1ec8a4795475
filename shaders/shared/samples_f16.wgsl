// Light-field samples stored as f16, two per word. CPU twin: `SampleData::fetch`.
#include "shared/pages.wgsl"

fn fetch_sample(idx: u32, scale: f32) -> f32 {
    let word = fetch_word(idx >> 25u, (idx & 0x1ffffffu) >> 1u);
    return unpack2x16float(word)[idx & 1u] * scale;
}
