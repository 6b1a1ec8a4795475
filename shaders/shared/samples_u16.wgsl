// Light-field samples stored as u16 times a per-field scale, two per u32 word: 8 pages of 2^25
// samples (2^24 words).
// CPU twin: src/lightfield/render_2pp.rs `SampleData::fetch`.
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

fn fetch_sample(idx: u32, scale: f32) -> f32 {
    let word = fetch_word(idx >> 25u, (idx & 0x1ffffffu) >> 1u);
    return f32(extractBits(word, (idx & 1u) * 16u, 16u)) * scale;
}
