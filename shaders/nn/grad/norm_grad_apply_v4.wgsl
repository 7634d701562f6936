// Training-norm backward, stage 3 (as norm_grad_apply.wgsl, the same arithmetic) four channels
// at a time, for C % 4 == 0: dx = gamma[c] * rstd / P * (P dy - sum dy - xhat sum dy xhat),
// xhat = (x - mean) * rstd, x viewed as [G, P, C], the (mean, rstd) and (sum dy, sum dy xhat)
// pairs of channel s = g * C + c at stats[2 s ..] and red[2 s ..]. One channel quad of one
// pixel per invocation (grid_1d). P16: a = (g, p, c, quads).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> dy: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> stats: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> red: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> gamma: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> dx: array<vec4<f32>>;
@group(0) @binding(6) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.w) {
        return;
    }
    let cq = p.a.z / 4u;
    let q = i % cq;
    let g = (i / cq) / p.a.y;
    // Channels 4q .. 4q + 3 of group g: their pairs at vec4 index (g C + 4 q) / 2 and the next.
    let s2 = (g * p.a.z + q * 4u) / 2u;
    let a = stats[s2];
    let b = stats[s2 + 1u];
    let ra = red[s2];
    let rb = red[s2 + 1u];
    let mean = vec4<f32>(a.x, a.z, b.x, b.z);
    let rstd = vec4<f32>(a.y, a.w, b.y, b.w);
    let sum_dy = vec4<f32>(ra.x, ra.z, rb.x, rb.z);
    let sum_dy_xhat = vec4<f32>(ra.y, ra.w, rb.y, rb.w);
    let xhat = (x[i] - mean) * rstd;
    let n = f32(p.a.y);
    dx[i] = gamma[q] * rstd / n * (n * dy[i] - sum_dy - xhat * sum_dy_xhat);
}
