// Adam step as torch.optim.Adam (L2 weight decay added to the gradient), scalar: elements
// [off, len) of param / grad / m / v, one element per invocation (grid_1d, 64 wide; the tail
// after nn/grad/adam_v4.wgsl, or everything when len < 4):
//   g' = g + wd p;  m = b1 m + (1 - b1) g';  v = b2 v + (1 - b2) g'^2;
//   p -= step_size * m / (sqrt(v) / bc2_sqrt + eps),
// step_size = lr / (1 - b1^t) and bc2_sqrt = sqrt(1 - b2^t) computed on the CPU in f64.
// P16: a = (off, len, bits(step_size), bits(bc2_sqrt)), b = bits(b1, b2, eps, wd).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read_write> param: array<f32>;
@group(0) @binding(1) var<storage, read> grad: array<f32>;
@group(0) @binding(2) var<storage, read_write> m1: array<f32>;
@group(0) @binding(3) var<storage, read_write> m2: array<f32>;
@group(0) @binding(4) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = p.a.x + gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.y) {
        return;
    }
    let step_size = bitcast<f32>(p.a.z);
    let bc2_sqrt = bitcast<f32>(p.a.w);
    let b1 = bitcast<f32>(p.b.x);
    let b2 = bitcast<f32>(p.b.y);
    let eps = bitcast<f32>(p.b.z);
    let wd = bitcast<f32>(p.b.w);
    let w = param[i];
    let gr = grad[i] + wd * w;
    let m = b1 * m1[i] + (1.0 - b1) * gr;
    let v = b2 * m2[i] + (1.0 - b2) * gr * gr;
    m1[i] = m;
    m2[i] = v;
    param[i] = w - step_size * m / (sqrt(v) / bc2_sqrt + eps);
}
