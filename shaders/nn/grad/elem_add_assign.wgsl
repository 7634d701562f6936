// acc += x elementwise over n elements, in place (gradient of a tensor used twice).
// One element per invocation (grid_1d). P16: a.x = n.
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read_write> acc: array<f32>;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.x) {
        return;
    }
    acc[i] = acc[i] + x[i];
}
