// Shared by the convolution kernels of dpod-nn. Tensors are NHWC (channels fastest); a tensor
// may be a channel slice [c_off, c_off + C) of a larger tensor with `c_stride` channels per pixel.
#include "nn/common.wgsl"
#include "nn/conv_params.wgsl"

// Adds the residual, applies the activation and stores output channel `oc` of pixel `m`.
// Bindings 3-5 of every convolution kernel (0-2: input, weights, bias).
@group(0) @binding(3) var<storage, read> res: array<f32>;
@group(0) @binding(4) var<storage, read_write> y: array<f32>;
@group(0) @binding(5) var<uniform> p: ConvParams;

fn conv_store(m: u32, oc: u32, v: f32) {
    if (m >= p.m || oc >= p.cout) {
        return;
    }
    var r = v;
    if (p.has_res != 0u) {
        r += res[m * p.res_cstride + p.res_coff + oc];
    }
    y[m * p.out_cstride + p.out_coff + oc] = activate(r, p.act);
}

fn conv_store4(m: u32, oc: u32, v: vec4<f32>) {
    conv_store(m, oc, v.x);
    conv_store(m, oc + 1u, v.y);
    conv_store(m, oc + 2u, v.z);
    conv_store(m, oc + 3u, v.w);
}
