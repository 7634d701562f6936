// Training-norm statistics, stage 1: x viewed as NHWC [G groups, P pixels, C] (batch norm:
// G = 1, P = n h w; instance norm: G = n, P = h w) is cut into chunks of S pixels; for each
// (group, chunk, channel) the chunk's mean and centred sum of squares (two passes over the
// chunk) go to part[2 i], part[2 i + 1], i = (g * K + k) * C + c, K = ceil(P / S).
// One (g, k, c) per invocation (grid_1d, channel fastest).
// P16: a = (g, p, c, s), b = (k, total, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> part: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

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
    let p0 = k * p.a.w;
    let p1 = min(p0 + p.a.w, p.a.y);
    let base = g * p.a.y;
    var s = 0.0;
    for (var q = p0; q < p1; q++) {
        s += x[(base + q) * nc + c];
    }
    let mean = s / f32(p1 - p0);
    var m2 = 0.0;
    for (var q = p0; q < p1; q++) {
        let d = x[(base + q) * nc + c] - mean;
        m2 += d * d;
    }
    part[2u * i] = mean;
    part[2u * i + 1u] = m2;
}
