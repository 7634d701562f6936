// The 3x3 depthwise weights [9][C] rotated by 180 degrees into an rgba32float texture of C / 4 x 9
// texels: texel (q, t) = W[8 - t][4q .. 4q + 3]. dX of a stride-1 depthwise convolution is then
// the depthwise convolution of dY with this kernel (conv_dw3_s1_tex.wgsl). One texel per
// invocation (grid_1d); p = (C / 4, 0, 0, 0).
@group(0) @binding(0) var<storage, read> wt: array<vec4<f32>>;
@group(0) @binding(1) var dst: texture_storage_2d<rgba32float, write>;
@group(0) @binding(2) var<uniform> p: vec4<u32>;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= 9u * p.x) {
        return;
    }
    let q = i % p.x;
    let t = i / p.x;
    textureStore(dst, vec2<u32>(q, t), wt[(8u - t) * p.x + q]);
}
