//! f64 references of the losses ([`crate::Recorder::softmax_cross_entropy`],
//! [`crate::Recorder::dice_loss`], [`crate::Recorder::detection_loss`]): forward and gradient w.r.t. the logits, NHWC with the
//! channels of a pixel contiguous.

/// Per-pixel softmax cross-entropy of `logits` (`m * k`, pixel-major) with target classes
/// `target` and weights `weight` (`m` each): returns `(loss, dlogits)` with
/// `loss_p = weight_p * (logsumexp(z_p) - z_p[t_p])` (max-shifted) and
/// `dlogits_p = weight_p * (softmax(z_p) - onehot(t_p))`, the gradient of `Σ_p loss_p`.
/// A target `>= k` is clamped to `k - 1` (as the kernel); weight-0 pixels give exact zeros.
pub fn cross_entropy(
    logits: &[f64],
    k: usize,
    target: &[u32],
    weight: &[f64],
) -> (Vec<f64>, Vec<f64>) {
    assert!(k > 0, "cross_entropy: k = 0");
    let m = target.len();
    assert_eq!(logits.len(), m * k, "cross_entropy: logits length");
    assert_eq!(weight.len(), m, "cross_entropy: weight length");
    let mut loss = vec![0.0; m];
    let mut grad = vec![0.0; m * k];
    for p in 0..m {
        let w = weight[p];
        if w == 0.0 {
            continue;
        }
        let z = &logits[p * k..(p + 1) * k];
        let t = (target[p] as usize).min(k - 1);
        let mx = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let s: f64 = z.iter().map(|v| (v - mx).exp()).sum();
        loss[p] = w * (s.ln() - (z[t] - mx));
        for c in 0..k {
            let sm = (z[c] - mx).exp() / s;
            grad[p * k + c] = w * (sm - if c == t { 1.0 } else { 0.0 });
        }
    }
    (loss, grad)
}

/// Per-image Dice losses of 2-logit masks `logits` (`n * hw * 2`, p = softmax(z)[1]) against
/// `target` (`n * hw`): `scale * (1 - (2 Σ p g + s) / (Σ p + Σ g + s))` for each image.
/// The total loss is their sum / n.
pub fn dice_forward(logits: &[f64], n: usize, target: &[f64], scale: f64, smooth: f64) -> Vec<f64> {
    let hw = dice_dims(logits, n, target);
    (0..n)
        .map(|i| {
            let (inter, sp, sg) = dice_sums(logits, target, i, hw);
            scale * (1.0 - (2.0 * inter + smooth) / (sp + sg + smooth))
        })
        .collect()
}

/// Gradient of the total Dice loss (`Σ_i dice_forward[i] / n`) w.r.t. `logits`
/// (`n * hw * 2`).
pub fn dice_backward(
    logits: &[f64],
    n: usize,
    target: &[f64],
    scale: f64,
    smooth: f64,
) -> Vec<f64> {
    let hw = dice_dims(logits, n, target);
    let mut grad = vec![0.0; logits.len()];
    for i in 0..n {
        let (inter, sp, sg) = dice_sums(logits, target, i, hw);
        let den = sp + sg + smooth;
        for q in i * hw..(i + 1) * hw {
            let p = prob1(logits, q);
            let dldp = -(2.0 * target[q] * den - (2.0 * inter + smooth)) / (den * den);
            let d1 = scale / n as f64 * dldp * p * (1.0 - p);
            grad[2 * q] = -d1;
            grad[2 * q + 1] = d1;
        }
    }
    grad
}

fn dice_dims(logits: &[f64], n: usize, target: &[f64]) -> usize {
    assert_eq!(logits.len(), 2 * target.len(), "dice: logits length");
    if n == 0 {
        assert!(target.is_empty(), "dice: targets without images");
        return 0;
    }
    assert!(target.len().is_multiple_of(n), "dice: pixels per image");
    target.len() / n
}

/// softmax(z)[1] of pixel q of 2-logit masks.
fn prob1(logits: &[f64], q: usize) -> f64 {
    1.0 / (1.0 + (logits[2 * q] - logits[2 * q + 1]).exp())
}

/// (Σ p g, Σ p, Σ g) of image i.
fn dice_sums(logits: &[f64], target: &[f64], i: usize, hw: usize) -> (f64, f64, f64) {
    let mut s = (0.0, 0.0, 0.0);
    for (q, &g) in target.iter().enumerate().skip(i * hw).take(hw) {
        let p = prob1(logits, q);
        s.0 += p * g;
        s.1 += p;
        s.2 += g;
    }
    s
}

/// YOLO-style detection loss of `logits` (`slots * (5 + classes)`, slot-major, a slot's channels
/// `tx, ty, tw, th, objectness, class logits`; `slots` a multiple of `anchors`) against `targets`
/// (`8 * slots`: `tx_t, ty_t, tw_t, th_t, box_w, obj_t, obj_w, cls`): returns `(loss, dlogits)`
/// with `loss_s = scale * (box_w * (bce(tx, tx_t) + bce(ty, ty_t) + (tw - tw_t)² / 2 +
/// (th - th_t)² / 2) + obj_w * bce(obj, obj_t) + [cls >= 0] Σ_c bce(z_c, c == cls))`,
/// `bce(z, t) = max(z, 0) - z t + ln(1 + exp(-|z|))`, and `dlogits` the gradient of
/// `Σ_s loss_s`. A class `>= classes` is clamped to `classes - 1` (as the kernel); terms of
/// weight 0 (`box_w`, `obj_w`, `cls < 0`) are skipped, giving exact zeros.
pub fn detection(
    logits: &[f64],
    anchors: usize,
    classes: usize,
    targets: &[f64],
    scale: f64,
) -> (Vec<f64>, Vec<f64>) {
    assert!(anchors > 0, "detection: anchors = 0");
    let k = 5 + classes;
    assert!(
        logits.len().is_multiple_of(anchors * k),
        "detection: logits length"
    );
    let slots = logits.len() / k;
    assert_eq!(targets.len(), 8 * slots, "detection: targets length");
    let mut loss = vec![0.0; slots];
    let mut grad = vec![0.0; logits.len()];
    for s in 0..slots {
        let z = &logits[s * k..(s + 1) * k];
        let t = &targets[s * 8..(s + 1) * 8];
        let g = &mut grad[s * k..(s + 1) * k];
        let (box_w, obj_w, cls) = (t[4], t[6], t[7]);
        let mut l = 0.0;
        if box_w != 0.0 {
            let (dw, dh) = (z[2] - t[2], z[3] - t[3]);
            l += box_w * (bce(z[0], t[0]) + bce(z[1], t[1]) + 0.5 * (dw * dw + dh * dh));
            g[0] = scale * box_w * (sigmoid(z[0]) - t[0]);
            g[1] = scale * box_w * (sigmoid(z[1]) - t[1]);
            g[2] = scale * box_w * dw;
            g[3] = scale * box_w * dh;
        }
        if obj_w != 0.0 {
            l += obj_w * bce(z[4], t[5]);
            g[4] = scale * obj_w * (sigmoid(z[4]) - t[5]);
        }
        if cls >= 0.0 && classes > 0 {
            let target = (cls as usize).min(classes - 1);
            for c in 0..classes {
                let tc = if c == target { 1.0 } else { 0.0 };
                l += bce(z[5 + c], tc);
                g[5 + c] = scale * (sigmoid(z[5 + c]) - tc);
            }
        }
        loss[s] = scale * l;
    }
    (loss, grad)
}

/// Binary cross-entropy with logits, `max(z, 0) - z t + ln(1 + exp(-|z|))`.
fn bce(z: f64, t: f64) -> f64 {
    z.max(0.0) - z * t + (-z.abs()).exp().ln_1p()
}

/// `1 / (1 + exp(-z))` without overflow.
fn sigmoid(z: f64) -> f64 {
    let e = (-z.abs()).exp();
    if z >= 0.0 {
        1.0 / (1.0 + e)
    } else {
        e / (1.0 + e)
    }
}
