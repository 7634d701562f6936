// The parameter block of the convolution kernels of dpod-nn (`ConvParams` in src/recorder.rs).
// Output: y = act(conv(x) + bias + residual), act 0 = none, 1 = ReLU, 2 = ReLU6.
struct ConvParams {
    n: u32, h: u32, w: u32, cin: u32,
    oh: u32, ow: u32, cout: u32, cout_pad: u32,
    kh: u32, kw: u32, sh: u32, sw: u32,
    ph: u32, pw: u32, dh: u32, dw: u32,
    groups: u32, cin_g: u32, cout_g: u32, act: u32,
    in_cstride: u32, in_coff: u32, out_cstride: u32, out_coff: u32,
    res_cstride: u32, res_coff: u32, has_res: u32, m: u32,
    blk: u32, _p1: u32, _p2: u32, _p3: u32,
}
