// Batch-norm statistics, stage 2, with the running statistics' update in the same pass (one
// dispatch instead of norm_stats_final.wgsl then norm_bn_running.wgsl, the same arithmetic):
// per channel c the mean and biased variance of norm_stats_combine.inc.wgsl over the P pixels
// (one group), stats[2 c] = mean, stats[2 c + 1] = 1 / sqrt(var + eps), stats[2 C + c] = var,
// and, as torch, r_mean = (1 - m) r_mean + m mean, r_var = (1 - m) r_var + m var P / (P - 1).
// One channel per invocation (grid_1d). P16: a = (1, p, c, s), b = (k, eps bits, momentum
// bits, 0).
#include "nn/common.wgsl"
#include "nn/grad/norm_stats_combine.inc.wgsl"
@group(0) @binding(0) var<storage, read> part: array<f32>;
@group(0) @binding(1) var<storage, read_write> stats: array<f32>;
@group(0) @binding(2) var<storage, read_write> run_mean: array<f32>;
@group(0) @binding(3) var<storage, read_write> run_var: array<f32>;
@group(0) @binding(4) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = gid.x + gid.y * nwg.x * 64u;
    let nc = p.a.z;
    if (c >= nc) {
        return;
    }
    let mv = combine_chunks(c);
    stats[2u * c] = mv.x;
    stats[2u * c + 1u] = inverseSqrt(mv.y + bitcast<f32>(p.b.y));
    stats[2u * nc + c] = mv.y;
    let m = bitcast<f32>(p.b.z);
    let n = f32(p.a.y);
    let unbiased = mv.y * (n / (n - 1.0));
    run_mean[c] = (1.0 - m) * run_mean[c] + m * mv.x;
    run_var[c] = (1.0 - m) * run_var[c] + m * unbiased;
}
