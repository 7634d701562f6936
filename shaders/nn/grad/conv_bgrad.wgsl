// Bias gradient, first pass: partial[c][o] = sum of dy[r, ox, o] over the rows r of chunk c
// (see conv_grad_common.wgsl) and all ox; 0 for padding entries o >= cout.
// Bindings: 0 dy [n, oh, ow, cout], 1 partial [nchunk][blen] with blen = p.wlen (the bias
// buffer's length), 2 params. One invocation per (chunk, o), o fastest.
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> dy: array<f32>;
@group(0) @binding(1) var<storage, read_write> partial: array<f32>;
@group(0) @binding(2) var<uniform> p: GradConvParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = flat_id(wid, nwg, lid);
    if (i >= p.nchunk * p.wlen) {
        return;
    }
    let o = i % p.wlen;
    let c = i / p.wlen;
    var s = 0.0;
    if (o < p.cout) {
        let rr = chunk_rows(c, p.rows, p.nchunk);
        for (var e = rr.x * p.ow; e < rr.y * p.ow; e++) {
            s += dy[e * p.cout + o];
        }
    }
    partial[i] = s;
}
