// Training-norm backward, stage 2: for each channel c sums the chunk sums of
// norm_grad_partial.wgsl in chunk order, per group into red[2 s] = sum dy and
// red[2 s + 1] = sum dy * xhat (s = g * C + c), and over all groups (in group order) into the
// parameter gradients: dgamma[c] += sum dy * xhat, dbeta[c] += sum dy.
// One channel per invocation (grid_1d). P16: a = (g, p, c, s), b = (k, 0, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> part: array<f32>;
@group(0) @binding(1) var<storage, read_write> red: array<f32>;
@group(0) @binding(2) var<storage, read_write> dgamma: array<f32>;
@group(0) @binding(3) var<storage, read_write> dbeta: array<f32>;
@group(0) @binding(4) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let c = gid.x + gid.y * nwg.x * 64u;
    let nc = p.a.z;
    if (c >= nc) {
        return;
    }
    var t1 = 0.0;
    var t2 = 0.0;
    for (var g = 0u; g < p.a.x; g++) {
        var s1 = 0.0;
        var s2 = 0.0;
        for (var k = 0u; k < p.b.x; k++) {
            let j = (g * p.b.x + k) * nc + c;
            s1 += part[2u * j];
            s2 += part[2u * j + 1u];
        }
        let s = g * nc + c;
        red[2u * s] = s1;
        red[2u * s + 1u] = s2;
        t1 += s1;
        t2 += s2;
    }
    dgamma[c] = dgamma[c] + t2;
    dbeta[c] = dbeta[c] + t1;
}
