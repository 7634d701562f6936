// Weight gradient of any convolution (groups), first pass: one invocation per (chunk, output
// channel o, input channel ii of o's group), ii fastest, for the tap (ky, kx) = workgroup_id.z,
// summing x[.., g * cin_g + ii] * dy[.., o] over the chunk's dy rows.
// Bindings: 0 x [n, h, w, cin], 1 dy [n, oh, ow, cout], 2 partial [nchunk][Cout][KH][KW]
// [Cin/groups] (written), 3 params (tiles = cout * cin_g, wlen = cout * KH * KW * cin_g).
#include "nn/grad/conv_grad_common.wgsl"
@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> dy: array<f32>;
@group(0) @binding(2) var<storage, read_write> partial: array<f32>;
@group(0) @binding(3) var<uniform> p: GradConvParams;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = flat_id(wid, nwg, lid);
    if (i >= p.nchunk * p.tiles) {
        return;
    }
    let k = wid.z;
    let e = i % p.tiles;
    let chunk = i / p.tiles;
    let ii = e % p.cin_g;
    let o = e / p.cin_g;
    let xc = (o / p.cout_g) * p.cin_g + ii;
    let ky = k / p.kw;
    let kx = k % p.kw;
    let offy = i32(ky * p.dh) - i32(p.pt);
    let offx = i32(kx * p.dw) - i32(p.pl);
    let cols = valid_cols(offx, p.sw, p.w, p.ow);
    let rr = chunk_rows(chunk, p.rows, p.nchunk);
    let xstep = p.sw * p.cin;
    var a = 0.0;
    for (var r = rr.x; r < rr.y; r++) {
        let oy = r % p.oh;
        let n = r / p.oh;
        let iy = i32(oy * p.sh) + offy;
        if (iy < 0 || iy >= i32(p.h) || cols.x >= cols.y) {
            continue;
        }
        let ix = u32(i32(cols.x * p.sw) + offx);
        var xe = ((n * p.h + u32(iy)) * p.w + ix) * p.cin + xc;
        var de = (r * p.ow + cols.x) * p.cout + o;
        for (var ox = cols.x; ox < cols.y; ox++) {
            a = fma(x[xe], dy[de], a);
            xe += xstep;
            de += p.cout;
        }
    }
    partial[chunk * p.wlen + (o * p.kh * p.kw + k) * p.cin_g + ii] = a;
}
