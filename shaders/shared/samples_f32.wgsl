// Light-field samples stored as f32, one per word. CPU twin: `SampleData::fetch`.
#include "shared/pages.wgsl"

fn fetch_sample(idx: u32, scale: f32) -> f32 {
    return bitcast<f32>(fetch_word(idx >> 25u, idx & 0x1ffffffu));
}
