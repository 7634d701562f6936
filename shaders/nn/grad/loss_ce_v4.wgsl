// Per-pixel softmax cross-entropy and its gradient w.r.t. the logits, vec4 channel loads (k a
// multiple of 4; nn/grad/loss_ce.wgsl is the scalar version and defines the semantics).
// NHWC logits z [m, k] as m * k / 4 vec4, target class t [m] (u32; an index >= k is clamped to
// k - 1), weight w [m]:
//   loss_p = w_p * (logsumexp(z_p) - z_p[t_p]),  dz_p = w_p * (softmax(z_p) - onehot(t_p)),
// logsumexp max-shifted. A pixel of weight 0 gets loss 0 and gradient 0.
// One pixel per invocation (grid_1d, 64 wide). P16: a = (m, k, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> z: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> target_class: array<u32>;
@group(0) @binding(2) var<storage, read> weight: array<f32>;
@group(0) @binding(3) var<storage, read_write> dz: array<vec4<f32>>;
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
    let q = k / 4u;
    let base = i * q;
    let w = weight[i];
    if (w == 0.0) {
        for (var c = 0u; c < q; c++) {
            dz[base + c] = vec4<f32>(0.0);
        }
        loss[i] = 0.0;
        return;
    }
    let t = min(target_class[i], k - 1u);
    var mx4 = z[base];
    for (var c = 1u; c < q; c++) {
        mx4 = max(mx4, z[base + c]);
    }
    let mx = max(max(mx4.x, mx4.y), max(mx4.z, mx4.w));
    var s4 = vec4<f32>(0.0);
    for (var c = 0u; c < q; c++) {
        s4 += exp(z[base + c] - vec4<f32>(mx));
    }
    let s = (s4.x + s4.y) + (s4.z + s4.w);
    let inv = 1.0 / s;
    let tq = t / 4u;
    let onehot = vec4<f32>(vec4<u32>(0u, 1u, 2u, 3u) == vec4<u32>(t % 4u));
    for (var c = 0u; c < q; c++) {
        var g = exp(z[base + c] - vec4<f32>(mx)) * inv;
        if (c == tq) {
            g -= onehot;
        }
        dz[base + c] = w * g;
    }
    let zt = z[base + tq][t % 4u];
    loss[i] = w * (log(s) - (zt - mx));
}
