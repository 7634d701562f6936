// Dice loss, stage 1 of 3: per-chunk partial sums of a 2-logit mask against a soft target.
// Logits z [n, hw, 2] (NHWC, p = softmax(z)[1] = 1 / (1 + exp(z0 - z1))), target g [n, hw].
// Invocation j = img * chunks + c sums pixels [c * chunk, min((c + 1) * chunk, hw)) of image
// img in pixel order into part[3 j ..] = (Σ p g, Σ p, Σ g). Fixed order, no atomics:
// deterministic. One chunk per invocation (grid_1d, 64 wide).
// P16: a = (n, hw, chunk, chunks).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> z: array<vec2<f32>>;
@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read_write> part: array<f32>;
@group(0) @binding(3) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = gid.x + gid.y * nwg.x * 64u;
    let n = p.a.x;
    let hw = p.a.y;
    let chunk = p.a.z;
    let chunks = p.a.w;
    if (j >= n * chunks) {
        return;
    }
    let img = j / chunks;
    let c = j % chunks;
    let start = c * chunk;
    let end = min(start + chunk, hw);
    var spg = 0.0;
    var sp = 0.0;
    var sg = 0.0;
    for (var q = start; q < end; q++) {
        let idx = img * hw + q;
        let l = z[idx];
        let prob = 1.0 / (1.0 + exp(l.x - l.y));
        let t = g[idx];
        spg += prob * t;
        sp += prob;
        sg += t;
    }
    part[3u * j] = spg;
    part[3u * j + 1u] = sp;
    part[3u * j + 2u] = sg;
}
