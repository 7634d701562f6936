// Shared by norm_stats_final.wgsl and norm_stats_final_bn.wgsl: for (group g, channel c) = i
// (i = g * C + c) combines the chunk means and centred sums of squares of
// norm_stats_partial.wgsl in chunk order (Chan et al.'s pairwise update, no E[x^2] - E[x]^2
// cancellation) and returns (mean, biased variance over the P pixels). Reads the includer's
// `part` and `p` (a = (g, p, c, s), b = (k, ...)).
fn combine_chunks(i: u32) -> vec2<f32> {
    let nc = p.a.z;
    let c = i % nc;
    let g = i / nc;
    var count = 0.0;
    var mean = 0.0;
    var m2 = 0.0;
    for (var k = 0u; k < p.b.x; k++) {
        let j = (g * p.b.x + k) * nc + c;
        let p0 = k * p.a.w;
        let nb = f32(min(p0 + p.a.w, p.a.y) - p0);
        let total = count + nb;
        let delta = part[2u * j] - mean;
        mean += delta * (nb / total);
        m2 += part[2u * j + 1u] + delta * delta * (count * nb / total);
        count = total;
    }
    return vec2<f32>(mean, m2 / f32(p.a.y));
}
