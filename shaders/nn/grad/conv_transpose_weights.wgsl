// Dense weights [KH][KW][Cin][Cout_pad] to the dX kernels' layout [KH][KW][Cout][Cinp]
// (Cinp = p.cinp >= Cin, zero padded). With p.flip != 0 the taps are reversed (tap k takes
// tap KH * KW - 1 - k: the kernel rotated by 180 degrees), which makes dX of a stride-1
// convolution a plain convolution of dY. One invocation per output element.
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
        let ks = select(k, p.kh * p.kw - 1u - k, p.flip != 0u);
        v = wt[(ks * p.cin + ci) * p.cout_pad + co];
    }
    wt_t[i] = v;
}
