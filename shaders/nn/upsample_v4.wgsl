// nn/upsample.wgsl four channels at a time, for C % 4 == 0 (the same arithmetic per channel):
// bilinear resize NHWC [N, H, W, C] -> [N, OH, OW, C], align_corners=False.
// One output pixel's channel quad per invocation (grid_1d).
// P16: a = (n, h, w, c), b = (oh, ow, quads, 0).
#include "nn/common.wgsl"
#include "nn/upsample_taps.inc.wgsl"
@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> y: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.b.z) {
        return;
    }
    let cq = p.a.w / 4u;
    let q = i % cq;
    let t = bilinear_taps(i / cq);
    let v00 = x[t.px.x * cq + q];
    let v01 = x[t.px.y * cq + q];
    let v10 = x[t.px.z * cq + q];
    let v11 = x[t.px.w * cq + q];
    let fy = t.fy;
    let fx = t.fx;
    y[i] = (1.0 - fy) * ((1.0 - fx) * v00 + fx * v01) + fy * ((1.0 - fx) * v10 + fx * v11);
}
