//! The detector network on the `dpod-nn` kernels: [`TrainableDetector`] (batch norm in
//! training mode, on a [`Tape`], one submission per step) and [`Detector`] (batch norm folded
//! into the convolutions, ReLU fused, one submission per batch of images).
use std::sync::Arc;

use dpod_gpu::{GpuBuffer, GpuContext};
use dpod_nn::{
    fold_batch_norm, Activation, AdamConfig, BatchNorm, BatchNormId, Conv2d, ConvId, ConvSpec,
    Params, Recorder, Tape, Tensor, Var,
};

use crate::config::{DetectorConfig, ANCHORS_PER_SCALE};
use crate::weights::{idx, layers, LayerDesc};
use crate::{DetectError, DetectorWeights};

const NORM_EPS: f32 = 1e-5;
const BN_MOMENTUM: f32 = 0.1;

pub use dpod_nn::AdamMoments;

struct Unit {
    desc: LayerDesc,
    conv: ConvId,
    bn: Option<BatchNormId>,
}

/// A detector with trainable parameters on the GPU.
pub struct TrainableDetector {
    config: DetectorConfig,
    ctx: Arc<GpuContext>,
    rec: Recorder,
    params: Params,
    units: Vec<Unit>,
}

fn check_input(cfg: &DetectorConfig, input: &[f32], n: usize) -> Result<(), DetectError> {
    let (w, h) = (cfg.input_width, cfg.input_height);
    if n == 0 || input.len() != n * 3 * h * w {
        return Err(DetectError::Input(format!(
            "{} floats are not {n} images of 3 × {h} × {w}",
            input.len()
        )));
    }
    Ok(())
}

impl TrainableDetector {
    pub fn new(ctx: Arc<GpuContext>, weights: &DetectorWeights) -> Result<Self, DetectError> {
        let config = weights.config.clone();
        config.validate()?;
        let mut params = Params::default();
        let mut units = Vec::new();
        for d in layers(&config) {
            let w = weights.get(&d.weight_name())?;
            let bias = if d.norm {
                None
            } else {
                Some(weights.get(&format!("{}.bias", d.name))?)
            };
            let spec = ConvSpec::new(d.stride, d.kernel / 2, 1, 1);
            let conv = Conv2d::trainable(&ctx, w, bias, d.weight_shape(), spec)?;
            let name = d.weight_name();
            let conv = params.add_conv(&ctx, name.trim_end_matches(".weight"), conv, !d.norm)?;
            let bn = if d.norm {
                let g = |s: &str| weights.get(&format!("{}.bn.{s}", d.name));
                let bn = BatchNorm::new(
                    &ctx,
                    g("weight")?,
                    g("bias")?,
                    g("running_mean")?,
                    g("running_var")?,
                    NORM_EPS,
                    BN_MOMENTUM,
                )?;
                Some(params.add_batch_norm(&ctx, &format!("{}.bn", d.name), bn)?)
            } else {
                None
            };
            units.push(Unit { desc: d, conv, bn });
        }
        let rec = Recorder::new(ctx.clone())?;
        Ok(Self {
            config,
            ctx,
            rec,
            params,
            units,
        })
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    pub fn trainable_count(&self) -> usize {
        self.params.trainable_count()
    }

    fn run(
        &mut self,
        t: &mut Tape,
        b: &mut dpod_gpu::Batch<'_>,
        i: usize,
        x: Var,
    ) -> Result<Var, DetectError> {
        let u = &self.units[i];
        let rec = &mut self.rec;
        let y = t.conv(rec, b, &self.params, u.conv, x)?;
        Ok(match u.bn {
            Some(bn) => t.batch_norm_act(rec, b, &self.params, bn, y, Activation::Relu)?,
            None => y,
        })
    }

    /// Head logits `[stride 16, stride 32]` of a forward pass on the tape.
    fn forward(
        &mut self,
        t: &mut Tape,
        b: &mut dpod_gpu::Batch<'_>,
        x: Var,
    ) -> Result<[Var; 2], DetectError> {
        let mut y = x;
        let mut stage3 = x;
        for i in 0..=idx::CONTEXT {
            y = self.run(t, b, i, y)?;
            if i == idx::STAGE3 {
                stage3 = y;
            }
        }
        let head32 = self.run(t, b, idx::HEAD32, y)?;
        let r = self.run(t, b, idx::REDUCE, y)?;
        let (h, w) = (t.get(stage3).h, t.get(stage3).w);
        let up = t.upsample(&mut self.rec, b, r, h, w)?;
        let cat = t.concat(&mut self.rec, b, &[up, stage3])?;
        let f = self.run(t, b, idx::FUSE, cat)?;
        let head16 = self.run(t, b, idx::HEAD16, f)?;
        Ok([head16, head32])
    }

    /// One training step on `n` images (NCHW `[n, 3, input_height, input_width]`): forward,
    /// the detection loss of both heads (`targets[s]`: 8 floats per slot of head `s`, see
    /// [`crate::build_targets`]) averaged over the images, backward and one Adam update with
    /// learning rate `lr` at 1-based `step`. Returns the loss.
    pub fn train_step(
        &mut self,
        input_nchw: &[f32],
        n: usize,
        targets: &[Vec<f32>; 2],
        adam: &AdamConfig,
        lr: f32,
        step: u64,
    ) -> Result<f64, DetectError> {
        check_input(&self.config, input_nchw, n)?;
        let (h, w) = (self.config.input_height, self.config.input_width);
        let classes = self.config.classes();
        for (s, t) in targets.iter().enumerate() {
            let (gh, gw) = self.config.grid(s);
            if t.len() != 8 * n * gh * gw * ANCHORS_PER_SCALE {
                return Err(DetectError::Input(format!(
                    "{} target floats for head {s} of {n} images ({gh} × {gw} cells)",
                    t.len()
                )));
            }
        }
        let ctx = self.ctx.clone();
        let x = Tensor::from_nchw(&ctx, "detector train input", input_nchw, [n, 3, h, w])?;
        let tb: Vec<GpuBuffer<f32>> = targets
            .iter()
            .map(|t| GpuBuffer::from_vec(&ctx, "detection targets", t))
            .collect::<Result<_, _>>()?;
        let mut b = ctx.batch("detector train step");
        self.rec.begin();
        let mut tape = Tape::new();
        let xin = tape.input(x);
        let heads = self.forward(&mut tape, &mut b, xin)?;
        let scale = 1.0 / n as f32;
        let mut seeds = Vec::new();
        let mut losses = Vec::new();
        for (s, &hv) in heads.iter().enumerate() {
            let (g, l) = self.rec.detection_loss(
                &mut b,
                tape.get(hv),
                ANCHORS_PER_SCALE,
                classes,
                &tb[s],
                scale,
            )?;
            seeds.push((hv, g));
            losses.push(l);
        }
        self.params.zero_grads(&mut b);
        tape.backward(&mut self.rec, &mut b, &self.params, seeds)?;
        self.params
            .adam_step(&mut self.rec, &mut b, adam, lr, step)?;
        b.submit();
        let mut total = 0.0;
        for l in &losses {
            total += l.read(&ctx)?.iter().map(|&v| v as f64).sum::<f64>();
        }
        Ok(total)
    }

    /// The current parameters and running statistics (waits for the GPU).
    pub fn export(&self) -> Result<DetectorWeights, DetectError> {
        let mut w = DetectorWeights::init(&self.config, 0)?;
        let ctx = &*self.ctx;
        let mut set = |name: String, data: Vec<f32>| -> Result<(), DetectError> {
            let slot = w
                .tensors
                .get_mut(&name)
                .ok_or_else(|| DetectError::Config(format!("no tensor {name:?}")))?;
            if slot.1.len() != data.len() {
                return Err(DetectError::Config(format!(
                    "{name}: {} values, the layout needs {}",
                    data.len(),
                    slot.1.len()
                )));
            }
            slot.1 = data;
            Ok(())
        };
        for u in &self.units {
            let (wt, bias) = self.params.convs[u.conv.0].conv.read_params(ctx)?;
            set(u.desc.weight_name(), wt)?;
            match u.bn {
                None => set(format!("{}.bias", u.desc.name), bias)?,
                Some(id) => {
                    let [g, be, m, v] = self.params.batch_norms[id.0].bn.read(ctx)?;
                    let p = format!("{}.bn", u.desc.name);
                    set(format!("{p}.weight"), g)?;
                    set(format!("{p}.bias"), be)?;
                    set(format!("{p}.running_mean"), m)?;
                    set(format!("{p}.running_var"), v)?;
                }
            }
        }
        Ok(w)
    }

    /// Adam moments of every parameter (checkpoints).
    pub fn optimizer_state(&self) -> Result<AdamMoments, DetectError> {
        Ok(self.params.optimizer_state(&self.ctx)?)
    }

    /// Restores moments saved by [`TrainableDetector::optimizer_state`].
    pub fn set_optimizer_state(&mut self, state: &AdamMoments) -> Result<(), DetectError> {
        Ok(self.params.set_optimizer_state(&self.ctx, state)?)
    }
}

/// The detector for inference: batch norm folded, ReLU fused.
pub struct Detector {
    config: DetectorConfig,
    ctx: Arc<GpuContext>,
    rec: Recorder,
    convs: Vec<(Conv2d, Activation)>,
}

impl Detector {
    pub fn new(ctx: Arc<GpuContext>, weights: &DetectorWeights) -> Result<Self, DetectError> {
        let config = weights.config.clone();
        config.validate()?;
        let mut convs = Vec::new();
        for d in layers(&config) {
            let w = weights.get(&d.weight_name())?;
            let (w, b, act) = if d.norm {
                let g = |s: &str| weights.get(&format!("{}.bn.{s}", d.name));
                let (w, b) = fold_batch_norm(
                    w,
                    None,
                    g("weight")?,
                    g("bias")?,
                    g("running_mean")?,
                    g("running_var")?,
                    NORM_EPS,
                );
                (w, b, Activation::Relu)
            } else {
                let b = weights.get(&format!("{}.bias", d.name))?.to_vec();
                (w.to_vec(), b, Activation::None)
            };
            let conv = Conv2d::new(
                &ctx,
                &w,
                Some(&b),
                d.weight_shape(),
                d.stride,
                d.kernel / 2,
                1,
                1,
            )?;
            convs.push((conv, act));
        }
        let rec = Recorder::new(ctx.clone())?;
        Ok(Self {
            config,
            ctx,
            rec,
            convs,
        })
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Head logits of `n` preprocessed images (NCHW `[n, 3, input_height, input_width]`):
    /// `[stride 16, stride 32]`, each NHWC `[n, h, w, head_channels]`.
    pub fn forward(&mut self, input_nchw: &[f32], n: usize) -> Result<[Vec<f32>; 2], DetectError> {
        check_input(&self.config, input_nchw, n)?;
        let (h, w) = (self.config.input_height, self.config.input_width);
        let ctx = self.ctx.clone();
        let x = Tensor::from_nchw(&ctx, "detector input", input_nchw, [n, 3, h, w])?;
        let mut b = ctx.batch("detector forward");
        self.rec.begin();
        let rec = &mut self.rec;
        let c = &self.convs;
        let run = |rec: &mut Recorder, b: &mut dpod_gpu::Batch<'_>, i: usize, x: &Tensor| {
            rec.conv2d(b, x, &c[i].0, c[i].1, None)
        };
        let mut y = run(rec, &mut b, 0, &x)?;
        let mut stage3 = None;
        for i in 1..=idx::CONTEXT {
            let next = run(rec, &mut b, i, &y)?;
            if i - 1 == idx::STAGE3 {
                stage3 = Some(y);
            } else {
                rec.release(y);
            }
            y = next;
        }
        let stage3 = stage3.expect("stage 3 precedes the context conv");
        let head32 = run(rec, &mut b, idx::HEAD32, &y)?;
        let r = run(rec, &mut b, idx::REDUCE, &y)?;
        let up = rec.upsample_bilinear(&mut b, &r, stage3.h, stage3.w)?;
        let cat = rec.concat(&mut b, &[&up, &stage3])?;
        let f = run(rec, &mut b, idx::FUSE, &cat)?;
        let head16 = run(rec, &mut b, idx::HEAD16, &f)?;
        b.submit();
        Ok([head16.read_nhwc(&ctx)?, head32.read_nhwc(&ctx)?])
    }
}
