// Weight gradient of a depthwise convolution (groups = Cin = Cout = C, C % 4 == 0), first pass:
// one invocation per (chunk, channel quad), quad fastest, for the tap (ky, kx) =
// workgroup_id.z, summing x * dy (vec4) over the chunk's dy rows; padding rows are skipped and
// the column range clipped.
// Bindings: 0 x [n, h, w, C] vec4, 1 dy [n, oh, ow, C] vec4, 2 partial [nchunk][KH][KW][C]
// vec4 (written), 3 params (tiles = C / 4, wlen = KH * KW * C).
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> dy: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> partial: array<vec4<f32>>;
@group(0) @binding(3) var<uniform> p: GradConvParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = flat_id(wid, nwg, lid);
    if (i >= p.nchunk * p.tiles) {
        return;
    }
    let k = wid.z;
    let q = i % p.tiles;
    let chunk = i / p.tiles;
    let c4 = p.tiles;
    let ky = k / p.kw;
    let kx = k % p.kw;
    let offy = i32(ky * p.dh) - i32(p.pt);
    let offx = i32(kx * p.dw) - i32(p.pl);
    let cols = valid_cols(offx, p.sw, p.w, p.ow);
    let rr = chunk_rows(chunk, p.rows, p.nchunk);
    let xstep = p.sw * c4;
    var a = vec4<f32>(0.0);
    var b = vec4<f32>(0.0);
    for (var r = rr.x; r < rr.y; r++) {
        let oy = r % p.oh;
        let n = r / p.oh;
        let iy = i32(oy * p.sh) + offy;
        if (iy < 0 || iy >= i32(p.h) || cols.x >= cols.y) {
            continue;
        }
        let ix = u32(i32(cols.x * p.sw) + offx);
        var xe = ((n * p.h + u32(iy)) * p.w + ix) * c4 + q;
        var de = (r * p.ow + cols.x) * c4 + q;
        var ox = cols.x;
        // Two independent accumulators (even / odd columns) shorten the FMA chain.
        for (; ox + 1u < cols.y; ox += 2u) {
            a = fma(x[xe], dy[de], a);
            b = fma(x[xe + xstep], dy[de + c4], b);
            xe += 2u * xstep;
            de += 2u * c4;
        }
        if (ox < cols.y) {
            a = fma(x[xe], dy[de], a);
        }
    }
    partial[chunk * (p.wlen / 4u) + k * c4 + q] = a + b;
}
