// The shared part of conv_wgrad_dense_{x1,x4}_{d1,d4}.wgsl, which define load_x / load_dy
// (scalar or vec4 loads) and include it.
// One invocation computes a 4 (input channels) x 8 (output channels) tile of one tap
// (ky, kx) = workgroup_id.z over the dy rows of one chunk: per output pixel one x quad and
// two dy quads feed 8 vec4 FMAs. Invocations are (chunk, ci quad, co octet), octet fastest,
// so a workgroup shares the tap and mostly the chunk (uniform loop bounds). Rows whose input
// row is padding are skipped and the column range is clipped, so the inner loop has no masks.
// Bindings: 0 x [n, h, w, cin], 1 dy [n, oh, ow, cout], 2 partial [nchunk][KH][KW][Cin]
// [Cout_pad] vec4 (written; padding channels o >= cout get 0), 3 params (tiles =
// ceil(cin / 4) * cout_pad / 8, wlen = KH * KW * Cin * Cout_pad).
@group(0) @binding(2) var<storage, read_write> partial: array<vec4<f32>>;
@group(0) @binding(3) var<uniform> p: GradConvParams;

fn store_row(base: u32, ci: u32, a0: vec4<f32>, a1: vec4<f32>, m0: vec4<bool>,
             m1: vec4<bool>) {
    if (ci < p.cin) {
        let e = (base + ci * p.cout_pad) / 4u;
        partial[e] = select(vec4<f32>(0.0), a0, m0);
        partial[e + 1u] = select(vec4<f32>(0.0), a1, m1);
    }
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = flat_id(wid, nwg, lid);
    if (i >= p.nchunk * p.tiles) {
        return;
    }
    let k = wid.z;
    let nco = p.cout_pad / 8u;
    let tile = i % p.tiles;
    let chunk = i / p.tiles;
    let ci0 = (tile / nco) * 4u;
    let co0 = (tile % nco) * 8u;
    let ky = k / p.kw;
    let kx = k % p.kw;
    let offy = i32(ky * p.dh) - i32(p.pt);
    let offx = i32(kx * p.dw) - i32(p.pl);
    let cols = valid_cols(offx, p.sw, p.w, p.ow);
    let rr = chunk_rows(chunk, p.rows, p.nchunk);
    let xstep = p.sw * p.cin;
    var a0_0 = vec4<f32>(0.0);
    var a0_1 = vec4<f32>(0.0);
    var a1_0 = vec4<f32>(0.0);
    var a1_1 = vec4<f32>(0.0);
    var a2_0 = vec4<f32>(0.0);
    var a2_1 = vec4<f32>(0.0);
    var a3_0 = vec4<f32>(0.0);
    var a3_1 = vec4<f32>(0.0);
    for (var r = rr.x; r < rr.y; r++) {
        let oy = r % p.oh;
        let n = r / p.oh;
        let iy = i32(oy * p.sh) + offy;
        if (iy < 0 || iy >= i32(p.h) || cols.x >= cols.y) {
            continue;
        }
        let ix = u32(i32(cols.x * p.sw) + offx);
        var xe = ((n * p.h + u32(iy)) * p.w + ix) * p.cin + ci0;
        var de = (r * p.ow + cols.x) * p.cout + co0;
        for (var ox = cols.x; ox < cols.y; ox++) {
            let xv = load_x(xe);
            let d0 = load_dy(de);
            let d1 = load_dy(de + 4u);
            let s0 = vec4<f32>(xv.x);
            a0_0 = fma(s0, d0, a0_0);
            a0_1 = fma(s0, d1, a0_1);
            let s1 = vec4<f32>(xv.y);
            a1_0 = fma(s1, d0, a1_0);
            a1_1 = fma(s1, d1, a1_1);
            let s2 = vec4<f32>(xv.z);
            a2_0 = fma(s2, d0, a2_0);
            a2_1 = fma(s2, d1, a2_1);
            let s3 = vec4<f32>(xv.w);
            a3_0 = fma(s3, d0, a3_0);
            a3_1 = fma(s3, d1, a3_1);
            xe += xstep;
            de += p.cout;
        }
    }
    let lane = vec4<u32>(0u, 1u, 2u, 3u);
    let m0 = (vec4<u32>(co0) + lane) < vec4<u32>(p.cout);
    let m1 = (vec4<u32>(co0 + 4u) + lane) < vec4<u32>(p.cout);
    let base = chunk * p.wlen + k * p.cin * p.cout_pad + co0;
    store_row(base, ci0, a0_0, a0_1, m0, m1);
    store_row(base, ci0 + 1u, a1_0, a1_1, m0, m1);
    store_row(base, ci0 + 2u, a2_0, a2_1, m0, m1);
    store_row(base, ci0 + 3u, a3_0, a3_1, m0, m1);
}
