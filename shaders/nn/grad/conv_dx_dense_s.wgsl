// dX of a dense convolution, any Cout: dy read one channel at a time (see
// conv_dx_dense_common.wgsl for the layout and bindings).
#include "nn/grad/conv_dx_dense_common.wgsl"
@group(0) @binding(0) var<storage, read> dy: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let blk = dx_block(flat_id(wid, nwg, lid));
    let q0 = wid.z * 2u;
    let cq = p.cinp / 4u;
    var a0_0 = vec4<f32>(0.0);
    var a0_1 = vec4<f32>(0.0);
    var a1_0 = vec4<f32>(0.0);
    var a1_1 = vec4<f32>(0.0);
    var a2_0 = vec4<f32>(0.0);
    var a2_1 = vec4<f32>(0.0);
    var a3_0 = vec4<f32>(0.0);
    var a3_1 = vec4<f32>(0.0);
    for (var ky = 0u; ky < p.kh; ky++) {
        let oy = dx_out_row(blk.iy, ky);
        if (oy < 0) {
            continue;
        }
        let row = (blk.n * p.oh + u32(oy)) * p.ow;
        for (var kx = 0u; kx < p.kw; kx++) {
            let ox0 = dx_out_col(blk.ix0, kx);
            if (ox0 < -1073741823) {
                continue;
            }
            let o0 = ox0;
            let o1 = ox0 + 1;
            let o2 = ox0 + 2;
            let o3 = ox0 + 3;
            let v0 = o0 >= 0 && o0 < i32(p.ow);
            let v1 = o1 >= 0 && o1 < i32(p.ow);
            let v2 = o2 >= 0 && o2 < i32(p.ow);
            let v3 = o3 >= 0 && o3 < i32(p.ow);
            let d0 = select(0u, row + u32(o0), v0) * p.cout;
            let d1 = select(0u, row + u32(o1), v1) * p.cout;
            let d2 = select(0u, row + u32(o2), v2) * p.cout;
            let d3 = select(0u, row + u32(o3), v3) * p.cout;
            let k0 = select(0.0, 1.0, v0);
            let k1 = select(0.0, 1.0, v1);
            let k2 = select(0.0, 1.0, v2);
            let k3 = select(0.0, 1.0, v3);
            var wi = (ky * p.kw + kx) * p.cout * cq + q0;
            for (var co = 0u; co < p.cout; co++) {
                let w0 = wt_t[wi];
                let w1 = wt_t[wi + 1u];
                let s0 = vec4<f32>(dy[d0 + co] * k0);
                a0_0 = fma(s0, w0, a0_0);
                a0_1 = fma(s0, w1, a0_1);
                let s1 = vec4<f32>(dy[d1 + co] * k1);
                a1_0 = fma(s1, w0, a1_0);
                a1_1 = fma(s1, w1, a1_1);
                let s2 = vec4<f32>(dy[d2 + co] * k2);
                a2_0 = fma(s2, w0, a2_0);
                a2_1 = fma(s2, w1, a2_1);
                let s3 = vec4<f32>(dy[d3 + co] * k3);
                a3_0 = fma(s3, w0, a3_0);
                a3_1 = fma(s3, w1, a3_1);
                wi += cq;
            }
        }
    }
    dx_store(blk, blk.ix0, q0, a0_0, a0_1);
    dx_store(blk, blk.ix0 + p.sw, q0, a1_0, a1_1);
    dx_store(blk, blk.ix0 + 2u * p.sw, q0, a2_0, a2_1);
    dx_store(blk, blk.ix0 + 3u * p.sw, q0, a3_0, a3_1);
}
