//! Convolution forward and backward in f64 (NHWC data, OIHW weights, any stride / padding /
//! dilation / groups).
use crate::ConvSpec;

/// Output size (oh, ow) of the convolution (panics when the kernel does not fit).
fn out_size(h: usize, w: usize, kh: usize, kw: usize, spec: &ConvSpec) -> (usize, usize) {
    let [pt, pb, pl, pr] = spec.pad;
    let eh = spec.dilation[0] * (kh - 1) + 1;
    let ew = spec.dilation[1] * (kw - 1) + 1;
    assert!(h + pt + pb >= eh && w + pl + pr >= ew, "conv does not fit");
    (
        (h + pt + pb - eh) / spec.stride[0] + 1,
        (w + pl + pr - ew) / spec.stride[1] + 1,
    )
}

/// Calls `f(x index, w index, y index)` for every multiply-add of the convolution.
fn for_each_tap(
    [n, h, w, cin]: [usize; 4],
    [cout, cin_g, kh, kw]: [usize; 4],
    spec: &ConvSpec,
    mut f: impl FnMut(usize, usize, usize),
) -> [usize; 4] {
    let g = spec.groups;
    assert_eq!(cin, cin_g * g, "conv input channels");
    assert_eq!(cout % g, 0, "conv output channels");
    let (oh, ow) = out_size(h, w, kh, kw, spec);
    let cout_g = cout / g;
    for ni in 0..n {
        for oy in 0..oh {
            for ox in 0..ow {
                let m = (ni * oh + oy) * ow + ox;
                for o in 0..cout {
                    let c0 = (o / cout_g) * cin_g;
                    for ky in 0..kh {
                        let iy = (oy * spec.stride[0] + ky * spec.dilation[0]) as isize
                            - spec.pad[0] as isize;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for kx in 0..kw {
                            let ix = (ox * spec.stride[1] + kx * spec.dilation[1]) as isize
                                - spec.pad[2] as isize;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            let xb = ((ni * h + iy as usize) * w + ix as usize) * cin + c0;
                            for i in 0..cin_g {
                                f(xb + i, ((o * cin_g + i) * kh + ky) * kw + kx, m * cout + o);
                            }
                        }
                    }
                }
            }
        }
    }
    [n, oh, ow, cout]
}

/// `y = conv(x, w) + bias` of NHWC `x` (`xshape`) and OIHW `w` `[cout, cin / groups, kh, kw]`;
/// returns NHWC `y` and its shape.
pub fn conv2d(
    x: &[f64],
    xshape: [usize; 4],
    w: &[f64],
    bias: Option<&[f64]>,
    wshape: [usize; 4],
    spec: &ConvSpec,
) -> (Vec<f64>, [usize; 4]) {
    let (oh, ow) = out_size(xshape[1], xshape[2], wshape[2], wshape[3], spec);
    let cout = wshape[0];
    let mut y = vec![0.0; xshape[0] * oh * ow * cout];
    if let Some(b) = bias {
        for (i, v) in y.iter_mut().enumerate() {
            *v = b[i % cout];
        }
    }
    let shape = for_each_tap(xshape, wshape, spec, |xi, wi, yi| y[yi] += x[xi] * w[wi]);
    (y, shape)
}

/// Gradients of `conv2d` for the output gradient `dy` (NHWC): `(dx` NHWC, `dw` OIHW,
/// `db [cout])`.
pub fn conv2d_backward(
    x: &[f64],
    xshape: [usize; 4],
    w: &[f64],
    wshape: [usize; 4],
    dy: &[f64],
    spec: &ConvSpec,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut dx = vec![0.0; x.len()];
    let mut dw = vec![0.0; w.len()];
    let cout = wshape[0];
    let mut db = vec![0.0; cout];
    for (i, v) in dy.iter().enumerate() {
        db[i % cout] += v;
    }
    for_each_tap(xshape, wshape, spec, |xi, wi, yi| {
        dx[xi] += dy[yi] * w[wi];
        dw[wi] += dy[yi] * x[xi];
    });
    (dx, dw, db)
}
