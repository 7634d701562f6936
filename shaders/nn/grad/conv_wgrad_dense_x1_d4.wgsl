// Weight gradient of a dense convolution (groups = 1), first pass (x loads scalar, dy loads vec4).
// This file holds the variant's loads; the kernel is conv_wgrad_dense_body.inc.wgsl (x4 / d4:
// vec4 loads of x / dy, needing Cin / Cout % 4 == 0; x1 / d1: four scalar loads).
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
// Channels past cin read neighbouring data; their rows are never stored.
fn load_x(e: u32) -> vec4<f32> {
    return vec4<f32>(x[e], x[e + 1u], x[e + 2u], x[e + 3u]);
}
@group(0) @binding(1) var<storage, read> dy: array<vec4<f32>>;
fn load_dy(e: u32) -> vec4<f32> {
    return dy[e / 4u];
}
#include "nn/grad/conv_wgrad_dense_body.inc.wgsl"
