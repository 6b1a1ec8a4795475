// Volume sampling by 8 textureLoads blended here (adapters without filterable r32float).
// CPU twin: src/render/raymarch.rs `sample_density` (same clamp-to-edge trilinear).
@group(0) @binding(3) var volume_tex: texture_3d<f32>;

fn sample_density(p_vox: vec3<f32>) -> f32 {
    let size = vec3<i32>(textureDimensions(volume_tex));
    let hi = size - vec3<i32>(1);
    let fl = floor(p_vox);
    let f = p_vox - fl;
    let i0 = vec3<i32>(fl);
    let a = clamp(i0, vec3<i32>(0), hi);
    let b = clamp(i0 + vec3<i32>(1), vec3<i32>(0), hi);
    let c000 = textureLoad(volume_tex, vec3<i32>(a.x, a.y, a.z), 0).r;
    let c100 = textureLoad(volume_tex, vec3<i32>(b.x, a.y, a.z), 0).r;
    let c010 = textureLoad(volume_tex, vec3<i32>(a.x, b.y, a.z), 0).r;
    let c110 = textureLoad(volume_tex, vec3<i32>(b.x, b.y, a.z), 0).r;
    let c001 = textureLoad(volume_tex, vec3<i32>(a.x, a.y, b.z), 0).r;
    let c101 = textureLoad(volume_tex, vec3<i32>(b.x, a.y, b.z), 0).r;
    let c011 = textureLoad(volume_tex, vec3<i32>(a.x, b.y, b.z), 0).r;
    let c111 = textureLoad(volume_tex, vec3<i32>(b.x, b.y, b.z), 0).r;
    let x00 = mix(c000, c100, f.x);
    let x10 = mix(c010, c110, f.x);
    let x01 = mix(c001, c101, f.x);
    let x11 = mix(c011, c111, f.x);
    return mix(mix(x00, x10, f.y), mix(x01, x11, f.y), f.z);
}

// The samples p0 + dp * k of one line (voxel coordinates, as the CPU twin takes them).
struct LineSampler {
    p0: vec3<f32>,
    dp: vec3<f32>,
};

fn line_sampler(p0_vox: vec3<f32>, dp_vox: vec3<f32>) -> LineSampler {
    return LineSampler(p0_vox, dp_vox);
}

fn sample_line(s: LineSampler, k: f32) -> f32 {
    return sample_density(s.p0 + s.dp * k);
}
