// nn/grad/elem_slice.wgsl four channels at a time, for Cs, C and off all multiples of 4:
// y [M, Cs] = channels [off, off + Cs) of NHWC x [M pixels, C]. One output channel quad per
// invocation (grid_1d). P16: a = (m, cs / 4, c / 4, off / 4).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> y: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.x * p.a.y) {
        return;
    }
    let q = i % p.a.y;
    let m = i / p.a.y;
    y[i] = x[m * p.a.z + p.a.w + q];
}
