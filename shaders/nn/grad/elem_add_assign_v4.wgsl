// elem_add_assign.wgsl four elements at a time (n % 4 == 0): acc += x in place.
// One element quad per invocation (grid_1d). P16: a.x = quads.
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read_write> acc: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.x) {
        return;
    }
    acc[i] = acc[i] + x[i];
}
