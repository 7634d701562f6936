// Bilinear-resize backward (align_corners=False, as nn/upsample.wgsl) over NHWC, gather form
// (no atomics): each input pixel sums wy * wx * dy over the output pixels that sample it.
// Output row oy samples input rows y0(oy) (weight 1 - fy) and y1(oy) = min(y0 + 1, in - 1)
// (weight fy), so input row iy is sampled by the rows with y0 in {iy - 1, iy}: src in
// [iy - 1, iy + 1), i.e. (2 iy - 1) out - in <= 2 in oy < (2 iy + 3) out - in. That range
// (widened by one row each side against rounding) is scanned and each candidate's indices and
// weights recomputed exactly as the forward does, so any in / out sizes are exact.
// One input element per invocation (grid_1d).
// P16: a = (n, h, w, c), b = (oh, ow, total, 0).
#include "nn/common.wgsl"
#include "nn/grad/upsample_weights.inc.wgsl"
@group(0) @binding(0) var<storage, read> dy: array<f32>;
@group(0) @binding(1) var<storage, read_write> dx: array<f32>;
@group(0) @binding(2) var<uniform> p: P16;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.b.z) {
        return;
    }
    let c = i % p.a.w;
    let m = i / p.a.w;
    let ix = m % p.a.z;
    let t = m / p.a.z;
    let iy = t % p.a.y;
    let n = t / p.a.y;
    let ry = range(iy, p.a.y, p.b.x);
    let rx = range(ix, p.a.z, p.b.y);
    var acc = 0.0;
    for (var oy = ry.x; oy < ry.y; oy++) {
        let wy = weight(oy, iy, p.a.y, p.b.x);
        if (wy == 0.0) {
            continue;
        }
        var row = 0.0;
        for (var ox = rx.x; ox < rx.y; ox++) {
            let wx = weight(ox, ix, p.a.z, p.b.y);
            row += wx * dy[((n * p.b.x + oy) * p.b.y + ox) * p.a.w + c];
        }
        acc += wy * row;
    }
    dx[i] = acc;
}
