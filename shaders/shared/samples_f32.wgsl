// Light-field samples stored as f32: 8 storage pages of 2^25 samples.
// CPU twin: src/lightfield/render_2pp.rs `SampleData::fetch`.
@group(0) @binding(4) var<storage, read> page0: array<f32>;
@group(0) @binding(5) var<storage, read> page1: array<f32>;
@group(0) @binding(6) var<storage, read> page2: array<f32>;
@group(0) @binding(7) var<storage, read> page3: array<f32>;
@group(0) @binding(8) var<storage, read> page4: array<f32>;
@group(0) @binding(9) var<storage, read> page5: array<f32>;
@group(0) @binding(10) var<storage, read> page6: array<f32>;
@group(0) @binding(11) var<storage, read> page7: array<f32>;

fn fetch_sample(idx: u32, scale: f32) -> f32 {
    let local = idx & 0x1ffffffu;
    switch idx >> 25u {
        case 0u: { return page0[local]; }
        case 1u: { return page1[local]; }
        case 2u: { return page2[local]; }
        case 3u: { return page3[local]; }
        case 4u: { return page4[local]; }
        case 5u: { return page5[local]; }
        case 6u: { return page6[local]; }
        default: { return page7[local]; }
    }
}
