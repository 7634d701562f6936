//! Training-mode normalisation: batch norm with batch statistics and running averages, instance
//! norm with saved statistics, and their backward passes.
//!
//! Both norms run through the same kernels on `x` viewed as `[G groups, P pixels, C]`: batch
//! norm is one group of all `n h w` pixels, instance norm `n` groups of `h w` pixels. Every
//! reduction is two-stage and deterministic (no atomics): per chunk of [`CHUNK`] pixels of a
//! (group, channel) one invocation reduces the chunk, then one invocation per (group, channel)
//! (statistics) or per channel (gradients) combines the chunks in chunk order. Mean and
//! variance come from per-chunk two-pass means and centred sums of squares combined with
//! Chan et al.'s pairwise update (no `E[x²] - E[x]²` cancellation).
use dpod_gpu::{Batch, GpuBuffer, GpuContext};

use crate::error::shape_err;
use crate::recorder::{p16, quad_twin, u};
use crate::{Activation, InstanceNorm, Recorder, Result, Tensor};

/// Pixels per first-stage invocation of the norm reductions.
const CHUNK: usize = 256;

/// torch.nn.BatchNorm2d for training: affine `gamma`, `beta` and running statistics on the GPU.
pub struct BatchNorm {
    pub c: usize,
    pub eps: f32,
    /// Running-average factor (torch's default 0.1): `r = (1 - m) r + m batch`.
    pub momentum: f32,
    pub(crate) gamma: GpuBuffer<f32>,
    pub(crate) beta: GpuBuffer<f32>,
    pub(crate) running_mean: GpuBuffer<f32>,
    pub(crate) running_var: GpuBuffer<f32>,
}

/// Statistics a training-mode normalisation saved for its backward pass (per channel for batch
/// norm, per image and channel for instance norm: mean and 1 / sqrt(var + eps)).
///
/// `buf` holds, for `s = g * C + c` (g = 0 for batch norm, the image for instance norm),
/// `buf[2 s] = mean`, `buf[2 s + 1] = 1 / sqrt(var + eps)`, then `buf[2 G C + s] = var` (biased).
/// It is an arena buffer of the recorder: valid for the pass that made it, like its tensors.
pub struct NormStats {
    pub(crate) buf: GpuBuffer<f32>,
    /// Groups G (1 for batch norm, n for instance norm).
    pub(crate) groups: usize,
    /// Pixels per group P.
    pub(crate) pixels: usize,
    pub(crate) c: usize,
}

impl NormStats {
    /// Reads back `(mean, 1 / sqrt(var + eps))` per channel (batch norm) or per image and
    /// channel, `[n][c]` (instance norm); waits for submitted work.
    pub fn read(&self, ctx: &GpuContext) -> Result<(Vec<f32>, Vec<f32>)> {
        let v = self.buf.read(ctx)?;
        let s = self.groups * self.c;
        let mean = (0..s).map(|i| v[2 * i]).collect();
        let rstd = (0..s).map(|i| v[2 * i + 1]).collect();
        Ok((mean, rstd))
    }
}

impl BatchNorm {
    pub fn new(
        ctx: &GpuContext,
        gamma: &[f32],
        beta: &[f32],
        running_mean: &[f32],
        running_var: &[f32],
        eps: f32,
        momentum: f32,
    ) -> Result<Self> {
        let c = gamma.len();
        if c == 0 || beta.len() != c || running_mean.len() != c || running_var.len() != c {
            return Err(shape_err(format!(
                "batch norm: gamma {}, beta {}, running mean {}, running var {} values \
                 (need one per channel, at least one channel)",
                gamma.len(),
                beta.len(),
                running_mean.len(),
                running_var.len()
            )));
        }
        Ok(Self {
            c,
            eps,
            momentum,
            gamma: GpuBuffer::from_vec(ctx, "batchnorm gamma", gamma)?,
            beta: GpuBuffer::from_vec(ctx, "batchnorm beta", beta)?,
            running_mean: GpuBuffer::from_vec(ctx, "batchnorm running mean", running_mean)?,
            running_var: GpuBuffer::from_vec(ctx, "batchnorm running var", running_var)?,
        })
    }

    /// The trainable parameters: `[gamma, beta]`.
    pub fn params(&self) -> [&GpuBuffer<f32>; 2] {
        [&self.gamma, &self.beta]
    }

    /// Reads back `[gamma, beta, running_mean, running_var]`.
    pub fn read(&self, ctx: &GpuContext) -> Result<[Vec<f32>; 4]> {
        Ok([
            self.gamma.read(ctx)?,
            self.beta.read(ctx)?,
            self.running_mean.read(ctx)?,
            self.running_var.read(ctx)?,
        ])
    }

    /// Overwrites the running statistics (checkpoint restore).
    pub fn write_running(&self, ctx: &GpuContext, mean: &[f32], var: &[f32]) -> Result<()> {
        if mean.len() != self.c || var.len() != self.c {
            return Err(shape_err(format!(
                "batch norm of {} channels: running mean {} / var {} values",
                self.c,
                mean.len(),
                var.len()
            )));
        }
        self.running_mean.write(ctx, mean)?;
        self.running_var.write(ctx, var)?;
        Ok(())
    }
}

impl InstanceNorm {
    /// The trainable parameters: `[gamma, beta]`.
    pub fn params(&self) -> [&GpuBuffer<f32>; 2] {
        [&self.gamma, &self.beta]
    }

    /// Reads back `[gamma, beta]`.
    pub fn read(&self, ctx: &GpuContext) -> Result<[Vec<f32>; 2]> {
        Ok([self.gamma.read(ctx)?, self.beta.read(ctx)?])
    }
}

/// The `[G, P, C]` view's parameters `(g, p, c, chunk)` and the chunk count K.
fn view(groups: usize, pixels: usize, c: usize) -> ([u32; 4], usize) {
    let k = pixels.div_ceil(CHUNK);
    ([u(groups), u(pixels), u(c), u(CHUNK)], k)
}

impl Recorder {
    /// Mean / rstd / var of `x` as `[groups, pixels, c]` into a new stats buffer; with
    /// `running` (a batch norm: one group), its running statistics are updated in the same
    /// final pass.
    fn norm_stats(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        groups: usize,
        pixels: usize,
        eps: f32,
        running: Option<&BatchNorm>,
    ) -> Result<NormStats> {
        let c = x.c;
        let (v, k) = view(groups, pixels, c);
        let parts = groups * k * c;
        let part = self.f32_buffer(&[2 * parts])?;
        let buf = self.f32_buffer(&[3 * groups * c])?;
        let pp = p16(&[v[0], v[1], v[2], v[3], u(k), u(parts)]);
        self.dispatch_1d(
            b,
            "nn/grad/norm_stats_partial.wgsl",
            &[x.into(), (&part).into()],
            &pp,
            parts,
        )?;
        // The batch norm's kernel also reads the momentum (b.z) and updates its running
        // statistics; the plain one ignores b.z.
        let momentum = running.map_or(0.0, |bn| bn.momentum);
        let pf = p16(&[
            v[0],
            v[1],
            v[2],
            v[3],
            u(k),
            eps.to_bits(),
            momentum.to_bits(),
        ]);
        let mut bufs = vec![(&part).into(), (&buf).into()];
        let shader = match running {
            None => "nn/grad/norm_stats_final.wgsl",
            Some(bn) => {
                debug_assert_eq!(groups, 1, "batch norm statistics have one group");
                bufs.extend([(&bn.running_mean).into(), (&bn.running_var).into()]);
                "nn/grad/norm_stats_final_bn.wgsl"
            }
        };
        self.dispatch_1d(b, shader, &bufs, &pf, groups * c)?;
        Ok(NormStats {
            buf,
            groups,
            pixels,
            c,
        })
    }

    /// `act((x - mean) * rstd * gamma + beta)` with saved stats.
    fn norm_apply(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        stats: &NormStats,
        gamma: &GpuBuffer<f32>,
        beta: &GpuBuffer<f32>,
        act: Activation,
    ) -> Result<Tensor> {
        let out = self.tensor(x.shape())?;
        let bufs = [
            x.into(),
            (&stats.buf).into(),
            gamma.into(),
            beta.into(),
            (&out).into(),
        ];
        if x.c.is_multiple_of(4) {
            // Four channels per invocation, the same arithmetic.
            let quads = x.len() / 4;
            let pa = p16(&[
                u(stats.groups),
                u(stats.pixels),
                u(x.c),
                act.code(),
                u(quads),
            ]);
            self.dispatch_1d(b, "nn/grad/norm_apply_v4.wgsl", &bufs, &pa, quads)?;
        } else {
            // instnorm_apply with "images" of P pixels x 1: stats index g * C + c.
            let pa = p16(&[
                u(stats.groups),
                u(stats.pixels),
                1,
                u(x.c),
                act.code(),
                u(x.len()),
            ]);
            self.dispatch_1d(b, "nn/instnorm_apply.wgsl", &bufs, &pa, x.len())?;
        }
        Ok(out)
    }

    /// Shared backward of both norms over the stats' `[G, P, C]` view.
    #[allow(clippy::too_many_arguments)]
    fn norm_backward(
        &mut self,
        b: &mut Batch<'_>,
        what: &str,
        x: &Tensor,
        dy: &Tensor,
        stats: &NormStats,
        gamma: &GpuBuffer<f32>,
        grad_gamma: &GpuBuffer<f32>,
        grad_beta: &GpuBuffer<f32>,
    ) -> Result<Tensor> {
        let c = x.c;
        if dy.shape() != x.shape() {
            return Err(shape_err(format!(
                "{what} backward: input {:?} and output gradient {:?} differ",
                x.shape(),
                dy.shape()
            )));
        }
        if stats.c != c || stats.groups * stats.pixels != x.pixels() {
            return Err(shape_err(format!(
                "{what} backward: statistics of {} x {} pixels x {} channels do not fit {:?}",
                stats.groups,
                stats.pixels,
                stats.c,
                x.shape()
            )));
        }
        if grad_gamma.len() != c || grad_beta.len() != c {
            return Err(shape_err(format!(
                "{what} backward of {c} channels: gradient buffers of {} and {} values",
                grad_gamma.len(),
                grad_beta.len()
            )));
        }
        let groups = stats.groups;
        let (v, k) = view(groups, stats.pixels, c);
        let parts = groups * k * c;
        let part = self.f32_buffer(&[2 * parts])?;
        let red = self.f32_buffer(&[2 * groups * c])?;
        let dx = self.tensor(x.shape())?;
        let pp = p16(&[v[0], v[1], v[2], v[3], u(k), u(parts)]);
        self.dispatch_1d(
            b,
            "nn/grad/norm_grad_partial.wgsl",
            &[x.into(), dy.into(), (&stats.buf).into(), (&part).into()],
            &pp,
            parts,
        )?;
        let pf = p16(&[v[0], v[1], v[2], v[3], u(k)]);
        self.dispatch_1d(
            b,
            "nn/grad/norm_grad_final.wgsl",
            &[
                (&part).into(),
                (&red).into(),
                grad_gamma.into(),
                grad_beta.into(),
            ],
            &pf,
            c,
        )?;
        let bufs = [
            x.into(),
            dy.into(),
            (&stats.buf).into(),
            (&red).into(),
            gamma.into(),
            (&dx).into(),
        ];
        // Four channels per invocation where they divide, the same arithmetic.
        let (shader, n) = quad_twin(
            c.is_multiple_of(4),
            "nn/grad/norm_grad_apply.wgsl",
            "nn/grad/norm_grad_apply_v4.wgsl",
            x.len(),
        );
        self.dispatch_1d(b, shader, &bufs, &p16(&[v[0], v[1], v[2], u(n)]), n)?;
        Ok(dx)
    }

    /// Batch norm in training mode: normalises with the batch's mean and biased variance over
    /// (n, h, w), updates the running statistics (unbiased variance, as torch), returns the
    /// output and the saved statistics.
    pub fn batch_norm_train(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        bn: &BatchNorm,
    ) -> Result<(Tensor, NormStats)> {
        self.batch_norm_act_train(b, x, bn, Activation::None)
    }

    /// [`Recorder::batch_norm_train`] followed by `act` in the same pass (the output is
    /// `act(bn(x))`; its backward is [`Recorder::activation_backward`] from that output, then
    /// [`Recorder::batch_norm_backward`]).
    pub fn batch_norm_act_train(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        bn: &BatchNorm,
        act: Activation,
    ) -> Result<(Tensor, NormStats)> {
        if x.c != bn.c {
            return Err(shape_err(format!(
                "batch norm of {} channels on {:?}",
                bn.c,
                x.shape()
            )));
        }
        let m = x.pixels();
        if m < 2 {
            return Err(shape_err(format!(
                "batch norm training needs more than one value per channel, got {:?}",
                x.shape()
            )));
        }
        let stats = self.norm_stats(b, x, 1, m, bn.eps, Some(bn))?;
        let out = self.norm_apply(b, x, &stats, &bn.gamma, &bn.beta, act)?;
        Ok((out, stats))
    }

    /// dL/dx of [`Recorder::batch_norm_train`]; adds dL/dgamma and dL/dbeta into the buffers.
    #[allow(clippy::too_many_arguments)]
    pub fn batch_norm_backward(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        dy: &Tensor,
        stats: &NormStats,
        bn: &BatchNorm,
        grad_gamma: &GpuBuffer<f32>,
        grad_beta: &GpuBuffer<f32>,
    ) -> Result<Tensor> {
        if x.c != bn.c || stats.groups != 1 {
            return Err(shape_err(format!(
                "batch norm backward of {} channels on {:?} with {} statistics groups",
                bn.c,
                x.shape(),
                stats.groups
            )));
        }
        self.norm_backward(
            b,
            "batch norm",
            x,
            dy,
            stats,
            &bn.gamma,
            grad_gamma,
            grad_beta,
        )
    }

    /// [`Recorder::instance_norm`] (no activation) that also returns its statistics.
    pub fn instance_norm_train(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        norm: &InstanceNorm,
    ) -> Result<(Tensor, NormStats)> {
        self.instance_norm_act_train(b, x, norm, Activation::None)
    }

    /// [`Recorder::instance_norm_train`] followed by `act` in the same pass (as
    /// [`Recorder::batch_norm_act_train`]).
    pub fn instance_norm_act_train(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        norm: &InstanceNorm,
        act: Activation,
    ) -> Result<(Tensor, NormStats)> {
        if x.c != norm.c || x.h * x.w == 0 {
            return Err(shape_err(format!(
                "instance norm of {} channels on {:?}",
                norm.c,
                x.shape()
            )));
        }
        let stats = self.norm_stats(b, x, x.n, x.h * x.w, norm.eps, None)?;
        let out = self.norm_apply(b, x, &stats, &norm.gamma, &norm.beta, act)?;
        Ok((out, stats))
    }

    /// dL/dx of [`Recorder::instance_norm_train`]; adds dL/dgamma and dL/dbeta.
    #[allow(clippy::too_many_arguments)]
    pub fn instance_norm_backward(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        dy: &Tensor,
        stats: &NormStats,
        norm: &InstanceNorm,
        grad_gamma: &GpuBuffer<f32>,
        grad_beta: &GpuBuffer<f32>,
    ) -> Result<Tensor> {
        if x.c != norm.c || stats.groups != x.n || stats.pixels != x.h * x.w {
            return Err(shape_err(format!(
                "instance norm backward of {} channels on {:?} with statistics of {} images x {} \
                 pixels",
                norm.c,
                x.shape(),
                stats.groups,
                stats.pixels
            )));
        }
        self.norm_backward(
            b,
            "instance norm",
            x,
            dy,
            stats,
            &norm.gamma,
            grad_gamma,
            grad_beta,
        )
    }
}
