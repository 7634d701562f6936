// Activation backward from the activation's output y: dx = dy * act'(y) elementwise
// (act 0 = identity, 1 = ReLU: y > 0, 2 = ReLU6: 0 < y < 6). One element per invocation
// (grid_1d). P16: a = (total, act, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> y: array<f32>;
@group(0) @binding(1) var<storage, read> dy: array<f32>;
@group(0) @binding(2) var<storage, read_write> dx: array<f32>;
@group(0) @binding(3) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.a.x) {
        return;
    }
    let v = y[i];
    var pass_through = true;
    if (p.a.y == 1u) {
        pass_through = v > 0.0;
    } else if (p.a.y == 2u) {
        pass_through = v > 0.0 && v < 6.0;
    }
    dx[i] = select(0.0, dy[i], pass_through);
}
