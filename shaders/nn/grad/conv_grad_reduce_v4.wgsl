// conv_grad_reduce.wgsl four elements at a time (len % 4 == 0): grad[e] += sum over c = 0..
// nchunk-1 (in this order) of partial[c * len + e], the same sums per element.
// Bindings: 0 partial [nchunk][len], 1 grad [len] (read-write), 2 params (a.x = len / 4,
// a.y = nchunk).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> partial: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> grad: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = gid.x + gid.y * nwg.x * 64u;
    let quads = p.a.x;
    if (e >= quads) {
        return;
    }
    var s = vec4<f32>(0.0);
    for (var c = 0u; c < p.a.y; c++) {
        s += partial[c * quads + e];
    }
    grad[e] += s;
}
