//! The losses of the paper (eq. 3–4): Dice on the mask, cross-entropy on the NOCS bins, each
//! returning its gradient w.r.t. the logits.
use dpod_gpu::{Batch, GpuBuffer};

use crate::error::shape_err;
use crate::recorder::{p16, u};
use crate::{Recorder, Result, Tensor};

/// Pixels one invocation of the first Dice stage sums (`shaders/nn/grad/loss_dice_partial.wgsl`).
const DICE_CHUNK: usize = 128;

impl Recorder {
    /// Per-pixel softmax cross-entropy over the channels of `logits` `[n, h, w, k]` with target
    /// class `target[p]` and weight `weight[p]` (`n * h * w` each; weight 0 ignores a pixel, e.g.
    /// background; the caller normalises, e.g. 1 / foreground count):
    /// `loss_p = weight_p * -log softmax(z_p)[target_p]`. Returns `dL/dlogits =
    /// weight_p * (softmax(z_p) - onehot(target_p))` and the per-pixel losses `[n * h * w]`.
    ///
    /// The log-sum-exp is max-shifted (stable for any finite logits). A target index `>= k`
    /// (GPU data, so it cannot be reported) is clamped to `k - 1`, as
    /// [`crate::grad_reference::loss::cross_entropy`] does. Pixels of weight 0 get loss 0 and
    /// gradient exactly 0. Errors when `k` is 0 or `target` / `weight` do not have one element
    /// per pixel.
    pub fn softmax_cross_entropy(
        &mut self,
        b: &mut Batch<'_>,
        logits: &Tensor,
        target: &GpuBuffer<u32>,
        weight: &GpuBuffer<f32>,
    ) -> Result<(Tensor, GpuBuffer<f32>)> {
        let m = logits.pixels();
        if logits.c == 0 {
            return Err(shape_err(format!(
                "cross-entropy of logits {:?} without channels",
                logits.shape()
            )));
        }
        if target.len() != m || weight.len() != m {
            return Err(shape_err(format!(
                "cross-entropy of logits {:?} ({m} pixels) with {} targets and {} weights",
                logits.shape(),
                target.len(),
                weight.len()
            )));
        }
        let dlogits = self.tensor(logits.shape())?;
        let loss = self.f32_buffer(&[m])?;
        let shader = if logits.c.is_multiple_of(4) {
            "nn/grad/loss_ce_v4.wgsl"
        } else {
            "nn/grad/loss_ce.wgsl"
        };
        let p = p16(&[u(m), u(logits.c)]);
        self.dispatch_1d(
            b,
            shader,
            &[
                logits.into(),
                target.into(),
                weight.into(),
                (&dlogits).into(),
                (&loss).into(),
            ],
            &p,
            m,
        )?;
        Ok((dlogits, loss))
    }

    /// Dice loss of a 2-logit mask `[n, h, w, 2]` (p = softmax(z)[1]) against `target` in
    /// [0, 1] (`n * h * w`), per image `1 - (2 Σ p g + s) / (Σ p + Σ g + s)`, averaged over
    /// the images and multiplied by `scale` (the paper's α). Returns `dL/dlogits` and the
    /// per-image losses `[n]` (scaled, before averaging: their sum / n is the loss).
    ///
    /// The per-image sums are a deterministic two-stage reduction (fixed-order chunk sums, then
    /// a fixed-order sum of the chunks per image; no atomics). Errors when the logits do not have
    /// 2 channels or `target` does not have one element per pixel. `smooth` should be > 0 (an
    /// empty prediction and target then give loss 0 instead of 0 / 0).
    pub fn dice_loss(
        &mut self,
        b: &mut Batch<'_>,
        logits: &Tensor,
        target: &GpuBuffer<f32>,
        scale: f32,
        smooth: f32,
    ) -> Result<(Tensor, GpuBuffer<f32>)> {
        if logits.c != 2 {
            return Err(shape_err(format!(
                "dice loss needs 2-logit masks, got {:?}",
                logits.shape()
            )));
        }
        let (n, hw) = (logits.n, logits.h * logits.w);
        if target.len() != n * hw {
            return Err(shape_err(format!(
                "dice loss of logits {:?} with {} targets",
                logits.shape(),
                target.len()
            )));
        }
        let dlogits = self.tensor(logits.shape())?;
        let loss = self.f32_buffer(&[n])?;
        if n == 0 {
            return Ok((dlogits, loss));
        }
        let chunks = hw.div_ceil(DICE_CHUNK);
        let part = self.f32_buffer(&[n * chunks * 3])?;
        let sums = self.f32_buffer(&[n * 3])?;
        let p1 = p16(&[u(n), u(hw), u(DICE_CHUNK), u(chunks)]);
        self.dispatch_1d(
            b,
            "nn/grad/loss_dice_partial.wgsl",
            &[logits.into(), target.into(), (&part).into()],
            &p1,
            n * chunks,
        )?;
        let p2 = p16(&[u(n), u(chunks), scale.to_bits(), smooth.to_bits()]);
        self.dispatch_1d(
            b,
            "nn/grad/loss_dice_final.wgsl",
            &[(&part).into(), (&sums).into(), (&loss).into()],
            &p2,
            n,
        )?;
        let coef = (scale as f64 / n as f64) as f32;
        let p3 = p16(&[u(n), u(hw), coef.to_bits(), smooth.to_bits()]);
        self.dispatch_1d(
            b,
            "nn/grad/loss_dice_grad.wgsl",
            &[
                logits.into(),
                target.into(),
                (&sums).into(),
                (&dlogits).into(),
            ],
            &p3,
            n * hw,
        )?;
        Ok((dlogits, loss))
    }
}
