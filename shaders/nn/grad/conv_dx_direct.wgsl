// dX of any convolution (groups, stride, padding, dilation): one input element per
// invocation, channel fastest: dx[m, ci] = sum over taps reaching m and the output channels
// o of ci's group of dy[m', o] * wt[o][ky][kx][ci % cin_g].
// Bindings: 0 dy [n, oh, ow, cout], 1 wt [Cout][KH][KW][Cin/groups], 2 dx [n, h, w, cin]
// (written), 3 params (total = n * h * w * cin).
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> dy: array<f32>;
@group(0) @binding(1) var<storage, read> wt: array<f32>;
@group(0) @binding(2) var<storage, read_write> dx: array<f32>;
@group(0) @binding(3) var<uniform> p: GradConvParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = flat_id(wid, nwg, lid);
    if (i >= p.total) {
        return;
    }
    let ci = i % p.cin;
    let m = i / p.cin;
    let ix = m % p.w;
    let t = m / p.w;
    let iy = t % p.h;
    let n = t / p.h;
    let g = ci / p.cin_g;
    let ii = ci % p.cin_g;
    let o0 = g * p.cout_g;
    let sh = i32(p.sh);
    let sw = i32(p.sw);
    var a = 0.0;
    for (var ky = 0u; ky < p.kh; ky++) {
        let ty = i32(iy + p.pt) - i32(ky * p.dh);
        if (ty < 0 || ty % sh != 0 || ty / sh >= i32(p.oh)) {
            continue;
        }
        let row = (n * p.oh + u32(ty / sh)) * p.ow;
        for (var kx = 0u; kx < p.kw; kx++) {
            let tx = i32(ix + p.pl) - i32(kx * p.dw);
            if (tx < 0 || tx % sw != 0 || tx / sw >= i32(p.ow)) {
                continue;
            }
            let db = (row + u32(tx / sw)) * p.cout + o0;
            var wi = ((o0 * p.kh + ky) * p.kw + kx) * p.cin_g + ii;
            let wstep = p.kh * p.kw * p.cin_g;
            for (var o = 0u; o < p.cout_g; o++) {
                a = fma(dy[db + o], wt[wi], a);
                wi += wstep;
            }
        }
    }
    dx[i] = a;
}
