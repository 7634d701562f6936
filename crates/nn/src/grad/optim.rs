//! Adam (Kingma & Ba) with L2 weight decay as torch.optim.Adam, one dispatch per parameter.
use dpod_gpu::{Batch, GpuBuffer, GpuContext};

use crate::error::shape_err;
use crate::recorder::{p16, u};
use crate::{Recorder, Result};

/// Adam's hyper-parameters (torch.optim.Adam defaults but the learning rate, which the caller's
/// schedule passes per step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
    /// L2 penalty added to the gradient (`g + wd * p`, torch.optim.Adam's `weight_decay`).
    pub weight_decay: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

/// First and second moments of one parameter.
pub struct AdamState {
    pub(crate) m: GpuBuffer<f32>,
    pub(crate) v: GpuBuffer<f32>,
}

impl AdamState {
    /// Zero moments for a parameter of `len` elements.
    pub fn zeros(ctx: &GpuContext, len: usize) -> Result<Self> {
        Ok(Self {
            m: GpuBuffer::zeros(ctx, "adam m", &[len])?,
            v: GpuBuffer::zeros(ctx, "adam v", &[len])?,
        })
    }

    /// Moments from a checkpoint (`m`, `v` of equal length).
    pub fn from_vecs(ctx: &GpuContext, m: &[f32], v: &[f32]) -> Result<Self> {
        if m.len() != v.len() {
            return Err(shape_err(format!(
                "adam moments of {} and {} elements",
                m.len(),
                v.len()
            )));
        }
        Ok(Self {
            m: GpuBuffer::from_vec(ctx, "adam m", m)?,
            v: GpuBuffer::from_vec(ctx, "adam v", v)?,
        })
    }

    /// Reads back `(m, v)`.
    pub fn read(&self, ctx: &GpuContext) -> Result<(Vec<f32>, Vec<f32>)> {
        Ok((self.m.read(ctx)?, self.v.read(ctx)?))
    }

    /// Number of elements of the parameter these moments belong to.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }
}

impl Recorder {
    /// One Adam update of `param` in place from `grad` (equal lengths) at 1-based `step` with
    /// learning rate `lr`: torch.optim.Adam's update, bias corrections computed from `step`.
    ///
    /// As torch: `g' = g + wd p`, `m = b1 m + (1 - b1) g'`, `v = b2 v + (1 - b2) g'^2`,
    /// `p -= (lr / (1 - b1^t)) m / (sqrt(v) / sqrt(1 - b2^t) + eps)`, the bias corrections in
    /// f64 on the CPU. Runs vec4 over the first `4 * (len / 4)` elements and a scalar kernel
    /// over the rest. Errors when the lengths of `param`, `grad` and `state` differ or `step`
    /// is 0.
    #[allow(clippy::too_many_arguments)]
    pub fn adam_step(
        &mut self,
        b: &mut Batch<'_>,
        param: &GpuBuffer<f32>,
        grad: &GpuBuffer<f32>,
        state: &AdamState,
        cfg: &AdamConfig,
        lr: f32,
        step: u64,
    ) -> Result<()> {
        let len = param.len();
        if grad.len() != len || state.m.len() != len || state.v.len() != len {
            return Err(shape_err(format!(
                "adam step of {:?}: param {len}, grad {}, moments {} / {} elements",
                param.label(),
                grad.len(),
                state.m.len(),
                state.v.len()
            )));
        }
        if step == 0 {
            return Err(shape_err("adam step is 1-based, got 0"));
        }
        let t = step as f64;
        let bc1 = 1.0 - (cfg.beta1 as f64).powf(t);
        let bc2 = 1.0 - (cfg.beta2 as f64).powf(t);
        let step_size = (lr as f64 / bc1) as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        let hyper = [
            cfg.beta1.to_bits(),
            cfg.beta2.to_bits(),
            cfg.eps.to_bits(),
            cfg.weight_decay.to_bits(),
        ];
        let bufs = [
            param.into(),
            grad.into(),
            (&state.m).into(),
            (&state.v).into(),
        ];
        let q = len / 4;
        if q > 0 {
            let mut v = vec![u(q), 0, step_size.to_bits(), bc2_sqrt.to_bits()];
            v.extend(hyper);
            self.dispatch_1d(b, "nn/grad/adam_v4.wgsl", &bufs, &p16(&v), q)?;
        }
        let off = 4 * q;
        if off < len {
            let mut v = vec![u(off), u(len), step_size.to_bits(), bc2_sqrt.to_bits()];
            v.extend(hyper);
            self.dispatch_1d(b, "nn/grad/adam.wgsl", &bufs, &p16(&v), len - off)?;
        }
        Ok(())
    }
}
