// Volume sampling by the texture unit (hardware trilinear, clamp-to-edge).
// CPU twin: src/render/raymarch.rs `sample_density` (same clamp-to-edge trilinear).
@group(0) @binding(3) var volume_tex: texture_3d<f32>;
// Binding 4 is the occupancy grid (shared/occupancy.wgsl).
@group(0) @binding(5) var volume_sampler: sampler;

fn sample_density(p_vox: vec3<f32>) -> f32 {
    let size = vec3<f32>(textureDimensions(volume_tex));
    return textureSampleLevel(volume_tex, volume_sampler, (p_vox + vec3<f32>(0.5)) / size, 0.0).r;
}
