// Training-norm backward, stage 1: with x viewed as [G groups, P pixels, C] and chunks of S
// pixels as in norm_stats_partial.wgsl, each (group, chunk, channel) sums dy and dy * xhat,
// xhat = (x - mean) * rstd (stats of norm_stats_final.wgsl), into part[2 i], part[2 i + 1],
// i = (g * K + k) * C + c. One (g, k, c) per invocation (grid_1d, channel fastest).
// P16: a = (g, p, c, s), b = (k, total, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> dy: array<f32>;
@group(0) @binding(2) var<storage, read> stats: array<f32>;
@group(0) @binding(3) var<storage, read_write> part: array<f32>;
@group(0) @binding(4) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.b.y) {
        return;
    }
    let nc = p.a.z;
    let c = i % nc;
    let t = i / nc;
    let k = t % p.b.x;
    let g = t / p.b.x;
    let s = g * nc + c;
    let mean = stats[2u * s];
    let rstd = stats[2u * s + 1u];
    let p0 = k * p.a.w;
    let p1 = min(p0 + p.a.w, p.a.y);
    let base = g * p.a.y;
    var s1 = 0.0;
    var s2 = 0.0;
    for (var q = p0; q < p1; q++) {
        let j = (base + q) * nc + c;
        let d = dy[j];
        s1 += d;
        s2 += d * ((x[j] - mean) * rstd);
    }
    part[2u * i] = s1;
    part[2u * i + 1u] = s2;
}
