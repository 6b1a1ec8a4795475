// Volume sampling by the texture unit (hardware trilinear, clamp-to-edge).
// CPU twin: src/render/raymarch.rs `sample_density` (same clamp-to-edge trilinear).
@group(0) @binding(3) var volume_tex: texture_3d<f32>;
// Binding 4 is the occupancy grid (shared/occupancy.wgsl).
@group(0) @binding(5) var volume_sampler: sampler;

// The samples p0 + dp * k of one line, in the texture's normalised coordinates
// ((p + 0.5) / size), set up once per line: a sample costs a multiply-add, not a divide.
struct LineSampler {
    q0: vec3<f32>,
    dq: vec3<f32>,
};

fn line_sampler(p0_vox: vec3<f32>, dp_vox: vec3<f32>) -> LineSampler {
    let inv_size = vec3<f32>(1.0) / vec3<f32>(textureDimensions(volume_tex));
    return LineSampler((p0_vox + vec3<f32>(0.5)) * inv_size, dp_vox * inv_size);
}

fn sample_line(s: LineSampler, k: f32) -> f32 {
    return textureSampleLevel(volume_tex, volume_sampler, s.q0 + s.dq * k, 0.0).r;
}
