// Dense weights [KH][KW][Cin][Cout_pad] to the dX kernels' layout [KH][KW][Cout][Cinp]
// (Cinp = Cin rounded up to 8, zero padded). One invocation per output element.
// Bindings: 0 wt, 1 wt_t (written), 2 params.
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> wt: array<f32>;
@group(0) @binding(1) var<storage, read_write> wt_t: array<f32>;
@group(0) @binding(2) var<uniform> p: GradConvParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = flat_id(wid, nwg, lid);
    if (i >= p.kh * p.kw * p.cout * p.cinp) {
        return;
    }
    let ci = i % p.cinp;
    let t = i / p.cinp;
    let co = t % p.cout;
    let k = t / p.cout;
    var v = 0.0;
    if (ci < p.cin) {
        v = wt[(k * p.cin + ci) * p.cout_pad + co];
    }
    wt_t[i] = v;
}
