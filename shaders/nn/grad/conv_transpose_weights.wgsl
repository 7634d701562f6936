// Dense weights [KH][KW][Cin][Cout_pad] to the dX kernels' layout [KH][KW][Cout][Cinp]
// (Cinp = p.cinp >= Cin, a multiple of 4, zero padded). With p.flip != 0 the taps are reversed
// (tap k takes tap KH * KW - 1 - k: the kernel rotated by 180 degrees), which makes dX of a
// stride-1 convolution a plain convolution of dY. One invocation per four consecutive output
// elements (input channels ci .. ci + 3 of one tap and output channel); p.total = their count.
// Bindings: 0 wt, 1 wt_t (written), 2 params.
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> wt: array<f32>;
@group(0) @binding(1) var<storage, read_write> wt_t: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> p: GradConvParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = flat_id(wid, nwg, lid);
    if (i >= p.total) {
        return;
    }
    let cq = p.cinp / 4u;
    let ci0 = (i % cq) * 4u;
    let t = i / cq;
    let co = t % p.cout;
    let k = t / p.cout;
    let ks = select(k, p.kh * p.kw - 1u - k, p.flip != 0u);
    var v = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let ci = ci0 + j;
        if (ci < p.cin) {
            v[j] = wt[(ks * p.cin + ci) * p.cout_pad + co];
        }
    }
    wt_t[i] = v;
}
