//! The losses of the paper (eq. 3–4): Dice on the mask, cross-entropy on the NOCS bins, and a
//! YOLO-style detection loss, each returning its gradient w.r.t. the logits.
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

    /// YOLO-style detection loss of the head logits `[n, h, w, anchors * (5 + classes)]`. A
    /// slot is (image, cell y, cell x, anchor), index `s = ((n * h + y) * w + x) * anchors + a`;
    /// its `5 + classes` channels are contiguous: `tx, ty, tw, th, objectness, class logits`.
    /// `targets` holds 8 floats per slot, `[tx_t, ty_t, tw_t, th_t, box_w, obj_t, obj_w, cls]`
    /// (`cls` a class index as a float, `< 0` for no class term):
    /// `loss_s = scale * (box_w * (bce(tx, tx_t) + bce(ty, ty_t) + (tw - tw_t)² / 2 +
    /// (th - th_t)² / 2) + obj_w * bce(obj, obj_t) + [cls >= 0] Σ_c bce(z_c, c == cls))`
    /// with `bce(z, t) = max(z, 0) - z t + ln(1 + exp(-|z|))` (BCE with logits, gradient
    /// `sigmoid(z) - t`). Returns `dL/dlogits` (the logits' shape, the gradient of `Σ_s loss_s`)
    /// and the per-slot losses `[n * h * w * anchors]`.
    ///
    /// BCE and sigmoid are stable for any finite logits. A class index `>= classes` (GPU data,
    /// so it cannot be reported) is clamped to `classes - 1`, as
    /// [`crate::grad_reference::loss::detection`] does. A term of weight 0 (`box_w`, `obj_w`,
    /// `cls < 0`) is skipped: an ignored slot gets loss 0 and gradient exactly 0 whatever its
    /// logits. Errors when `anchors` is 0, the logits do not have `anchors * (5 + classes)`
    /// channels or `targets` does not have 8 floats per slot.
    pub fn detection_loss(
        &mut self,
        b: &mut Batch<'_>,
        logits: &Tensor,
        anchors: usize,
        classes: usize,
        targets: &GpuBuffer<f32>,
        scale: f32,
    ) -> Result<(Tensor, GpuBuffer<f32>)> {
        if anchors == 0 {
            return Err(shape_err(format!(
                "detection loss of logits {:?} without anchors",
                logits.shape()
            )));
        }
        let k = 5 + classes;
        if logits.c != anchors * k {
            return Err(shape_err(format!(
                "detection loss of logits {:?} with {anchors} anchors and {classes} classes \
                 needs {} channels",
                logits.shape(),
                anchors * k
            )));
        }
        let slots = logits.pixels() * anchors;
        if targets.len() != 8 * slots {
            return Err(shape_err(format!(
                "detection loss of logits {:?} ({slots} slots) with {} target floats, not {}",
                logits.shape(),
                targets.len(),
                8 * slots
            )));
        }
        let dlogits = self.tensor(logits.shape())?;
        let loss = self.f32_buffer(&[slots])?;
        if slots == 0 {
            return Ok((dlogits, loss));
        }
        let p = p16(&[u(slots), u(k), u(classes), scale.to_bits()]);
        self.dispatch_1d(
            b,
            "nn/grad/loss_detect.wgsl",
            &[
                logits.into(),
                targets.into(),
                (&dlogits).into(),
                (&loss).into(),
            ],
            &p,
            slots,
        )?;
        Ok((dlogits, loss))
    }
}
