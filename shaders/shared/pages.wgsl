// Light-field samples in 8 storage pages of 2^25 samples, read as u32 words whatever the sample
// type (f32: one sample a word; f16 and u16: two a word, the low half first). The SAMPLES
// include (shared/samples_*.wgsl) turns a word into mm.
// CPU twin: src/lightfield/samples.rs (`SampleData::fetch`, `SampleData::word`).
@group(0) @binding(4) var<storage, read> page0: array<u32>;
@group(0) @binding(5) var<storage, read> page1: array<u32>;
@group(0) @binding(6) var<storage, read> page2: array<u32>;
@group(0) @binding(7) var<storage, read> page3: array<u32>;
@group(0) @binding(8) var<storage, read> page4: array<u32>;
@group(0) @binding(9) var<storage, read> page5: array<u32>;
@group(0) @binding(10) var<storage, read> page6: array<u32>;
@group(0) @binding(11) var<storage, read> page7: array<u32>;

fn fetch_word(page: u32, w: u32) -> u32 {
    switch page {
        case 0u: { return page0[w]; }
        case 1u: { return page1[w]; }
        case 2u: { return page2[w]; }
        case 3u: { return page3[w]; }
        case 4u: { return page4[w]; }
        case 5u: { return page5[w]; }
        case 6u: { return page6[w]; }
        default: { return page7[w]; }
    }
}
