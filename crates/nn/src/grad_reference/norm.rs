//! f64 references of training-mode normalisation (NHWC): batch norm with batch statistics and
//! the running-statistics update, instance norm, and their backward passes.
//!
//! Both are the same computation on `x` viewed as `[groups, pixels, c]`: batch norm one group of
//! all `n h w` pixels, instance norm one group of `h w` pixels per image.

/// Output and statistics of a training-mode normalisation. `mean` / `var` (biased) / `rstd`
/// (`1 / sqrt(var + eps)`) are per channel for batch norm, `[n][c]` for instance norm.
#[derive(Clone, Debug)]
pub struct NormForward {
    pub y: Vec<f64>,
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub rstd: Vec<f64>,
}

/// Input and parameter gradients of a normalisation.
#[derive(Clone, Debug)]
pub struct NormBackward {
    pub dx: Vec<f64>,
    pub dgamma: Vec<f64>,
    pub dbeta: Vec<f64>,
}

fn forward(
    x: &[f64],
    groups: usize,
    pixels: usize,
    c: usize,
    gamma: &[f64],
    beta: &[f64],
    eps: f64,
) -> NormForward {
    assert_eq!(x.len(), groups * pixels * c);
    assert!(gamma.len() == c && beta.len() == c);
    let mut out = NormForward {
        y: vec![0.0; x.len()],
        mean: vec![0.0; groups * c],
        var: vec![0.0; groups * c],
        rstd: vec![0.0; groups * c],
    };
    for g in 0..groups {
        for ci in 0..c {
            let at = |p: usize| (g * pixels + p) * c + ci;
            let mean = (0..pixels).map(|p| x[at(p)]).sum::<f64>() / pixels as f64;
            let var = (0..pixels).map(|p| (x[at(p)] - mean).powi(2)).sum::<f64>() / pixels as f64;
            let rstd = 1.0 / (var + eps).sqrt();
            for p in 0..pixels {
                out.y[at(p)] = (x[at(p)] - mean) * rstd * gamma[ci] + beta[ci];
            }
            let s = g * c + ci;
            out.mean[s] = mean;
            out.var[s] = var;
            out.rstd[s] = rstd;
        }
    }
    out
}

fn backward(
    x: &[f64],
    groups: usize,
    pixels: usize,
    c: usize,
    dy: &[f64],
    gamma: &[f64],
    eps: f64,
) -> NormBackward {
    assert_eq!(dy.len(), x.len());
    let f = forward(x, groups, pixels, c, gamma, &vec![0.0; c], eps);
    let mut out = NormBackward {
        dx: vec![0.0; x.len()],
        dgamma: vec![0.0; c],
        dbeta: vec![0.0; c],
    };
    let np = pixels as f64;
    for g in 0..groups {
        for (ci, &gm) in gamma.iter().enumerate() {
            let s = g * c + ci;
            let at = |p: usize| (g * pixels + p) * c + ci;
            let xhat = |p: usize| (x[at(p)] - f.mean[s]) * f.rstd[s];
            let s1: f64 = (0..pixels).map(|p| dy[at(p)]).sum();
            let s2: f64 = (0..pixels).map(|p| dy[at(p)] * xhat(p)).sum();
            for p in 0..pixels {
                out.dx[at(p)] = gm * f.rstd[s] / np * (np * dy[at(p)] - s1 - xhat(p) * s2);
            }
            out.dgamma[ci] += s2;
            out.dbeta[ci] += s1;
        }
    }
    out
}

/// Batch norm in training mode on `x` `[n, h, w, c]`: normalised with the batch mean and biased
/// variance over (n, h, w), then `gamma`, `beta` per channel.
pub fn batch_norm_train(
    x: &[f64],
    [n, h, w, c]: [usize; 4],
    gamma: &[f64],
    beta: &[f64],
    eps: f64,
) -> NormForward {
    forward(x, 1, n * h * w, c, gamma, beta, eps)
}

/// The running statistics after one training step, as torch.nn.BatchNorm2d:
/// `mean_r = (1 - m) mean_r + m mean`, `var_r = (1 - m) var_r + m var * N / (N - 1)` with the
/// batch's statistics `f` over `count` = n h w values per channel.
pub fn batch_norm_running_update(
    running_mean: &[f64],
    running_var: &[f64],
    f: &NormForward,
    count: usize,
    momentum: f64,
) -> (Vec<f64>, Vec<f64>) {
    let unbias = count as f64 / (count as f64 - 1.0);
    let mean = running_mean
        .iter()
        .zip(&f.mean)
        .map(|(r, m)| (1.0 - momentum) * r + momentum * m)
        .collect();
    let var = running_var
        .iter()
        .zip(&f.var)
        .map(|(r, v)| (1.0 - momentum) * r + momentum * v * unbias)
        .collect();
    (mean, var)
}

/// dL/dx, dL/dgamma, dL/dbeta of [`batch_norm_train`] from `dy`.
pub fn batch_norm_backward(
    x: &[f64],
    [n, h, w, c]: [usize; 4],
    dy: &[f64],
    gamma: &[f64],
    eps: f64,
) -> NormBackward {
    backward(x, 1, n * h * w, c, dy, gamma, eps)
}

/// Instance norm (torch.nn.InstanceNorm2d, biased variance over h, w per image and channel)
/// with per-channel `gamma`, `beta`.
pub fn instance_norm_train(
    x: &[f64],
    [n, h, w, c]: [usize; 4],
    gamma: &[f64],
    beta: &[f64],
    eps: f64,
) -> NormForward {
    forward(x, n, h * w, c, gamma, beta, eps)
}

/// dL/dx, dL/dgamma, dL/dbeta (summed over images) of [`instance_norm_train`] from `dy`.
pub fn instance_norm_backward(
    x: &[f64],
    [n, h, w, c]: [usize; 4],
    dy: &[f64],
    gamma: &[f64],
    eps: f64,
) -> NormBackward {
    backward(x, n, h * w, c, dy, gamma, eps)
}
