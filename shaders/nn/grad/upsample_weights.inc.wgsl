// Shared by elem_upsample_backward.wgsl and elem_upsample_backward_v4.wgsl: the 1-D weights of
// the bilinear forward (nn/upsample.wgsl, align_corners=False) and, per input index, the range
// of output indices that can sample it.
// Weight of input index i in output index d of the forward's 1-D interpolation in -> out.
fn weight(d: u32, i: u32, n_in: u32, n_out: u32) -> f32 {
    let s = max((f32(d) + 0.5) * f32(n_in) / f32(n_out) - 0.5, 0.0);
    let i0 = min(u32(s), n_in - 1u);
    let i1 = min(i0 + 1u, n_in - 1u);
    let f = s - f32(i0);
    return select(0.0, 1.0 - f, i0 == i) + select(0.0, f, i1 == i);
}

// Candidate output range [lo, hi) for input index i (widened by one each side).
fn range(i: u32, n_in: u32, n_out: u32) -> vec2<u32> {
    let lo_num = i32(2u * i) * i32(n_out) - i32(n_out) - i32(n_in);
    let hi_num = i32(2u * i + 3u) * i32(n_out) - i32(n_in);
    let den = i32(2u * n_in);
    // ceil(lo_num / den) - 1 and ceil(hi_num / den) + 1, clamped to [0, n_out].
    var lo = 0;
    if (lo_num > 0) {
        lo = (lo_num + den - 1) / den - 1;
    } else {
        lo = -((-lo_num) / den) - 1;
    }
    var hi = 0;
    if (hi_num > 0) {
        hi = (hi_num + den - 1) / den + 1;
    } else {
        hi = -((-hi_num) / den) + 1;
    }
    return vec2<u32>(u32(clamp(lo, 0, i32(n_out))), u32(clamp(hi, 0, i32(n_out))));
}
