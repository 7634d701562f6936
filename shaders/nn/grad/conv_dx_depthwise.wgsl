// dX of a depthwise convolution (groups = Cin = Cout = C, C % 4 == 0): one invocation per input
// pixel x channel quad (vec4), the quad is workgroup_id.z (uniform weight loads); taps that do
// not reach the pixel under the stride are skipped.
// Bindings: 0 dy [n, oh, ow, C] vec4, 1 wt [KH][KW][C] vec4, 2 dx [n, h, w, C] vec4 (written),
// 3 params (total = n * h * w).
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> dy: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> wt: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> dx: array<vec4<f32>>;
@group(0) @binding(3) var<uniform> p: GradConvParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let m = flat_id(wid, nwg, lid);
    if (m >= p.total) {
        return;
    }
    let q = wid.z;
    let c4 = p.cout / 4u;
    let ix = m % p.w;
    let t = m / p.w;
    let iy = t % p.h;
    let n = t / p.h;
    let sh = i32(p.sh);
    let sw = i32(p.sw);
    var a = vec4<f32>(0.0);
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
            a = fma(dy[(row + u32(tx / sw)) * c4 + q], wt[(ky * p.kw + kx) * c4 + q], a);
        }
    }
    dx[m * c4 + q] = a;
}
