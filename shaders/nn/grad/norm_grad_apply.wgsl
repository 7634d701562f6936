// Training-norm backward, stage 3: dx = gamma[c] * rstd / P * (P dy - sum dy - xhat sum dy xhat)
// per element, xhat = (x - mean) * rstd, with the stats of norm_stats_final.wgsl and the group
// sums of norm_grad_final.wgsl (x viewed as [G groups, P pixels, C]).
// One element per invocation (grid_1d). P16: a = (g, p, c, total).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> dy: array<f32>;
@group(0) @binding(2) var<storage, read> stats: array<f32>;
@group(0) @binding(3) var<storage, read> red: array<f32>;
@group(0) @binding(4) var<storage, read> gamma: array<f32>;
@group(0) @binding(5) var<storage, read_write> dx: array<f32>;
@group(0) @binding(6) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.w) {
        return;
    }
    let nc = p.a.z;
    let c = i % nc;
    let g = i / (p.a.y * nc);
    let s = g * nc + c;
    let rstd = stats[2u * s + 1u];
    let xhat = (x[i] - stats[2u * s]) * rstd;
    let n = f32(p.a.y);
    dx[i] = gamma[c] * rstd / n * (n * dy[i] - red[2u * s] - xhat * red[2u * s + 1u]);
}
