// Training norms' y = act((x - mean) * rstd * gamma[c] + beta[c]) (as instnorm_apply.wgsl, the
// same arithmetic) four channels at a time, for C % 4 == 0: x viewed as
// [G, P, C] with the statistics of norm_stats_final.wgsl (stats[2 s] = mean, stats[2 s + 1] =
// rstd, s = g * C + c). One channel quad of one pixel per invocation (grid_1d).
// P16: a = (g, p, c, act), b = (quads, 0, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> stats: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> gamma: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> beta: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>;
@group(0) @binding(5) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.b.x) {
        return;
    }
    let cq = p.a.z / 4u;
    let q = i % cq;
    // Batch norm has one group: no division by the pixel count.
    var g = 0u;
    if (p.a.x > 1u) {
        g = (i / cq) / p.a.y;
    }
    // Channels 4q .. 4q + 3 of group g: (mean, rstd) pairs at vec4 index (g C + 4 q) / 2.
    let s2 = (g * p.a.z + q * 4u) / 2u;
    let a = stats[s2];
    let b = stats[s2 + 1u];
    let mean = vec4<f32>(a.x, a.z, b.x, b.z);
    let rstd = vec4<f32>(a.y, a.w, b.y, b.w);
    let v = (x[i] - mean) * rstd * gamma[q] + beta[q];
    let act = p.a.w;
    y[i] = vec4<f32>(activate(v.x, act), activate(v.y, act), activate(v.z, act), activate(v.w, act));
}
