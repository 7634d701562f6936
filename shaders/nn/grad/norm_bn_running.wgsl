// Batch-norm running statistics update in place, as torch: r_mean = (1 - m) r_mean + m mean,
// r_var = (1 - m) r_var + m var * P / (P - 1) (unbiased), from the stats of
// norm_stats_final.wgsl with one group (mean at stats[2 c], biased var at stats[2 C + c]).
// One channel per invocation (grid_1d). P16: a = (c, p, momentum bits, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> stats: array<f32>;
@group(0) @binding(1) var<storage, read_write> run_mean: array<f32>;
@group(0) @binding(2) var<storage, read_write> run_var: array<f32>;
@group(0) @binding(3) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = gid.x + gid.y * nwg.x * 64u;
    if (c >= p.a.x) {
        return;
    }
    let m = bitcast<f32>(p.a.z);
    let n = f32(p.a.y);
    let unbiased = stats[2u * p.a.x + c] * (n / (n - 1.0));
    run_mean[c] = (1.0 - m) * run_mean[c] + m * stats[2u * c];
    run_var[c] = (1.0 - m) * run_var[c] + m * unbiased;
}
