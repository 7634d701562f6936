// Shared by the convolution backward kernels (shaders/nn/grad/conv_*.wgsl). Tensors are plain
// NHWC arena tensors (no channel slices): x [n, h, w, cin], dy / y [n, oh, ow, cout].
// Weight layouts are those of the forward kinds: dense (GemmStorage) [KH][KW][Cin][Cout_pad],
// depthwise [KH][KW][C], direct [Cout][KH][KW][Cin/groups].
// Parameter-gradient kernels split the rows (n, oy) of dy into `nchunk` equal chunks and write
// one partial sum per chunk: partial [nchunk][wlen]; conv_grad_reduce.wgsl then adds the
// partials in chunk order (deterministic, no atomics).
struct GradConvParams {
    n: u32, h: u32, w: u32, cin: u32,
    oh: u32, ow: u32, cout: u32, cout_pad: u32,
    kh: u32, kw: u32, sh: u32, sw: u32,
    pt: u32, pl: u32, dh: u32, dw: u32,
    groups: u32, cin_g: u32, cout_g: u32, cinp: u32,
    nchunk: u32, rows: u32, tiles: u32, nb: u32,
    nby: u32, wlen: u32, total: u32, flip: u32,
    _p1: u32, _p2: u32, _p3: u32, _p4: u32,
}

// Flat invocation index of a 64-wide grid laid out by grid_1d.
fn flat_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * 64u + lid;
}

// Rows [r0, r1) of dy (row = n * oh + oy) summed by chunk `c`.
fn chunk_rows(c: u32, rows: u32, nchunk: u32) -> vec2<u32> {
    return vec2<u32>(c * rows / nchunk, (c + 1u) * rows / nchunk);
}

// Output columns [lo, hi) whose input column ox * sw + off lies in [0, w).
fn valid_cols(off: i32, sw: u32, w: u32, ow: u32) -> vec2<u32> {
    var lo = 0u;
    if (off < 0) {
        lo = (u32(-off) + sw - 1u) / sw;
    }
    let lim = i32(w) - off;
    var hi = 0u;
    if (lim > 0) {
        hi = min(ow, (u32(lim) + sw - 1u) / sw);
    }
    return vec2<u32>(lo, max(lo, hi));
}
