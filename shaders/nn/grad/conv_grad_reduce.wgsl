// grad[e] += sum over c = 0..nchunk-1 (in this order) of partial[c * len + e], e < len: the
// deterministic second pass of the convolution parameter gradients.
// Bindings: 0 partial [nchunk][len], 1 grad [len] (read-write), 2 params (a.x = len,
// a.y = nchunk).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> partial: array<f32>;
@group(0) @binding(1) var<storage, read_write> grad: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = gid.x + gid.y * nwg.x * 64u;
    let len = p.a.x;
    if (e >= len) {
        return;
    }
    var s = 0.0;
    for (var c = 0u; c < p.a.y; c++) {
        s += partial[c * len + e];
    }
    grad[e] += s;
}
