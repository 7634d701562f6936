// Bilinear resize NHWC [N, H, W, C] -> [N, OH, OW, C] with PyTorch's align_corners=False
// semantics (F.interpolate(mode="bilinear", size=(OH, OW))): src = (dst + 0.5) * in / out - 0.5,
// clamped below at 0; the upper neighbour index is clamped to in - 1 (nn/upsample_taps.inc.wgsl).
// One output element per invocation (grid_1d). P16: a = (n, h, w, c), b = (oh, ow, total, 0).
#include "nn/common.wgsl"
#include "nn/upsample_taps.inc.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> y: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.b.z) {
        return;
    }
    let c = i % p.a.w;
    let t = bilinear_taps(i / p.a.w);
    let v00 = x[t.px.x * p.a.w + c];
    let v01 = x[t.px.y * p.a.w + c];
    let v10 = x[t.px.z * p.a.w + c];
    let v11 = x[t.px.w * p.a.w + c];
    let fy = t.fy;
    let fx = t.fx;
    y[i] = (1.0 - fy) * ((1.0 - fx) * v00 + fx * v01) + fy * ((1.0 - fx) * v10 + fx * v11);
}
