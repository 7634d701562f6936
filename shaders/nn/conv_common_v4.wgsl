// The output side of the convolution kernels whose every store is a whole channel quad
// (Cout, the output's and the residual's channel strides and offsets all multiples of 4): the
// output and residual bound as vec4 arrays, one vector store per quad where `conv_common.wgsl`
// stores four scalars. On lavapipe a store at addresses that differ between invocations runs a
// scalar loop over the SIMD lanes, so a quad costs one trip through it instead of four.
// The same bindings 3-5 and the same arithmetic as `conv_common.wgsl`.
#include "nn/common.wgsl"
#include "nn/conv_params.wgsl"

@group(0) @binding(3) var<storage, read> res: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>;
@group(0) @binding(5) var<uniform> p: ConvParams;

// Output channels oc .. oc + 3 (oc % 4 == 0) of pixel `m`: residual, activation, store.
fn conv_store4(m: u32, oc: u32, v: vec4<f32>) {
    if (m >= p.m || oc >= p.cout) {
        return;
    }
    var r = v;
    if (p.has_res != 0u) {
        r += res[(m * p.res_cstride + p.res_coff + oc) / 4u];
    }
    y[(m * p.out_cstride + p.out_coff + oc) / 4u] = vec4<f32>(
        activate(r.x, p.act), activate(r.y, p.act), activate(r.z, p.act), activate(r.w, p.act));
}
