//! The detector network on the `dpod-nn` kernels: [`TrainableDetector`] (batch norm in
//! training mode, on a [`Tape`], one submission per step) and [`Detector`] (batch norm folded
//! into the convolutions, ReLU fused, one submission per batch of images).
use std::sync::Arc;

use dpod_gpu::{GpuBuffer, GpuContext};
use dpod_nn::{
    fold_batch_norm, Activation, AdamConfig, BatchNorm, BatchNormId, Conv2d, ConvId, ConvSpec,
    Params, Recorder, Tape, Tensor, Var,
};

use dpod_cenet::layout::ConvDesc;

use crate::config::{DetectorConfig, ANCHORS_PER_SCALE};
use crate::weights::{
    backbone_convs, layers, mobilenet_backbone, neck_idx, LayerDesc, MOBILENET_STRIDE16,
};
use crate::{DetectError, DetectorWeights};

const NORM_EPS: f32 = 1e-5;
const BN_MOMENTUM: f32 = 0.1;

pub use dpod_nn::AdamMoments;

/// One convolution with its batch norm (absent for the heads), named as in the weights file.
struct Unit {
    weight: String,
    /// The head's bias tensor (convolutions without a norm).
    bias: Option<String>,
    /// Prefix of the batch norm's tensors.
    norm: Option<String>,
    conv: ConvId,
    bn: Option<BatchNormId>,
}

/// Positions in `units` of the MobileNetV2 backbone: the stem and, per block, (expand,
/// depthwise, project, residual).
struct MobileUnits {
    stem: usize,
    blocks: Vec<(Option<usize>, usize, usize, bool)>,
}

/// A detector with trainable parameters on the GPU.
pub struct TrainableDetector {
    config: DetectorConfig,
    ctx: Arc<GpuContext>,
    rec: Recorder,
    params: Params,
    /// Every convolution: the MobileNetV2 backbone's (if any), then [`layers`] in order.
    units: Vec<Unit>,
    mobile: Option<MobileUnits>,
    /// Position in `units` of `layers(config)[0]`.
    first_layer: usize,
    /// The frozen leading MobileNetV2 blocks, run outside the tape (see
    /// [`TrainableDetector::freeze`]).
    prefix: Option<FrozenPrefix>,
}

/// The stem and the first `blocks` MobileNetV2 blocks with batch norm folded: `convs[i]` is
/// `units[i]`'s convolution and activation.
struct FrozenPrefix {
    convs: Vec<(Conv2d, Activation)>,
    blocks: usize,
}

/// The activation after each MobileNetV2 convolution (ReLU6, none after a projection).
fn mobile_acts(m: &MobileUnits, n: usize) -> Vec<Activation> {
    let mut acts = vec![Activation::Relu6; n];
    for &(_, _, pr, _) in &m.blocks {
        if pr < n {
            acts[pr] = Activation::None;
        }
    }
    acts
}

/// A convolution of `weights` with its batch norm folded in (inference form).
fn folded_conv(
    ctx: &GpuContext,
    weights: &DetectorWeights,
    site: &ConvSite,
    act: Activation,
) -> Result<(Conv2d, Activation), DetectError> {
    let w = weights.get(&site.weight)?;
    let (w, b, act) = match &site.norm {
        Some(p) => {
            let g = |s: &str| weights.get(&format!("{p}.{s}"));
            let (w, b) = fold_batch_norm(
                w,
                None,
                g("weight")?,
                g("bias")?,
                g("running_mean")?,
                g("running_var")?,
                NORM_EPS,
            );
            (w, b, act)
        }
        None => {
            let name = site.bias.as_deref().unwrap_or_default();
            (w.to_vec(), weights.get(name)?.to_vec(), Activation::None)
        }
    };
    let conv = Conv2d::new(
        ctx,
        &w,
        Some(&b),
        site.shape,
        site.stride,
        site.shape[2] / 2,
        1,
        site.groups,
    )?;
    Ok((conv, act))
}

/// One MobileNetV2 block `(expand, depthwise, project, residual)` of folded convolutions
/// (`convs` indexed as the units) on `y`; the block's intermediates are released, `y` is not.
fn folded_block(
    rec: &mut Recorder,
    b: &mut dpod_gpu::Batch<'_>,
    convs: &[(Conv2d, Activation)],
    &(e, dw, pr, res): &(Option<usize>, usize, usize, bool),
    y: &Tensor,
) -> Result<Tensor, DetectError> {
    let expanded = e
        .map(|e| rec.conv2d(b, y, &convs[e].0, convs[e].1, None))
        .transpose()?;
    let h = rec.conv2d(
        b,
        expanded.as_ref().unwrap_or(y),
        &convs[dw].0,
        convs[dw].1,
        None,
    )?;
    let out = rec.conv2d(b, &h, &convs[pr].0, convs[pr].1, res.then_some(y))?;
    rec.release(h);
    if let Some(e) = expanded {
        rec.release(e);
    }
    Ok(out)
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

/// A convolution of the network: tensor names, OIHW shape, stride and groups (padding k / 2).
struct ConvSite {
    weight: String,
    bias: Option<String>,
    norm: Option<String>,
    shape: [usize; 4],
    stride: usize,
    groups: usize,
}

impl ConvSite {
    fn layer(d: &LayerDesc) -> Self {
        Self {
            weight: d.weight_name(),
            bias: (!d.norm).then(|| format!("{}.bias", d.name)),
            norm: d.norm.then(|| format!("{}.bn", d.name)),
            shape: d.weight_shape(),
            stride: d.stride,
            groups: 1,
        }
    }

    fn backbone(d: &ConvDesc) -> Self {
        Self {
            weight: d.weight.clone(),
            bias: None,
            norm: d.norm.clone(),
            shape: d.weight_shape(),
            stride: d.stride,
            groups: d.groups,
        }
    }
}

/// Positions of the MobileNetV2 backbone's convolutions in [`backbone_convs`] order.
fn mobile_positions() -> MobileUnits {
    let (_, blocks) = mobilenet_backbone();
    let mut next = 1;
    let mut take = || {
        next += 1;
        next - 1
    };
    MobileUnits {
        stem: 0,
        blocks: blocks
            .iter()
            .map(|b| {
                let e = b.expand.as_ref().map(|_| take());
                (e, take(), take(), b.residual)
            })
            .collect(),
    }
}

impl TrainableDetector {
    pub fn new(ctx: Arc<GpuContext>, weights: &DetectorWeights) -> Result<Self, DetectError> {
        let config = weights.config.clone();
        config.validate()?;
        let mut params = Params::default();
        let mut units = Vec::new();
        let mut add = |site: ConvSite| -> Result<(), DetectError> {
            let w = weights.get(&site.weight)?;
            let bias = site.bias.as_deref().map(|n| weights.get(n)).transpose()?;
            let spec = ConvSpec::new(site.stride, site.shape[2] / 2, 1, site.groups);
            let conv = Conv2d::trainable(&ctx, w, bias, site.shape, spec)?;
            let name = site.weight.trim_end_matches(".weight");
            let conv = params.add_conv(&ctx, name, conv, bias.is_some())?;
            let bn = match &site.norm {
                Some(p) => {
                    let g = |s: &str| weights.get(&format!("{p}.{s}"));
                    let bn = BatchNorm::new(
                        &ctx,
                        g("weight")?,
                        g("bias")?,
                        g("running_mean")?,
                        g("running_var")?,
                        NORM_EPS,
                        BN_MOMENTUM,
                    )?;
                    Some(params.add_batch_norm(&ctx, p, bn)?)
                }
                None => None,
            };
            units.push(Unit {
                weight: site.weight,
                bias: site.bias,
                norm: site.norm,
                conv,
                bn,
            });
            Ok(())
        };
        let backbone = backbone_convs(&config);
        for d in &backbone {
            add(ConvSite::backbone(d))?;
        }
        let first_layer = backbone.len();
        for d in layers(&config) {
            add(ConvSite::layer(&d))?;
        }
        let mobile = (!config.backbone.is_plain()).then(mobile_positions);
        let rec = Recorder::new(ctx.clone())?;
        Ok(Self {
            config,
            ctx,
            rec,
            params,
            units,
            mobile,
            first_layer,
            prefix: None,
        })
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    pub fn trainable_count(&self) -> usize {
        self.params.trainable_count()
    }

    /// Freezes every convolution whose weight name starts with one of `prefixes` (e.g.
    /// `features.3.`): no gradients, no updates. The frozen leading MobileNetV2 blocks (the
    /// stem and the blocks after it up to the first one with a trainable convolution, before
    /// the stride-16 output) become a fixed function: they run outside the tape with their
    /// batch norms folded (running statistics, which stay as they are), as at inference, so
    /// they cost neither batch statistics nor backward passes. Other frozen layers keep their
    /// batch norms in training mode (batch statistics, running averages updated). Returns the
    /// number of convolutions frozen.
    pub fn freeze(&mut self, prefixes: &[String]) -> Result<usize, DetectError> {
        let mut n = 0;
        for u in &self.units {
            if prefixes.iter().any(|p| u.weight.starts_with(p.as_str())) {
                self.params.convs[u.conv.0].frozen = true;
                if let Some(id) = u.bn {
                    self.params.batch_norms[id.0].frozen = true;
                }
                n += 1;
            }
        }
        self.prefix = None;
        let Some(m) = &self.mobile else {
            return Ok(n);
        };
        let frozen = |i: usize| self.params.convs[self.units[i].conv.0].frozen;
        if !frozen(m.stem) {
            return Ok(n);
        }
        let blocks = m
            .blocks
            .iter()
            .take(MOBILENET_STRIDE16 - 1)
            .take_while(|(e, dw, pr, _)| e.is_none_or(frozen) && frozen(*dw) && frozen(*pr))
            .count();
        let upto = if blocks == 0 {
            m.stem + 1
        } else {
            m.blocks[blocks - 1].2 + 1
        };
        let acts = mobile_acts(m, upto);
        let weights = self.export()?;
        let descs = backbone_convs(&self.config);
        let convs = (0..upto)
            .map(|i| folded_conv(&self.ctx, &weights, &ConvSite::backbone(&descs[i]), acts[i]))
            .collect::<Result<_, _>>()?;
        self.prefix = Some(FrozenPrefix { convs, blocks });
        Ok(n)
    }

    /// `norm(conv(x))` with `act`, plus `residual` (only after a conv without activation).
    fn run(
        &mut self,
        t: &mut Tape,
        b: &mut dpod_gpu::Batch<'_>,
        i: usize,
        x: Var,
        act: Activation,
        residual: Option<Var>,
    ) -> Result<Var, DetectError> {
        let u = &self.units[i];
        let rec = &mut self.rec;
        let mut y = t.conv(rec, b, &self.params, u.conv, x)?;
        if let Some(bn) = u.bn {
            y = t.batch_norm_act(rec, b, &self.params, bn, y, act)?;
        }
        if let Some(r) = residual {
            y = t.add(rec, b, y, r)?;
        }
        Ok(y)
    }

    /// The backbone's features at strides 16 and 32.
    fn features(
        &mut self,
        t: &mut Tape,
        b: &mut dpod_gpu::Batch<'_>,
        x: Var,
    ) -> Result<(Var, Var), DetectError> {
        let Some(m) = self.mobile.take() else {
            let mut y = x;
            let mut stage16 = x;
            for i in 0..5 {
                y = self.run(t, b, self.first_layer + i, y, Activation::Relu, None)?;
                if i == 3 {
                    stage16 = y;
                }
            }
            return Ok((stage16, y));
        };
        let result = self.mobile_features(&m, t, b, x);
        self.mobile = Some(m);
        result
    }

    fn mobile_features(
        &mut self,
        m: &MobileUnits,
        t: &mut Tape,
        b: &mut dpod_gpu::Batch<'_>,
        x: Var,
    ) -> Result<(Var, Var), DetectError> {
        let (mut y, first) = match &self.prefix {
            None => (self.run(t, b, m.stem, x, Activation::Relu6, None)?, 0),
            Some(p) => {
                let rec = &mut self.rec;
                let (conv, act) = &p.convs[m.stem];
                let mut y = rec.conv2d(b, t.get(x), conv, *act, None)?;
                for blk in &m.blocks[..p.blocks] {
                    let out = folded_block(rec, b, &p.convs, blk, &y)?;
                    rec.release(y);
                    y = out;
                }
                (t.input(y), p.blocks)
            }
        };
        let mut stage16 = y;
        for (k, &(e, dw, pr, res)) in m.blocks.iter().enumerate().skip(first) {
            let input = y;
            let h = match e {
                Some(e) => self.run(t, b, e, y, Activation::Relu6, None)?,
                None => y,
            };
            let h = self.run(t, b, dw, h, Activation::Relu6, None)?;
            y = self.run(t, b, pr, h, Activation::None, res.then_some(input))?;
            if k + 1 == MOBILENET_STRIDE16 {
                stage16 = y;
            }
        }
        Ok((stage16, y))
    }

    /// Head logits `[stride 16, stride 32]` of a forward pass on the tape.
    fn forward(
        &mut self,
        t: &mut Tape,
        b: &mut dpod_gpu::Batch<'_>,
        x: Var,
    ) -> Result<[Var; 2], DetectError> {
        let (stage16, s32) = self.features(t, b, x)?;
        let k = neck_idx(&self.config);
        let o = self.first_layer;
        let relu = Activation::Relu;
        let y = self.run(t, b, o + k.context, s32, relu, None)?;
        let head32 = self.run(t, b, o + k.head32, y, Activation::None, None)?;
        let r = self.run(t, b, o + k.reduce, y, relu, None)?;
        let (h, w) = (t.get(stage16).h, t.get(stage16).w);
        let up = t.upsample(&mut self.rec, b, r, h, w)?;
        let cat = t.concat(&mut self.rec, b, &[up, stage16])?;
        let f = self.run(t, b, o + k.fuse, cat, relu, None)?;
        let head16 = self.run(t, b, o + k.head16, f, Activation::None, None)?;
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
            set(u.weight.clone(), wt)?;
            if let Some(name) = &u.bias {
                set(name.clone(), bias)?;
            }
            if let (Some(id), Some(p)) = (u.bn, &u.norm) {
                let [g, be, m, v] = self.params.batch_norms[id.0].bn.read(ctx)?;
                set(format!("{p}.weight"), g)?;
                set(format!("{p}.bias"), be)?;
                set(format!("{p}.running_mean"), m)?;
                set(format!("{p}.running_var"), v)?;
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

/// The detector for inference: batch norm folded, activations and residuals fused.
pub struct Detector {
    config: DetectorConfig,
    ctx: Arc<GpuContext>,
    rec: Recorder,
    /// Every convolution with its activation, in [`TrainableDetector`]'s order.
    convs: Vec<(Conv2d, Activation)>,
    mobile: Option<MobileUnits>,
    first_layer: usize,
}

impl Detector {
    pub fn new(ctx: Arc<GpuContext>, weights: &DetectorWeights) -> Result<Self, DetectError> {
        let config = weights.config.clone();
        config.validate()?;
        let mut convs = Vec::new();
        let backbone = backbone_convs(&config);
        let mobile = (!config.backbone.is_plain()).then(mobile_positions);
        if let Some(m) = &mobile {
            let acts = mobile_acts(m, backbone.len());
            for (d, &act) in backbone.iter().zip(&acts) {
                convs.push(folded_conv(&ctx, weights, &ConvSite::backbone(d), act)?);
            }
        }
        let first_layer = backbone.len();
        for d in layers(&config) {
            let site = ConvSite::layer(&d);
            convs.push(folded_conv(&ctx, weights, &site, Activation::Relu)?);
        }
        let rec = Recorder::new(ctx.clone())?;
        Ok(Self {
            config,
            ctx,
            rec,
            convs,
            mobile,
            first_layer,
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
        let run =
            |rec: &mut Recorder,
             b: &mut dpod_gpu::Batch<'_>,
             i: usize,
             x: &Tensor,
             residual: Option<&Tensor>| { rec.conv2d(b, x, &c[i].0, c[i].1, residual) };
        let o = self.first_layer;
        let (stage16, y) = match &self.mobile {
            None => {
                let mut y = run(rec, &mut b, o, &x, None)?;
                let mut stage16 = None;
                for i in 1..5 {
                    let next = run(rec, &mut b, o + i, &y, None)?;
                    if i - 1 == 3 {
                        stage16 = Some(y);
                    } else {
                        rec.release(y);
                    }
                    y = next;
                }
                (stage16.expect("stage 3 precedes stage 4"), y)
            }
            Some(m) => {
                let mut y = run(rec, &mut b, m.stem, &x, None)?;
                let mut stage16 = None;
                for (k, blk) in m.blocks.iter().enumerate() {
                    let out = folded_block(rec, &mut b, c, blk, &y)?;
                    if k == MOBILENET_STRIDE16 {
                        stage16 = Some(y);
                    } else {
                        rec.release(y);
                    }
                    y = out;
                }
                (stage16.expect("features.13 precedes features.17"), y)
            }
        };
        let k = neck_idx(&self.config);
        let ctxv = run(rec, &mut b, o + k.context, &y, None)?;
        rec.release(y);
        let y = ctxv;
        let head32 = run(rec, &mut b, o + k.head32, &y, None)?;
        let r = run(rec, &mut b, o + k.reduce, &y, None)?;
        let up = rec.upsample_bilinear(&mut b, &r, stage16.h, stage16.w)?;
        let cat = rec.concat(&mut b, &[&up, &stage16])?;
        let f = run(rec, &mut b, o + k.fuse, &cat, None)?;
        let head16 = run(rec, &mut b, o + k.head16, &f, None)?;
        b.submit();
        Ok([head16.read_nhwc(&ctx)?, head32.read_nhwc(&ctx)?])
    }
}
