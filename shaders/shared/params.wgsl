// Uniform / storage structs shared by the ray-march and the bakers.
// Keep in sync with src/render/raymarch.rs (`MarchParams`, `FanParams`): sizes are checked
// against naga's layout in tests/shaders.rs.

struct MarchParams {
    // Volume size in voxels (x, y, z), w unused.
    dims: vec4<u32>,
    // Detector columns, rows, number of fans in this dispatch, unused.
    cols: u32,
    rows: u32,
    n_fans: u32,
    _pad0: u32,
    // Maximum step along the ray, in voxels.
    step_vox: f32,
    _pad1: f32,
    _pad2: f32,
    _pad3: f32,
};

// One DRR's rays: positions in continuous voxel indices, the pixel offsets also in mm so that the
// integral comes out in mm whatever the voxel spacing and direction cosines.
struct FanParams {
    source_vox: vec4<f32>,
    pixel00_vox: vec4<f32>,
    col_step_vox: vec4<f32>,
    row_step_vox: vec4<f32>,
    // pixel00 - source, in mm.
    pixel00_rel_mm: vec4<f32>,
    col_step_mm: vec4<f32>,
    row_step_mm: vec4<f32>,
};
