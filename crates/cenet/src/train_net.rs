//! CENet for training (paper, "CENet" and eq. 3–4): the same layers as [`crate::Cenet`] on a
//! `dpod-nn` [`Tape`], with batch norm in training mode, the heads' logits materialised, the
//! losses α · Dice(mask) + Σ_d CE(NOCS_d) over foreground pixels, backward and Adam — one
//! submission per step.
use std::sync::Arc;

use dpod_gpu::{Batch, GpuBuffer, GpuContext};
use dpod_nn::{
    Activation, AdamConfig, BatchNorm, Conv2d, ConvId, ConvSpec, InstanceNorm, Params, Recorder,
    Tape, Tensor, Var,
};

use crate::layout::{ConvDesc, EncoderLayout, Layout, MOBILENET_SKIPS};
use crate::{CenetConfig, CenetWeights, NetError, NormKind};

const NORM_EPS: f32 = 1e-5;
/// torch.nn.BatchNorm2d's default running-average factor.
const BN_MOMENTUM: f32 = 0.1;

#[derive(Clone, Copy)]
enum NormRef {
    None,
    Batch(dpod_nn::BatchNormId),
    Instance(dpod_nn::InstanceNormId),
}

/// A convolution with its norm, as [`crate::layout::ConvDesc`] describes it.
#[derive(Clone)]
struct Unit {
    desc: ConvDesc,
    conv: ConvId,
    norm: NormRef,
}

impl Unit {
    /// `act(norm(conv(x)) + residual)`.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        t: &mut Tape,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        p: &Params,
        x: Var,
        act: Activation,
        residual: Option<Var>,
    ) -> Result<Var, NetError> {
        let mut y = t.conv(rec, b, p, self.conv, x)?;
        // Without a residual the activation runs in the norm's pass.
        let fused = if residual.is_none() {
            act
        } else {
            Activation::None
        };
        y = match self.norm {
            NormRef::None => y,
            NormRef::Batch(id) => t.batch_norm_act(rec, b, p, id, y, fused)?,
            NormRef::Instance(id) => t.instance_norm_act(rec, b, p, id, y, fused)?,
        };
        if let Some(r) = residual {
            y = t.add(rec, b, y, r)?;
        }
        if matches!(self.norm, NormRef::None) || residual.is_some() {
            y = t.act(rec, b, y, act)?;
        }
        Ok(y)
    }
}

enum Encoder {
    Resnet {
        stem: Unit,
        layers: Vec<Vec<(Unit, Unit, Option<Unit>)>>,
    },
    MobilenetV2 {
        stem: Unit,
        blocks: Vec<(Option<Unit>, Unit, Unit, bool)>,
        last: Unit,
    },
}

/// Targets of one batch: per pixel (crop-major, row-major) foreground in {0, 1} and, at
/// foreground pixels, the NOCS coordinate in [0, 1]³.
pub struct TrainTargets<'a> {
    pub mask: &'a [bool],
    pub nocs: &'a [[f32; 3]],
}

/// Loss terms of one step (eq. 4): `total = alpha · dice + ce[0] + ce[1] + ce[2]`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepLoss {
    pub total: f64,
    /// Dice loss of the mask (before α).
    pub dice: f64,
    /// Cross-entropy of the U, V, W bins, averaged over foreground pixels.
    pub ce: [f64; 3],
}

/// Where the time of one [`TrainableCenet::train_step_profiled`] went, in seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepProfile {
    /// Input, targets and loss weights built on the CPU and uploaded.
    pub upload_s: f64,
    /// Recording the forward pass (encoding, bind groups, texture copies) on the CPU.
    pub record_forward_s: f64,
    /// Waiting for the forward pass to run.
    pub forward_s: f64,
    /// Recording loss, backward and Adam on the CPU.
    pub record_backward_s: f64,
    /// Waiting for loss, backward and Adam to run.
    pub backward_s: f64,
    /// Reading the loss terms back.
    pub readback_s: f64,
    pub total_s: f64,
}

pub use dpod_nn::AdamMoments;

/// A CENet with trainable parameters on the GPU.
pub struct TrainableCenet {
    config: CenetConfig,
    layout: Layout,
    ctx: Arc<GpuContext>,
    rec: Recorder,
    params: Params,
    encoder: Encoder,
    decoder: Vec<Vec<Unit>>,
    heads: [Unit; 4],
    /// Every unit with its norm, for export.
    units: Vec<Unit>,
}

impl TrainableCenet {
    /// Uploads `weights` (batch norm kept unfolded, in training mode).
    pub fn new(ctx: Arc<GpuContext>, weights: &CenetWeights) -> Result<Self, NetError> {
        let config = weights.config.clone();
        config.validate()?;
        let layout = Layout::new(&config);
        let mut params = Params::default();
        let mut units = Vec::new();
        let mut unit = |d: &ConvDesc| -> Result<Unit, NetError> {
            let (_, wt) = weights.get(&d.weight)?;
            let bias = match &d.bias {
                Some(n) => Some(weights.get(n)?.1),
                None => None,
            };
            let spec = ConvSpec::new(d.stride, d.pad(), 1, d.groups);
            let conv = Conv2d::trainable(&ctx, wt, bias, d.weight_shape(), spec)?;
            let name = d.weight.trim_end_matches(".weight");
            let conv = params.add_conv(&ctx, name, conv, d.bias.is_some())?;
            let norm = match &d.norm {
                None => NormRef::None,
                Some(p) => {
                    let g = |s: &str| weights.get(&format!("{p}.{s}")).map(|t| t.1);
                    match config.norm {
                        NormKind::Batch => {
                            let bn = BatchNorm::new(
                                &ctx,
                                g("weight")?,
                                g("bias")?,
                                g("running_mean")?,
                                g("running_var")?,
                                NORM_EPS,
                                BN_MOMENTUM,
                            )?;
                            NormRef::Batch(params.add_batch_norm(&ctx, p, bn)?)
                        }
                        NormKind::Instance => {
                            let n = InstanceNorm::new(
                                &ctx,
                                d.cout,
                                Some(g("weight")?),
                                Some(g("bias")?),
                                NORM_EPS,
                            )?;
                            NormRef::Instance(params.add_instance_norm(&ctx, p, n)?)
                        }
                    }
                }
            };
            let u = Unit {
                desc: d.clone(),
                conv,
                norm,
            };
            units.push(u.clone());
            Ok(u)
        };
        let encoder = match &layout.encoder {
            EncoderLayout::Resnet { stem, layers } => {
                let stem = unit(stem)?;
                let mut ls = Vec::new();
                for l in layers {
                    let mut bs = Vec::new();
                    for blk in l {
                        let c1 = unit(&blk.conv1)?;
                        let c2 = unit(&blk.conv2)?;
                        let ds = blk.downsample.as_ref().map(&mut unit).transpose()?;
                        bs.push((c1, c2, ds));
                    }
                    ls.push(bs);
                }
                Encoder::Resnet { stem, layers: ls }
            }
            EncoderLayout::MobilenetV2 { stem, blocks, last } => {
                let stem = unit(stem)?;
                let mut bs = Vec::new();
                for blk in blocks {
                    let e = blk.expand.as_ref().map(&mut unit).transpose()?;
                    let dw = unit(&blk.depthwise)?;
                    let pr = unit(&blk.project)?;
                    bs.push((e, dw, pr, blk.residual));
                }
                let last = unit(last)?;
                Encoder::MobilenetV2 {
                    stem,
                    blocks: bs,
                    last,
                }
            }
        };
        let mut decoder = Vec::new();
        for t in &layout.decoder {
            decoder.push(t.iter().map(&mut unit).collect::<Result<Vec<_>, _>>()?);
        }
        let heads = [
            unit(&layout.heads[0])?,
            unit(&layout.heads[1])?,
            unit(&layout.heads[2])?,
            unit(&layout.heads[3])?,
        ];
        let rec = Recorder::new(ctx.clone())?;
        Ok(Self {
            config,
            layout,
            ctx,
            rec,
            params,
            encoder,
            decoder,
            heads,
            units,
        })
    }

    pub fn config(&self) -> &CenetConfig {
        &self.config
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Freezes every layer whose tensor names start with one of `prefixes` (e.g. `conv1`,
    /// `layer1`, `features.1.`): no gradients, no updates; batch norms keep updating their
    /// running statistics. Returns the number of layers frozen.
    pub fn freeze(&mut self, prefixes: &[String]) -> usize {
        let mut n = 0;
        for u in &self.units {
            if prefixes
                .iter()
                .any(|p| u.desc.weight.starts_with(p.as_str()))
            {
                self.params.convs[u.conv.0].frozen = true;
                match u.norm {
                    NormRef::Batch(id) => self.params.batch_norms[id.0].frozen = true,
                    NormRef::Instance(id) => self.params.instance_norms[id.0].frozen = true,
                    NormRef::None => {}
                }
                n += 1;
            }
        }
        n
    }

    /// Number of trainable scalars.
    pub fn trainable_count(&self) -> usize {
        self.params.trainable_count()
    }

    fn encode(&mut self, t: &mut Tape, b: &mut Batch<'_>, x: Var) -> Result<[Var; 5], NetError> {
        let rec = &mut self.rec;
        let p = &self.params;
        match &self.encoder {
            Encoder::Resnet { stem, layers } => {
                let s0 = stem.run(t, rec, b, p, x, Activation::Relu, None)?;
                let pooled = t.max_pool(rec, b, s0, 3, 2, 1)?;
                let mut skips = vec![s0];
                for (li, l) in layers.iter().enumerate() {
                    let mut y = if li == 0 { pooled } else { skips[li] };
                    for (c1, c2, ds) in l {
                        let id = match ds {
                            Some(d) => d.run(t, rec, b, p, y, Activation::None, None)?,
                            None => y,
                        };
                        let h = c1.run(t, rec, b, p, y, Activation::Relu, None)?;
                        y = c2.run(t, rec, b, p, h, Activation::Relu, Some(id))?;
                    }
                    skips.push(y);
                }
                Ok(five(skips))
            }
            Encoder::MobilenetV2 { stem, blocks, last } => {
                let mut feats = vec![stem.run(t, rec, b, p, x, Activation::Relu6, None)?];
                for (e, dw, pr, res) in blocks {
                    let y = *feats.last().expect("stem");
                    let ex = match e {
                        Some(e) => e.run(t, rec, b, p, y, Activation::Relu6, None)?,
                        None => y,
                    };
                    let h = dw.run(t, rec, b, p, ex, Activation::Relu6, None)?;
                    let out = pr.run(t, rec, b, p, h, Activation::None, res.then_some(y))?;
                    feats.push(out);
                }
                let y = *feats.last().expect("stem");
                feats.push(last.run(t, rec, b, p, y, Activation::Relu6, None)?);
                Ok(five(
                    feats
                        .into_iter()
                        .enumerate()
                        .filter(|(i, _)| MOBILENET_SKIPS.contains(i))
                        .map(|(_, v)| v)
                        .collect(),
                ))
            }
        }
    }

    /// The four heads' logits `[mask, u, v, w]` of a forward pass on the tape.
    fn forward(&mut self, t: &mut Tape, b: &mut Batch<'_>, x: Var) -> Result<[Var; 4], NetError> {
        let skips = self.encode(t, b, x)?;
        let rec = &mut self.rec;
        let p = &self.params;
        let mut feats = Vec::new();
        for trunk in &self.decoder {
            let mut y = skips[4];
            for (k, unit) in trunk.iter().enumerate() {
                let (h, w) = (t.get(y).h, t.get(y).w);
                let input = if k < 4 {
                    let s = skips[3 - k];
                    let (sh, sw) = (t.get(s).h, t.get(s).w);
                    let up = t.upsample(rec, b, y, sh, sw)?;
                    t.concat(rec, b, &[up, s])?
                } else {
                    t.upsample(rec, b, y, 2 * h, 2 * w)?
                };
                y = unit.run(t, rec, b, p, input, Activation::Relu, None)?;
            }
            feats.push(y);
        }
        let f = |d: usize| feats[if feats.len() == 1 { 0 } else { d }];
        let mut out = [x; 4];
        for (d, head) in self.heads.iter().enumerate() {
            out[d] = head.run(t, rec, b, p, f(d), Activation::None, None)?;
        }
        Ok(out)
    }

    /// One training step on `n` crops (NCHW `[n, in_channels, size, size]`): forward, the loss
    /// of eq. 4 with mask weight `alpha`, backward and one Adam update with learning rate `lr`
    /// at 1-based `step` — one submission. Returns the loss terms.
    #[allow(clippy::too_many_arguments)]
    pub fn train_step(
        &mut self,
        input_nchw: &[f32],
        n: usize,
        targets: &TrainTargets<'_>,
        alpha: f32,
        adam: &AdamConfig,
        lr: f32,
        step: u64,
    ) -> Result<StepLoss, NetError> {
        self.step_impl(input_nchw, n, targets, alpha, adam, lr, step, None)
    }

    /// [`TrainableCenet::train_step`] with the step's time split (see [`StepProfile`]): the
    /// forward pass is submitted and waited for on its own, then loss, backward and Adam. The
    /// same arithmetic as `train_step`, so the same weights; only for measuring (benchmarks).
    #[allow(clippy::too_many_arguments)]
    pub fn train_step_profiled(
        &mut self,
        input_nchw: &[f32],
        n: usize,
        targets: &TrainTargets<'_>,
        alpha: f32,
        adam: &AdamConfig,
        lr: f32,
        step: u64,
    ) -> Result<(StepLoss, StepProfile), NetError> {
        let mut prof = StepProfile::default();
        let loss = self.step_impl(
            input_nchw,
            n,
            targets,
            alpha,
            adam,
            lr,
            step,
            Some(&mut prof),
        )?;
        Ok((loss, prof))
    }

    /// Multiply-adds × 2 of every convolution this network's recorder has run (forward, dX
    /// and dW), cumulative: the difference over a step is the step's convolution work.
    pub fn conv_flops(&self) -> f64 {
        self.rec.conv_flops()
    }

    #[allow(clippy::too_many_arguments)]
    fn step_impl(
        &mut self,
        input_nchw: &[f32],
        n: usize,
        targets: &TrainTargets<'_>,
        alpha: f32,
        adam: &AdamConfig,
        lr: f32,
        step: u64,
        mut prof: Option<&mut StepProfile>,
    ) -> Result<StepLoss, NetError> {
        let clock = std::time::Instant::now();
        let mark = |slot: Option<&mut f64>, t: &mut std::time::Instant| {
            if let Some(s) = slot {
                *s += t.elapsed().as_secs_f64();
            }
            *t = std::time::Instant::now();
        };
        let mut t = clock;
        let s = self.config.input_size;
        let c = self.config.in_channels;
        let pixels = n * s * s;
        if n == 0 || input_nchw.len() != n * c * s * s {
            return Err(NetError::Config(format!(
                "input of {} floats is not {n} crops of {c} × {s} × {s}",
                input_nchw.len()
            )));
        }
        if targets.mask.len() != pixels || targets.nocs.len() != pixels {
            return Err(NetError::Config(format!(
                "targets of {} mask and {} NOCS pixels for {pixels} pixels",
                targets.mask.len(),
                targets.nocs.len()
            )));
        }
        let ctx = self.ctx.clone();
        let x = Tensor::from_nchw(&ctx, "cenet train input", input_nchw, [n, c, s, s])?;
        let bins = self.config.bins;
        let fg = targets.mask.iter().filter(|&&m| m).count();
        let w = if fg > 0 { 1.0 / fg as f32 } else { 0.0 };
        let weight: Vec<f32> = targets
            .mask
            .iter()
            .map(|&m| if m { w } else { 0.0 })
            .collect();
        let mask_t: Vec<f32> = targets.mask.iter().map(|&m| m as u8 as f32).collect();
        let weight = GpuBuffer::from_vec(&ctx, "ce weight", &weight)?;
        let mask_t = GpuBuffer::from_vec(&ctx, "dice target", &mask_t)?;
        let bin_t: Vec<GpuBuffer<u32>> = (0..3)
            .map(|d| {
                let v: Vec<u32> = targets
                    .nocs
                    .iter()
                    .zip(targets.mask)
                    .map(|(q, &m)| {
                        if m {
                            ((q[d] as f64 * bins as f64) as usize).min(bins - 1) as u32
                        } else {
                            0
                        }
                    })
                    .collect();
                GpuBuffer::from_vec(&ctx, "ce target", &v)
            })
            .collect::<Result<_, _>>()?;

        mark(prof.as_mut().map(|p| &mut p.upload_s), &mut t);
        let mut b = ctx.batch("cenet train step");
        self.rec.begin();
        let mut tape = Tape::new();
        let xin = tape.input(x);
        let heads = self.forward(&mut tape, &mut b, xin)?;
        if prof.is_some() {
            mark(prof.as_mut().map(|p| &mut p.record_forward_s), &mut t);
            b.submit();
            ctx.wait_idle()?;
            mark(prof.as_mut().map(|p| &mut p.forward_s), &mut t);
            b = ctx.batch("cenet train step: backward");
        }
        let rec = &mut self.rec;
        let (dmask, dice) = rec.dice_loss(&mut b, tape.get(heads[0]), &mask_t, alpha, 1.0)?;
        let mut seeds = vec![(heads[0], dmask)];
        let mut ce_bufs = Vec::new();
        for d in 0..3 {
            let (g, l) =
                rec.softmax_cross_entropy(&mut b, tape.get(heads[d + 1]), &bin_t[d], &weight)?;
            seeds.push((heads[d + 1], g));
            ce_bufs.push(l);
        }
        self.params.zero_grads(&mut b);
        tape.backward(rec, &mut b, &self.params, seeds)?;
        self.params.adam_step(rec, &mut b, adam, lr, step)?;
        mark(prof.as_mut().map(|p| &mut p.record_backward_s), &mut t);
        b.submit();
        if prof.is_some() {
            ctx.wait_idle()?;
            mark(prof.as_mut().map(|p| &mut p.backward_s), &mut t);
        }
        let dice_img = dice.read(&ctx)?;
        let dice_sum: f64 = dice_img.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
        let mut ce = [0.0; 3];
        for (d, l) in ce_bufs.iter().enumerate() {
            ce[d] = l.read(&ctx)?.iter().map(|&v| v as f64).sum();
        }
        let total = dice_sum + ce.iter().sum::<f64>();
        mark(prof.as_mut().map(|p| &mut p.readback_s), &mut t);
        if let Some(p) = prof {
            p.total_s = clock.elapsed().as_secs_f64();
        }
        Ok(StepLoss {
            total,
            dice: dice_sum / alpha as f64,
            ce,
        })
    }

    /// The current parameters and running statistics as [`CenetWeights`] (waits for the GPU).
    pub fn export(&self) -> Result<CenetWeights, NetError> {
        let mut w = CenetWeights::init(&self.config, 0, crate::InitMode::Kaiming)?;
        let ctx = &*self.ctx;
        let mut set = |name: String, data: Vec<f32>| -> Result<(), NetError> {
            let slot = w
                .tensors
                .get_mut(&name)
                .ok_or_else(|| NetError::Weights(format!("no tensor {name:?} in the layout")))?;
            if slot.1.len() != data.len() {
                return Err(NetError::Weights(format!(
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
            set(u.desc.weight.clone(), wt)?;
            if let Some(bn) = &u.desc.bias {
                set(bn.clone(), bias)?;
            }
            let prefix = u.desc.norm.clone().unwrap_or_default();
            match u.norm {
                NormRef::None => {}
                NormRef::Batch(id) => {
                    let [g, be, m, v] = self.params.batch_norms[id.0].bn.read(ctx)?;
                    set(format!("{prefix}.weight"), g)?;
                    set(format!("{prefix}.bias"), be)?;
                    set(format!("{prefix}.running_mean"), m)?;
                    set(format!("{prefix}.running_var"), v)?;
                }
                NormRef::Instance(id) => {
                    let [g, be] = self.params.instance_norms[id.0].norm.read(ctx)?;
                    set(format!("{prefix}.weight"), g)?;
                    set(format!("{prefix}.bias"), be)?;
                }
            }
        }
        Ok(w)
    }

    /// Adam moments of every parameter, by parameter name (checkpoints).
    pub fn optimizer_state(&self) -> Result<AdamMoments, NetError> {
        Ok(self.params.optimizer_state(&self.ctx)?)
    }

    /// Restores Adam moments saved by [`TrainableCenet::optimizer_state`]; every parameter must
    /// be present with its length.
    pub fn set_optimizer_state(
        &mut self,
        state: &[(String, Vec<f32>, Vec<f32>)],
    ) -> Result<(), NetError> {
        Ok(self.params.set_optimizer_state(&self.ctx, state)?)
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }
}

fn five(v: Vec<Var>) -> [Var; 5] {
    v.try_into()
        .unwrap_or_else(|v: Vec<Var>| panic!("{} skip features, expected 5", v.len()))
}
