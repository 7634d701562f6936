// Shared by nn/upsample.wgsl and nn/upsample_v4.wgsl: the four source pixels and the weights of
// output pixel m (flat over [N, OH, OW]) of the bilinear resize, PyTorch's align_corners=False:
// src = (dst + 0.5) * in / out - 0.5, clamped below at 0, the upper neighbour clamped to
// in - 1. Reads the includer's `p` (a = (n, h, w, c), b = (oh, ow, ...)).
struct Taps {
    // Source pixel indices (flat over [N, H, W]) of (y0, x0), (y0, x1), (y1, x0), (y1, x1).
    px: vec4<u32>,
    fy: f32,
    fx: f32,
}

fn bilinear_taps(m: u32) -> Taps {
    let ox = m % p.b.y;
    let t = m / p.b.y;
    let oy = t % p.b.x;
    let n = t / p.b.x;
    let sy = max((f32(oy) + 0.5) * f32(p.a.y) / f32(p.b.x) - 0.5, 0.0);
    let sx = max((f32(ox) + 0.5) * f32(p.a.z) / f32(p.b.y) - 0.5, 0.0);
    let y0 = min(u32(sy), p.a.y - 1u);
    let x0 = min(u32(sx), p.a.z - 1u);
    let y1 = min(y0 + 1u, p.a.y - 1u);
    let x1 = min(x0 + 1u, p.a.z - 1u);
    let row0 = (n * p.a.y + y0) * p.a.z;
    let row1 = (n * p.a.y + y1) * p.a.z;
    return Taps(vec4<u32>(row0 + x0, row0 + x1, row1 + x0, row1 + x1), sy - f32(y0), sx - f32(x0));
}
