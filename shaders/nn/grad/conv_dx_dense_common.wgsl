// Shared part of conv_dx_dense_{s,v4}.wgsl: dX of a dense convolution (groups = 1) as a
// transposed implicit GEMM. One invocation computes 4 input pixels x 8 input channels
// (8 vec4 accumulators). The 4 pixels lie in one row and share the column residue mod the
// stride (ix = rx + sw * (4 * jb + j)), so they have the same valid taps, and a tap reads dy
// at 4 consecutive output columns. Blocks are ordered (n, ry, iyq, rx, jb), jb fastest, with
// iy = ry + sh * iyq, so neighbouring invocations mostly share the row parity too. The
// input-channel block of 8 is workgroup_id.z (uniform weight loads).
// Bindings: 0 dy [n, oh, ow, cout] (declared by the variant), 1 wt_t [KH][KW][Cout][Cinp / 4]
// vec4 (conv_transpose_weights.wgsl), 2 dx [n, h, w, cin] (written), 3 params.
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(1) var<storage, read> wt_t: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> dx: array<f32>;
@group(0) @binding(3) var<uniform> p: GradConvParams;

struct DxBlock {
    n: u32,
    iy: u32,
    ix0: u32,
    ok: bool,
}

fn dx_block(blk: u32) -> DxBlock {
    let b = min(blk, p.total - 1u);
    let jb = b % p.nb;
    var t = b / p.nb;
    let rx = t % p.sw;
    t = t / p.sw;
    let iyq = t % p.nby;
    t = t / p.nby;
    let ry = t % p.sh;
    let n = t / p.sh;
    let iy = ry + p.sh * iyq;
    return DxBlock(n, iy, rx + p.sw * 4u * jb, blk < p.total && iy < p.h);
}

// Stores input channels [q0 * 4, q0 * 4 + 8) of pixel (n, iy, ix) when in range.
fn dx_store(blk: DxBlock, ix: u32, q0: u32, a0: vec4<f32>, a1: vec4<f32>) {
    if (!blk.ok || ix >= p.w) {
        return;
    }
    let base = ((blk.n * p.h + blk.iy) * p.w + ix) * p.cin;
    let c0 = q0 * 4u;
    for (var c = 0u; c < 4u; c++) {
        if (c0 + c < p.cin) {
            dx[base + c0 + c] = a0[c];
        }
        if (c0 + 4u + c < p.cin) {
            dx[base + c0 + 4u + c] = a1[c];
        }
    }
}

// Output row of the tap ky for input row iy, or -1 when the tap does not reach it.
fn dx_out_row(iy: u32, ky: u32) -> i32 {
    let ty = i32(iy + p.pt) - i32(ky * p.dh);
    if (ty < 0 || ty % i32(p.sh) != 0) {
        return -1;
    }
    let oy = ty / i32(p.sh);
    return select(-1, oy, oy < i32(p.oh));
}

// First output column of the tap kx for input column ix0, or a huge negative value (-2^30)
// when the tap does not reach the residue class of ix0.
fn dx_out_col(ix0: u32, kx: u32) -> i32 {
    let tx = i32(ix0 + p.pl) - i32(kx * p.dw);
    let s = i32(p.sw);
    if (((tx % s) + s) % s != 0) {
        return -1073741824;
    }
    return tx / s;
}
