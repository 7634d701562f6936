// Training-norm statistics, stage 2: for each (group g, channel c) combines the chunk means and
// centred sums of squares of norm_stats_partial.wgsl in chunk order (Chan et al.'s pairwise
// update, no E[x^2] - E[x]^2 cancellation) into the biased variance over the P pixels, and
// writes stats[2 s] = mean, stats[2 s + 1] = 1 / sqrt(var + eps) and stats[2 G C + s] = var,
// s = g * C + c. One (g, c) per invocation (grid_1d).
// P16: a = (g, p, c, s), b = (k, eps bits, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> part: array<f32>;
@group(0) @binding(1) var<storage, read_write> stats: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let nc = p.a.z;
    let groups = p.a.x;
    if (i >= groups * nc) {
        return;
    }
    let c = i % nc;
    let g = i / nc;
    var count = 0.0;
    var mean = 0.0;
    var m2 = 0.0;
    for (var k = 0u; k < p.b.x; k++) {
        let j = (g * p.b.x + k) * nc + c;
        let p0 = k * p.a.w;
        let nb = f32(min(p0 + p.a.w, p.a.y) - p0);
        let total = count + nb;
        let delta = part[2u * j] - mean;
        mean += delta * (nb / total);
        m2 += part[2u * j + 1u] + delta * delta * (count * nb / total);
        count = total;
    }
    let var_b = m2 / f32(p.a.y);
    stats[2u * i] = mean;
    stats[2u * i + 1u] = inverseSqrt(var_b + bitcast<f32>(p.b.y));
    stats[2u * groups * nc + i] = var_b;
}
