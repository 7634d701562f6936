// Dice loss, stage 3 of 3: gradient of L = (scale / n) Σ_i L_i w.r.t. the 2 logits of every
// pixel, from the per-image sums (I, Σ p, Σ g) of nn/grad/loss_dice_final.wgsl. With
// S = Σ p + Σ g, L_i = 1 - (2 I + s) / (S + s):
//   dL_i/dp = -(2 g (S + s) - (2 I + s)) / (S + s)^2,  dp/dz1 = p (1 - p) = -dp/dz0,
// so dz = (scale / n) dL_i/dp p (1 - p) * (-1, 1).
// One pixel per invocation (grid_1d, 64 wide). P16: a = (n, hw, bits(scale / n), bits(s)).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> z: array<vec2<f32>>;
@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read> sums: array<f32>;
@group(0) @binding(3) var<storage, read_write> dz: array<vec2<f32>>;
@group(0) @binding(4) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = gid.x + gid.y * nwg.x * 64u;
    let n = p.a.x;
    let hw = p.a.y;
    let coef = bitcast<f32>(p.a.z);
    let smoothing = bitcast<f32>(p.a.w);
    if (idx >= n * hw) {
        return;
    }
    let img = idx / hw;
    let inter = sums[3u * img];
    let den = sums[3u * img + 1u] + sums[3u * img + 2u] + smoothing;
    let l = z[idx];
    let prob = 1.0 / (1.0 + exp(l.x - l.y));
    let dldp = -(2.0 * g[idx] * den - (2.0 * inter + smoothing)) / (den * den);
    let d1 = coef * dldp * prob * (1.0 - prob);
    dz[idx] = vec2<f32>(-d1, d1);
}
