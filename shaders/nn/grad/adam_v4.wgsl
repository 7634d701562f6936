// Adam step as torch.optim.Adam, vec4: the first 4 * q elements of param / grad / m / v as q
// vec4, one vec4 per invocation (grid_1d, 64 wide); nn/grad/adam.wgsl does the tail and
// defines the semantics:
//   g' = g + wd p;  m = b1 m + (1 - b1) g';  v = b2 v + (1 - b2) g'^2;
//   p -= step_size * m / (sqrt(v) / bc2_sqrt + eps).
// P16: a = (q, 0, bits(step_size), bits(bc2_sqrt)), b = bits(b1, b2, eps, wd).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read_write> param: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> grad: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> m1: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> m2: array<vec4<f32>>;
@group(0) @binding(4) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.x) {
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
