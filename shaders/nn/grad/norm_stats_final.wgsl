// Training-norm statistics, stage 2: for each (group g, channel c) combines the chunk means and
// centred sums of squares of norm_stats_partial.wgsl (norm_stats_combine.inc.wgsl) into the
// biased variance over the P pixels, and writes stats[2 s] = mean, stats[2 s + 1] =
// 1 / sqrt(var + eps) and stats[2 G C + s] = var, s = g * C + c. One (g, c) per invocation
// (grid_1d). P16: a = (g, p, c, s), b = (k, eps bits, ignored, 0).
#include "nn/common.wgsl"
#include "nn/grad/norm_stats_combine.inc.wgsl"
@group(0) @binding(0) var<storage, read> part: array<f32>;
@group(0) @binding(1) var<storage, read_write> stats: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let gc = p.a.x * p.a.z;
    if (i >= gc) {
        return;
    }
    let mv = combine_chunks(i);
    stats[2u * i] = mv.x;
    stats[2u * i + 1u] = inverseSqrt(mv.y + bitcast<f32>(p.b.y));
    stats[2u * gc + i] = mv.y;
}
