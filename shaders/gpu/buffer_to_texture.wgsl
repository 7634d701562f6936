// Row-major copy of vec4s into an rgba32float texture: texel (x, y) = src[y * width + x], one
// texel per invocation (grid_1d). Used where a transfer copy's 256-byte row alignment does not
// hold. p = (width, height, 0, 0).
@group(0) @binding(0) var<storage, read> src: array<vec4<f32>>;
@group(0) @binding(1) var dst: texture_storage_2d<rgba32float, write>;
@group(0) @binding(2) var<uniform> p: vec4<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.x * p.y) {
        return;
    }
    textureStore(dst, vec2<u32>(i % p.x, i / p.x), src[i]);
}
