// Per-pixel softmax cross-entropy and its gradient w.r.t. the logits (scalar channel loads, any
// k). NHWC logits z [m, k] (m = n * h * w pixels), target class t [m] (u32; an index >= k is
// clamped to k - 1), weight w [m]:
//   loss_p = w_p * (logsumexp(z_p) - z_p[t_p]),  dz_p = w_p * (softmax(z_p) - onehot(t_p)),
// logsumexp max-shifted. A pixel of weight 0 gets loss 0 and gradient 0 without touching exp.
// One pixel per invocation (grid_1d, 64 wide). P16: a = (m, k, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> z: array<f32>;
@group(0) @binding(1) var<storage, read> target_class: array<u32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read_write> dz: array<f32>;
@group(0) @binding(4) var<storage, read_write> loss: array<f32>;
@group(0) @binding(5) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let m = p.a.x;
    let k = p.a.y;
    if (i >= m) {
        return;
    }
    let base = i * k;
    let w = weight[i];
    if (w == 0.0) {
        for (var c = 0u; c < k; c++) {
            dz[base + c] = 0.0;
        }
        loss[i] = 0.0;
        return;
    }
    let t = min(target_class[i], k - 1u);
    var mx = z[base];
    for (var c = 1u; c < k; c++) {
        mx = max(mx, z[base + c]);
    }
    var s = 0.0;
    for (var c = 0u; c < k; c++) {
        s += exp(z[base + c] - mx);
    }
    let inv = 1.0 / s;
    for (var c = 0u; c < k; c++) {
        var g = exp(z[base + c] - mx) * inv;
        if (c == t) {
            g -= 1.0;
        }
        dz[base + c] = w * g;
    }
    loss[i] = w * (log(s) - (z[base + t] - mx));
}
