// elem_act_backward.wgsl four elements at a time (total % 4 == 0): dx = dy * act'(y) from the
// activation's output y (act 0 = identity, 1 = ReLU: y > 0, 2 = ReLU6: 0 < y < 6).
// One element quad per invocation (grid_1d). P16: a = (quads, act, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> y: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> dy: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> dx: array<vec4<f32>>;
@group(0) @binding(3) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.x) {
        return;
    }
    let v = y[i];
    var pass_through = vec4<bool>(true);
    if (p.a.y == 1u) {
        pass_through = v > vec4<f32>(0.0);
    } else if (p.a.y == 2u) {
        pass_through = (v > vec4<f32>(0.0)) & (v < vec4<f32>(6.0));
    }
    dx[i] = select(vec4<f32>(0.0), dy[i], pass_through);
}
