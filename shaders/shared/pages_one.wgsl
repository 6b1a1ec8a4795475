// Light-field samples that fit one storage page (fewer than 2^25 samples): pages.wgsl's
// `fetch_word` without its switch over the 8 pages, the render pipelines' variant for such
// fields (src/lightfield/render.rs; faster on lavapipe, docs/performance.md). It replaces
// shared/pages.wgsl where the composition substitutes it; the other page bindings stay in the
// bind-group layout, unused.
// CPU twin: src/lightfield/samples.rs (`SampleData::fetch`, `SampleData::word`).
@group(0) @binding(4) var<storage, read> page0: array<u32>;

fn fetch_word(page: u32, w: u32) -> u32 {
    return page0[w];
}
