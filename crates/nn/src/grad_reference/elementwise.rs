//! f64 references of the elementwise and resampling ops of training (NHWC): activations,
//! channel concatenation / slicing, max pooling and bilinear resizing, forward and backward.
//! Backward functions take the forward's inputs (or, for activations, its output) and the
//! output gradient, and return the input gradient.
use crate::Activation;

/// `act(x)` elementwise.
pub fn activation(x: &[f64], act: Activation) -> Vec<f64> {
    x.iter().map(|&v| act.apply(v)).collect()
}

/// `dx = dy * act'(y)` from the activation's output `y` (ReLU: y > 0, ReLU6: 0 < y < 6).
pub fn activation_backward(y: &[f64], dy: &[f64], act: Activation) -> Vec<f64> {
    assert_eq!(y.len(), dy.len());
    y.iter()
        .zip(dy)
        .map(|(&v, &d)| {
            let pass = match act {
                Activation::None => true,
                Activation::Relu => v > 0.0,
                Activation::Relu6 => v > 0.0 && v < 6.0,
            };
            if pass {
                d
            } else {
                0.0
            }
        })
        .collect()
}

/// Channel concatenation of `parts`, each `(data, channels)` over the same `pixels`.
pub fn concat_channels(parts: &[(&[f64], usize)], pixels: usize) -> Vec<f64> {
    let c: usize = parts.iter().map(|p| p.1).sum();
    let mut out = vec![0.0; pixels * c];
    let mut off = 0;
    for &(data, pc) in parts {
        assert_eq!(data.len(), pixels * pc);
        for m in 0..pixels {
            out[m * c + off..m * c + off + pc].copy_from_slice(&data[m * pc..(m + 1) * pc]);
        }
        off += pc;
    }
    out
}

/// Channels `[c_offset, c_offset + cs)` of `x` (`pixels` x `c`): the backward of
/// [`concat_channels`] for one part.
pub fn slice_channels(x: &[f64], pixels: usize, c: usize, c_offset: usize, cs: usize) -> Vec<f64> {
    assert!(c_offset + cs <= c && x.len() == pixels * c);
    (0..pixels)
        .flat_map(|m| x[m * c + c_offset..m * c + c_offset + cs].iter().copied())
        .collect()
}

fn pool_size(h: usize, w: usize, k: usize, s: usize, p: usize) -> (usize, usize) {
    ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1)
}

/// Index into `x` of the pick of each output element of a max pool: the first maximum in
/// row-major window order (padding never wins).
fn pool_picks(x: &[f64], [n, h, w, c]: [usize; 4], k: usize, s: usize, p: usize) -> Vec<usize> {
    let (oh, ow) = pool_size(h, w, k, s, p);
    let mut picks = vec![0; n * oh * ow * c];
    for ni in 0..n {
        for oy in 0..oh {
            for ox in 0..ow {
                for ci in 0..c {
                    let mut best: Option<(f64, usize)> = None;
                    for ky in 0..k {
                        let iy = (oy * s + ky) as isize - p as isize;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for kx in 0..k {
                            let ix = (ox * s + kx) as isize - p as isize;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            let at = ((ni * h + iy as usize) * w + ix as usize) * c + ci;
                            if best.is_none_or(|(b, _)| x[at] > b) {
                                best = Some((x[at], at));
                            }
                        }
                    }
                    picks[((ni * oh + oy) * ow + ox) * c + ci] =
                        best.expect("pad <= kernel / 2 leaves a real element").1;
                }
            }
        }
    }
    picks
}

/// Max pooling (square kernel `k`, stride `s`, padding `p` <= k / 2 counting as -inf, floor
/// output size); returns the output and its shape.
pub fn max_pool(
    x: &[f64],
    shape: [usize; 4],
    k: usize,
    s: usize,
    p: usize,
) -> (Vec<f64>, [usize; 4]) {
    let (oh, ow) = pool_size(shape[1], shape[2], k, s, p);
    let y = pool_picks(x, shape, k, s, p)
        .into_iter()
        .map(|i| x[i])
        .collect();
    (y, [shape[0], oh, ow, shape[3]])
}

/// dL/dx of [`max_pool`]: each window's gradient goes to its first maximum.
pub fn max_pool_backward(
    x: &[f64],
    shape: [usize; 4],
    dy: &[f64],
    k: usize,
    s: usize,
    p: usize,
) -> Vec<f64> {
    let picks = pool_picks(x, shape, k, s, p);
    assert_eq!(picks.len(), dy.len());
    let mut dx = vec![0.0; x.len()];
    for (&i, &d) in picks.iter().zip(dy) {
        dx[i] += d;
    }
    dx
}

/// 1-D sampling of align_corners=False: for output index `d` of `n_out`, the two input
/// indices of `n_in` and their weights.
fn taps(d: usize, n_in: usize, n_out: usize) -> [(usize, f64); 2] {
    let s = ((d as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).max(0.0);
    let a = (s.floor() as usize).min(n_in - 1);
    let b = (a + 1).min(n_in - 1);
    let f = s - a as f64;
    [(a, 1.0 - f), (b, f)]
}

/// Bilinear resize to `(oh, ow)` as `F.interpolate(mode="bilinear", align_corners=False)`.
pub fn upsample_bilinear(x: &[f64], [n, h, w, c]: [usize; 4], oh: usize, ow: usize) -> Vec<f64> {
    let mut out = vec![0.0; n * oh * ow * c];
    for ni in 0..n {
        for oy in 0..oh {
            for (iy, wy) in taps(oy, h, oh) {
                for ox in 0..ow {
                    for (ix, wx) in taps(ox, w, ow) {
                        let o = ((ni * oh + oy) * ow + ox) * c;
                        let i = ((ni * h + iy) * w + ix) * c;
                        for ci in 0..c {
                            out[o + ci] += wy * wx * x[i + ci];
                        }
                    }
                }
            }
        }
    }
    out
}

/// dL/dx of [`upsample_bilinear`] from an input of `(h, w)`; `dy` is `[n, oh, ow, c]`
/// (scatter form: every output pixel adds its weights times dy into its four taps).
pub fn upsample_bilinear_backward(
    dy: &[f64],
    [n, oh, ow, c]: [usize; 4],
    h: usize,
    w: usize,
) -> Vec<f64> {
    let mut dx = vec![0.0; n * h * w * c];
    for ni in 0..n {
        for oy in 0..oh {
            for (iy, wy) in taps(oy, h, oh) {
                for ox in 0..ow {
                    for (ix, wx) in taps(ox, w, ow) {
                        let o = ((ni * oh + oy) * ow + ox) * c;
                        let i = ((ni * h + iy) * w + ix) * c;
                        for ci in 0..c {
                            dx[i + ci] += wy * wx * dy[o + ci];
                        }
                    }
                }
            }
        }
    }
    dx
}
