// Max-pool backward over NHWC, gather form (no atomics): each input element sums dy over the
// windows whose pick is that element. A window's pick is its first maximum in row-major window
// order (strictly greater replaces), the element whose value nn/maxpool.wgsl returns; padding
// never wins. One input element per invocation (grid_1d, channel fastest).
// P16: a = (n, h, w, c), b = (oh, ow, k, s), c = (pad, total, 0, 0).
#include "nn/common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> dy: array<f32>;
@group(0) @binding(2) var<storage, read_write> dx: array<f32>;
@group(0) @binding(3) var<uniform> p: P16;

// Flat pixel index (n * h + iy) * w + ix of the pick of output window (oy, ox) of image n.
fn pick(n: u32, oy: u32, ox: u32, c: u32) -> u32 {
    let k = p.b.z;
    let y0 = i32(oy * p.b.w) - i32(p.c.x);
    let x0 = i32(ox * p.b.w) - i32(p.c.x);
    var best = 0.0;
    var at = 0xffffffffu;
    for (var ky = 0u; ky < k; ky++) {
        let iy = y0 + i32(ky);
        if (iy < 0 || iy >= i32(p.a.y)) {
            continue;
        }
        for (var kx = 0u; kx < k; kx++) {
            let ix = x0 + i32(kx);
            if (ix < 0 || ix >= i32(p.a.z)) {
                continue;
            }
            let q = (n * p.a.y + u32(iy)) * p.a.z + u32(ix);
            let v = x[q * p.a.w + c];
            if (at == 0xffffffffu || v > best) {
                best = v;
                at = q;
            }
        }
    }
    return at;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= p.c.y) {
        return;
    }
    let c = i % p.a.w;
    let q = i / p.a.w;
    let ix = q % p.a.z;
    let t = q / p.a.z;
    let iy = t % p.a.y;
    let n = t / p.a.y;
    let k = p.b.z;
    let s = p.b.w;
    // Windows oy with oy * s - pad <= iy <= oy * s - pad + k - 1, within [0, oh).
    let ty = iy + p.c.x;
    let tx = ix + p.c.x;
    let oy_lo = select(0u, (ty - k + 1u + s - 1u) / s, ty + 1u > k);
    let ox_lo = select(0u, (tx - k + 1u + s - 1u) / s, tx + 1u > k);
    let oy_hi = min(ty / s + 1u, p.b.x);
    let ox_hi = min(tx / s + 1u, p.b.y);
    var acc = 0.0;
    for (var oy = oy_lo; oy < oy_hi; oy++) {
        for (var ox = ox_lo; ox < ox_hi; ox++) {
            if (pick(n, oy, ox, c) == q) {
                acc += dy[((n * p.b.x + oy) * p.b.y + ox) * p.a.w + c];
            }
        }
    }
    dx[i] = acc;
}
