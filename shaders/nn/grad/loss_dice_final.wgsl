// Dice loss, stage 2 of 3: per-image sums and losses. Image i adds its `chunks` partial
// triples part[3 (i * chunks + c) ..] (from nn/grad/loss_dice_partial.wgsl) in chunk order
// into sums[3 i ..] = (I = Σ p g, Σ p, Σ g), and writes the scaled per-image loss
//   loss[i] = scale * (1 - (2 I + s) / (Σ p + Σ g + s)).
// One image per invocation (grid_1d, 64 wide). P16: a = (n, chunks, bits(scale), bits(s)).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> part: array<f32>;
@group(0) @binding(1) var<storage, read_write> sums: array<f32>;
@group(0) @binding(2) var<storage, read_write> loss: array<f32>;
@group(0) @binding(3) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let n = p.a.x;
    let chunks = p.a.y;
    let scale = bitcast<f32>(p.a.z);
    let smoothing = bitcast<f32>(p.a.w);
    if (i >= n) {
        return;
    }
    var spg = 0.0;
    var sp = 0.0;
    var sg = 0.0;
    for (var c = 0u; c < chunks; c++) {
        let j = 3u * (i * chunks + c);
        spg += part[j];
        sp += part[j + 1u];
        sg += part[j + 2u];
    }
    sums[3u * i] = spg;
    sums[3u * i + 1u] = sp;
    sums[3u * i + 2u] = sg;
    loss[i] = scale * (1.0 - (2.0 * spg + smoothing) / (sp + sg + smoothing));
}
