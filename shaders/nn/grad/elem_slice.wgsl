// Channel slice of NHWC x [M pixels, C]: y [M, Cs] = channels [off, off + Cs) of x (backward of
// channel concatenation). One output element per invocation (grid_1d).
// P16: a = (m, cs, c, off).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> y: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.x * p.a.y) {
        return;
    }
    let c = i % p.a.y;
    let m = i / p.a.y;
    y[i] = x[m * p.a.z + p.a.w + c];
}
