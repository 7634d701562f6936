//! The CENet forward pass on `dpod-nn`: encoder → UNet-like decoder(s) → heads, all crops of an
//! image in one recorded batch.
use std::sync::Arc;

use dpod_gpu::{Batch, GpuContext};
use dpod_nn::{fold_batch_norm, Activation, BinHead, Conv2d, InstanceNorm, Recorder, Tensor};

use crate::layout::{ConvDesc, EncoderLayout, Layout, MOBILENET_SKIPS};
use crate::{CenetConfig, CenetWeights, CropPrediction, NetError, NormKind};

const NORM_EPS: f32 = 1e-5;

/// A feature map read back: NCHW data and `[n, c, h, w]`.
pub type Feature = (Vec<f32>, [usize; 4]);

/// A convolution with its norm: BatchNorm folded into the weights, or a following InstanceNorm.
struct Unit {
    conv: Conv2d,
    inorm: Option<InstanceNorm>,
}

impl Unit {
    fn build(ctx: &GpuContext, w: &CenetWeights, d: &ConvDesc) -> Result<Self, NetError> {
        let (_, wt) = w.get(&d.weight)?;
        let bias = match &d.bias {
            Some(b) => Some(w.get(b)?.1),
            None => None,
        };
        let shape = d.weight_shape();
        let conv = |wt: &[f32], b: Option<&[f32]>| {
            Conv2d::new(ctx, wt, b, shape, d.stride, d.pad(), 1, d.groups)
        };
        let p = |s: &str| -> Result<&[f32], NetError> {
            Ok(
                w.get(&format!("{}.{s}", d.norm.as_deref().unwrap_or_default()))?
                    .1,
            )
        };
        Ok(match (&d.norm, w.config.norm) {
            (None, _) => Self {
                conv: conv(wt, bias)?,
                inorm: None,
            },
            (Some(_), NormKind::Batch) => {
                let (fw, fb) = fold_batch_norm(
                    wt,
                    bias,
                    p("weight")?,
                    p("bias")?,
                    p("running_mean")?,
                    p("running_var")?,
                    NORM_EPS,
                );
                Self {
                    conv: conv(&fw, Some(&fb))?,
                    inorm: None,
                }
            }
            (Some(_), NormKind::Instance) => Self {
                conv: conv(wt, bias)?,
                inorm: Some(InstanceNorm::new(
                    ctx,
                    d.cout,
                    Some(p("weight")?),
                    Some(p("bias")?),
                    NORM_EPS,
                )?),
            },
        })
    }

    /// `act(norm(conv(x)) + residual)`.
    fn run(
        &self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        x: &Tensor,
        act: Activation,
        residual: Option<&Tensor>,
    ) -> Result<Tensor, NetError> {
        Ok(match &self.inorm {
            None => rec.conv2d(b, x, &self.conv, act, residual)?,
            Some(n) => {
                let y = rec.conv2d(b, x, &self.conv, Activation::None, None)?;
                match residual {
                    None => rec.instance_norm(b, &y, n, act)?,
                    Some(r) => {
                        let z = rec.instance_norm(b, &y, n, Activation::None)?;
                        rec.add(b, &z, r, act)?
                    }
                }
            }
        })
    }
}

enum Encoder {
    Resnet {
        stem: Unit,
        /// Per layer: (conv1, conv2, downsample) per block.
        layers: Vec<Vec<(Unit, Unit, Option<Unit>)>>,
    },
    MobilenetV2 {
        stem: Unit,
        /// (expand, depthwise, project, residual) per block `features.1..=17`.
        blocks: Vec<(Option<Unit>, Unit, Unit, bool)>,
        last: Box<Unit>,
    },
}

/// NCHW logits of every head (the path the golden tests compare; inference uses
/// [`Cenet::forward`], which never materialises the bin logits).
pub struct CenetLogits {
    pub n: usize,
    pub size: usize,
    /// `[n, 2, size, size]`: background, foreground.
    pub mask: Vec<f32>,
    /// U, V, W: `[n, bins, size, size]` each.
    pub uvw: [Vec<f32>; 3],
}

/// Per-crop outputs of [`Cenet::forward`]: maps of `n × size × size` pixels, crop-major,
/// row-major within a crop.
pub struct CenetOutput {
    pub n: usize,
    pub size: usize,
    pub bins: usize,
    /// Foreground probability (softmax of the two mask logits).
    pub mask_prob: Vec<f32>,
    /// Argmax bin of the U, V, W heads.
    pub bin: [Vec<u32>; 3],
    /// Softmax probability of the argmax bin.
    pub bin_prob: [Vec<f32>; 3],
    /// Probabilities of the bins below and above the argmax (0 where absent).
    pub neighbours: [Vec<[f32; 2]>; 3],
}

impl CenetOutput {
    fn range(&self, i: usize) -> std::ops::Range<usize> {
        assert!(i < self.n, "crop {i} of {}", self.n);
        let p = self.size * self.size;
        i * p..(i + 1) * p
    }

    /// Crop `i` as the input of [`crate::decode_correspondences`].
    pub fn crop(&self, i: usize) -> CropPrediction<'_> {
        let r = self.range(i);
        CropPrediction {
            size: self.size,
            n_bins: self.bins,
            mask_prob: &self.mask_prob[r.clone()],
            bins: [0, 1, 2].map(|d| &self.bin[d][r.clone()]),
            bin_prob: [0, 1, 2].map(|d| &self.bin_prob[d][r.clone()]),
            neighbours: Some([0, 1, 2].map(|d| &self.neighbours[d][r.clone()])),
        }
    }

    /// NOCS map of crop `i`: per pixel `(bin + 0.5 + offset) / bins` per axis, in [0, 1];
    /// `offset` from [`crate::refine_bin`] when `sub_bin`, else 0.
    pub fn nocs(&self, i: usize, sub_bin: bool) -> Vec<[f32; 3]> {
        let b = self.bins as f64;
        self.range(i)
            .map(|p| {
                [0, 1, 2].map(|d| {
                    let nb = self.neighbours[d][p];
                    let off = if sub_bin {
                        crate::refine_bin(nb[0], self.bin_prob[d][p], nb[1])
                    } else {
                        0.0
                    };
                    ((self.bin[d][p] as f64 + 0.5 + off) / b).clamp(0.0, 1.0) as f32
                })
            })
            .collect()
    }

    /// Per-pixel NOCS confidence of crop `i`: product of the three argmax-bin probabilities
    /// (multiply by `mask_prob` for the correspondence confidence `decode_correspondences` uses).
    pub fn confidence(&self, i: usize) -> Vec<f32> {
        self.range(i)
            .map(|p| self.bin_prob[0][p] * self.bin_prob[1][p] * self.bin_prob[2][p])
            .collect()
    }
}

/// A CENet with its parameters on the GPU (inference).
pub struct Cenet {
    config: CenetConfig,
    layout: Layout,
    ctx: Arc<GpuContext>,
    rec: Recorder,
    encoder: Encoder,
    /// `decoder[t][k]`, trunks as [`Layout::trunks`].
    decoder: Vec<Vec<Unit>>,
    mask_head: Unit,
    bin_heads: [BinHead; 3],
    logit_heads: [Unit; 3],
    /// Crops per submission in [`Cenet::forward`]; `None`: as many as the device's buffer
    /// limits allow, learnt from the first pass.
    max_chunk: Option<usize>,
}

impl Cenet {
    /// Uploads `weights` (BatchNorm folded).
    pub fn new(ctx: Arc<GpuContext>, weights: &CenetWeights) -> Result<Self, NetError> {
        let cfg = weights.config.clone();
        cfg.validate()?;
        let layout = Layout::new(&cfg);
        let c = &*ctx;
        let u = |d: &ConvDesc| Unit::build(c, weights, d);
        let encoder = match &layout.encoder {
            EncoderLayout::Resnet { stem, layers } => Encoder::Resnet {
                stem: u(stem)?,
                layers: layers
                    .iter()
                    .map(|l| {
                        l.iter()
                            .map(|b| {
                                Ok((
                                    u(&b.conv1)?,
                                    u(&b.conv2)?,
                                    b.downsample.as_ref().map(u).transpose()?,
                                ))
                            })
                            .collect::<Result<Vec<_>, NetError>>()
                    })
                    .collect::<Result<_, _>>()?,
            },
            EncoderLayout::MobilenetV2 { stem, blocks, last } => Encoder::MobilenetV2 {
                stem: u(stem)?,
                blocks: blocks
                    .iter()
                    .map(|b| {
                        Ok((
                            b.expand.as_ref().map(u).transpose()?,
                            u(&b.depthwise)?,
                            u(&b.project)?,
                            b.residual,
                        ))
                    })
                    .collect::<Result<_, NetError>>()?,
                last: Box::new(u(last)?),
            },
        };
        let decoder = layout
            .decoder
            .iter()
            .map(|t| t.iter().map(u).collect::<Result<Vec<_>, _>>())
            .collect::<Result<_, _>>()?;
        let mask_head = u(&layout.heads[0])?;
        let logit_heads = [
            u(&layout.heads[1])?,
            u(&layout.heads[2])?,
            u(&layout.heads[3])?,
        ];
        let bin_head = |d: &ConvDesc| -> Result<BinHead, NetError> {
            let (_, wt) = weights.get(&d.weight)?;
            let (_, b) = weights.get(d.bias.as_deref().unwrap_or_default())?;
            Ok(BinHead::new(c, wt, Some(b), d.cout, d.cin)?)
        };
        let bin_heads = [
            bin_head(&layout.heads[1])?,
            bin_head(&layout.heads[2])?,
            bin_head(&layout.heads[3])?,
        ];
        let rec = Recorder::new(ctx.clone())?;
        Ok(Self {
            config: cfg,
            layout,
            ctx,
            rec,
            encoder,
            decoder,
            mask_head,
            bin_heads,
            logit_heads,
            max_chunk: None,
        })
    }

    /// Caps the crops per submission of [`Cenet::forward`] (`None`: from the device limits).
    pub fn set_max_chunk(&mut self, crops: Option<usize>) {
        self.max_chunk = crops.map(|c| c.max(1));
    }

    /// Runs `n` crops (NCHW `[n, in_channels, size, size]`, e.g. concatenated
    /// [`crate::crop_rgb`] outputs): in one submission when every tensor of the pass fits the
    /// device's storage-binding limit, else in consecutive chunks that do (the first call runs
    /// one crop alone to learn the pass's largest tensor). Mask softmax and the fused bin heads
    /// (argmax + neighbour probabilities; the bin logits are never stored).
    pub fn forward(&mut self, input_nchw: &[f32], n: usize) -> Result<CenetOutput, NetError> {
        let per_crop = self.config.in_channels * self.config.input_size * self.config.input_size;
        if n <= 1 || input_nchw.len() != n * per_crop {
            return self.forward_chunk(input_nchw, n);
        }
        let mut outputs = Vec::new();
        let mut done = 0;
        if self.max_chunk.is_none() && self.rec.peak_floats_per_image() == 0 {
            outputs.push(self.forward_chunk(&input_nchw[..per_crop], 1)?);
            done = 1;
        }
        let chunk = self
            .max_chunk
            .unwrap_or_else(|| self.rec.max_batch(self.rec.peak_floats_per_image()));
        while done < n {
            let m = chunk.min(n - done);
            outputs
                .push(self.forward_chunk(&input_nchw[done * per_crop..(done + m) * per_crop], m)?);
            done += m;
        }
        if outputs.len() == 1 {
            return Ok(outputs.pop().expect("one output"));
        }
        let mut all = CenetOutput {
            n,
            size: self.config.input_size,
            bins: self.config.bins,
            mask_prob: Vec::new(),
            bin: Default::default(),
            bin_prob: Default::default(),
            neighbours: Default::default(),
        };
        for o in outputs {
            all.mask_prob.extend(o.mask_prob);
            for d in 0..3 {
                all.bin[d].extend_from_slice(&o.bin[d]);
                all.bin_prob[d].extend_from_slice(&o.bin_prob[d]);
                all.neighbours[d].extend_from_slice(&o.neighbours[d]);
            }
        }
        Ok(all)
    }

    pub fn config(&self) -> &CenetConfig {
        &self.config
    }

    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Convolution multiply-adds × 2 of [`Cenet::forward`] per crop (the bin heads counted as
    /// 1×1 convs).
    pub fn flops_per_crop(&self) -> f64 {
        self.layout.flops(self.config.input_size)
    }

    /// Fills arena tensors with `value` before use (tests: NaN poison).
    pub fn set_poison(&mut self, value: Option<f32>) {
        self.rec.set_poison(value);
    }

    fn upload(&self, input_nchw: &[f32], n: usize) -> Result<Tensor, NetError> {
        let s = self.config.input_size;
        let c = self.config.in_channels;
        if n == 0 || input_nchw.len() != n * c * s * s {
            return Err(NetError::Config(format!(
                "input of {} floats is not {n} crops of {c} × {s} × {s}",
                input_nchw.len()
            )));
        }
        Ok(Tensor::from_nchw(
            &self.ctx,
            "cenet input",
            input_nchw,
            [n, c, s, s],
        )?)
    }

    fn encode(&mut self, b: &mut Batch<'_>, x: &Tensor) -> Result<[Tensor; 5], NetError> {
        let rec = &mut self.rec;
        match &self.encoder {
            Encoder::Resnet { stem, layers } => {
                let s0 = stem.run(rec, b, x, Activation::Relu, None)?;
                let pooled = rec.max_pool(b, &s0, 3, 2, 1)?;
                let mut skips = vec![s0];
                for (li, l) in layers.iter().enumerate() {
                    let mut y: Option<Tensor> = None;
                    for (c1, c2, ds) in l {
                        let input = match &y {
                            Some(t) => t,
                            None if li == 0 => &pooled,
                            None => &skips[li],
                        };
                        let id = match ds {
                            Some(d) => Some(d.run(rec, b, input, Activation::None, None)?),
                            None => None,
                        };
                        let h = c1.run(rec, b, input, Activation::Relu, None)?;
                        let r = id.as_ref().unwrap_or(input);
                        y = Some(c2.run(rec, b, &h, Activation::Relu, Some(r))?);
                    }
                    skips.push(y.ok_or_else(|| NetError::Config("empty ResNet layer".into()))?);
                }
                Ok(five(skips))
            }
            Encoder::MobilenetV2 { stem, blocks, last } => {
                let mut feats = vec![stem.run(rec, b, x, Activation::Relu6, None)?];
                for (e, dw, p, res) in blocks {
                    let y = feats.last().expect("stem");
                    let expanded = match e {
                        Some(e) => Some(e.run(rec, b, y, Activation::Relu6, None)?),
                        None => None,
                    };
                    let h = dw.run(
                        rec,
                        b,
                        expanded.as_ref().unwrap_or(y),
                        Activation::Relu6,
                        None,
                    )?;
                    let out = p.run(rec, b, &h, Activation::None, res.then_some(y))?;
                    feats.push(out);
                }
                let y = feats.last().expect("stem");
                let l = last.run(rec, b, y, Activation::Relu6, None)?;
                feats.push(l);
                Ok(five(
                    feats
                        .into_iter()
                        .enumerate()
                        .filter(|(i, _)| MOBILENET_SKIPS.contains(i))
                        .map(|(_, t)| t)
                        .collect(),
                ))
            }
        }
    }
}

/// The outputs of a recorded, not yet read [`Cenet`] pass: the mask probabilities and the
/// three fused bin heads.
struct PendingOutput {
    n: usize,
    mask: Tensor,
    preds: Vec<dpod_nn::BinPrediction>,
}

impl PendingOutput {
    /// Buffers read per pass: the mask, then index and probabilities of each bin head.
    const BUFFERS: usize = 7;

    fn buffers(&self) -> Vec<(&dpod_gpu::wgpu::Buffer, u64)> {
        let mut v = vec![(self.mask.buffer().buffer(), self.mask.buffer().size_bytes())];
        for p in &self.preds {
            v.push((p.index.buffer(), p.index.size_bytes()));
            v.push((p.prob.buffer(), p.prob.size_bytes()));
        }
        v
    }

    /// The output from the bytes read for [`PendingOutput::buffers`].
    fn output(&self, net: &Cenet, bytes: &[Vec<u8>]) -> CenetOutput {
        let f32s = |b: &[u8]| -> Vec<f32> { bytemuck::pod_collect_to_vec(b) };
        let m = f32s(&bytes[0]);
        let mask_prob = m.chunks_exact(2).map(|p| p[1]).collect();
        let mut bin: [Vec<u32>; 3] = Default::default();
        let mut bin_prob: [Vec<f32>; 3] = Default::default();
        let mut neighbours: [Vec<[f32; 2]>; 3] = Default::default();
        for d in 0..3 {
            bin[d] = bytemuck::pod_collect_to_vec(&bytes[1 + 2 * d]);
            let pr = f32s(&bytes[2 + 2 * d]);
            bin_prob[d] = pr.chunks_exact(3).map(|q| q[1]).collect();
            neighbours[d] = pr.chunks_exact(3).map(|q| [q[0], q[2]]).collect();
        }
        CenetOutput {
            n: self.n,
            size: net.config.input_size,
            bins: net.config.bins,
            mask_prob,
            bin,
            bin_prob,
            neighbours,
        }
    }
}

fn five(v: Vec<Tensor>) -> [Tensor; 5] {
    v.try_into()
        .unwrap_or_else(|v: Vec<Tensor>| panic!("{} skip features, expected 5", v.len()))
}

impl Cenet {
    /// Decoder trunk outputs at the input size (one per trunk).
    fn decode(&mut self, b: &mut Batch<'_>, skips: &[Tensor; 5]) -> Result<Vec<Tensor>, NetError> {
        let rec = &mut self.rec;
        let mut outs = Vec::new();
        for trunk in &self.decoder {
            let mut y: Option<Tensor> = None;
            for (k, unit) in trunk.iter().enumerate() {
                let prev = y.as_ref().unwrap_or(&skips[4]);
                let input = if k < 4 {
                    let s = &skips[3 - k];
                    let up = rec.upsample_bilinear(b, prev, s.h, s.w)?;
                    rec.concat(b, &[&up, s])?
                } else {
                    rec.upsample_bilinear(b, prev, 2 * prev.h, 2 * prev.w)?
                };
                y = Some(unit.run(rec, b, &input, Activation::Relu, None)?);
            }
            outs.push(y.expect("five decoder stages"));
        }
        Ok(outs)
    }

    /// One submission of [`Cenet::forward`].
    fn forward_chunk(&mut self, input_nchw: &[f32], n: usize) -> Result<CenetOutput, NetError> {
        let ctx = self.ctx.clone();
        let mut b = ctx.batch("cenet forward");
        let pending = self.record_forward(&mut b, input_nchw, n)?;
        let bytes = b.submit_and_read(&pending.buffers())?;
        Ok(pending.output(self, &bytes))
    }

    /// Records one pass over `n` crops into `b` (uploading the input); its outputs are read
    /// after the submission ([`PendingOutput::output`]).
    fn record_forward(
        &mut self,
        b: &mut Batch<'_>,
        input_nchw: &[f32],
        n: usize,
    ) -> Result<PendingOutput, NetError> {
        let x = self.upload(input_nchw, n)?;
        self.rec.begin();
        let skips = self.encode(b, &x)?;
        let feats = self.decode(b, &skips)?;
        let rec = &mut self.rec;
        let mask_logits = self
            .mask_head
            .run(rec, b, &feats[0], Activation::None, None)?;
        let mask = rec.softmax(b, &mask_logits)?;
        let mut preds = Vec::new();
        for d in 0..3 {
            let f = &feats[if feats.len() == 1 { 0 } else { d + 1 }];
            preds.push(rec.bin_head(b, f, &self.bin_heads[d])?);
        }
        Ok(PendingOutput { n, mask, preds })
    }

    /// [`Cenet::forward`] of several networks (e.g. one per object of an image) in one
    /// submission with one readback: `jobs[i]` is (network, NCHW input, crops). The networks
    /// must share one GPU context. A job too large for one pass (or a first multi-crop pass,
    /// which learns the pass's largest tensor) runs alone through [`Cenet::forward`]; the
    /// outputs are the same either way.
    pub fn forward_together(
        jobs: &mut [(&mut Cenet, &[f32], usize)],
    ) -> Result<Vec<CenetOutput>, NetError> {
        let Some(ctx) = jobs.first().map(|j| j.0.ctx.clone()) else {
            return Ok(Vec::new());
        };
        let mut out: Vec<Option<CenetOutput>> = (0..jobs.len()).map(|_| None).collect();
        let mut together = Vec::new();
        for (i, (net, input, n)) in jobs.iter_mut().enumerate() {
            let one_pass = *n <= 1
                || (net.rec.peak_floats_per_image() > 0
                    && *n
                        <= net
                            .max_chunk
                            .unwrap_or_else(|| net.rec.max_batch(net.rec.peak_floats_per_image())));
            if one_pass && Arc::ptr_eq(&net.ctx, &ctx) {
                together.push(i);
            } else {
                out[i] = Some(net.forward(input, *n)?);
            }
        }
        if !together.is_empty() {
            let mut b = ctx.batch("cenet forward (several networks)");
            let mut pending = Vec::with_capacity(together.len());
            for &i in &together {
                let (net, input, n) = &mut jobs[i];
                pending.push(net.record_forward(&mut b, input, *n)?);
            }
            let buffers: Vec<_> = pending.iter().flat_map(|p| p.buffers()).collect();
            let bytes = b.submit_and_read(&buffers)?;
            for ((p, &i), bytes) in pending
                .iter()
                .zip(&together)
                .zip(bytes.chunks(PendingOutput::BUFFERS))
            {
                out[i] = Some(p.output(jobs[i].0, bytes));
            }
        }
        Ok(out.into_iter().map(|o| o.expect("every job ran")).collect())
    }

    /// As [`Cenet::forward`] but with plain 1×1 convs for every head, returning all logits
    /// (NCHW). For tests and training-side checks: `3 · bins · size²` floats per crop.
    pub fn forward_logits(
        &mut self,
        input_nchw: &[f32],
        n: usize,
    ) -> Result<CenetLogits, NetError> {
        let x = self.upload(input_nchw, n)?;
        let ctx = self.ctx.clone();
        let mut b = ctx.batch("cenet forward logits");
        self.rec.begin();
        let skips = self.encode(&mut b, &x)?;
        let feats = self.decode(&mut b, &skips)?;
        let rec = &mut self.rec;
        let mask = self
            .mask_head
            .run(rec, &mut b, &feats[0], Activation::None, None)?;
        let mut uvw = Vec::new();
        for d in 0..3 {
            let f = &feats[if feats.len() == 1 { 0 } else { d + 1 }];
            uvw.push(self.logit_heads[d].run(rec, &mut b, f, Activation::None, None)?);
        }
        b.submit();
        let mut out: [Vec<f32>; 3] = Default::default();
        for (d, t) in uvw.iter().enumerate() {
            out[d] = t.read_nchw(&ctx)?;
        }
        Ok(CenetLogits {
            n,
            size: self.config.input_size,
            mask: mask.read_nchw(&ctx)?,
            uvw: out,
        })
    }

    /// The five encoder skip features (strides 2, 4, 8, 16, 32) as NCHW data with their
    /// `[n, c, h, w]` shapes.
    pub fn features(&mut self, input_nchw: &[f32], n: usize) -> Result<Vec<Feature>, NetError> {
        let x = self.upload(input_nchw, n)?;
        let ctx = self.ctx.clone();
        let mut b = ctx.batch("cenet features");
        self.rec.begin();
        let skips = self.encode(&mut b, &x)?;
        b.submit();
        skips
            .iter()
            .map(|t| Ok((t.read_nchw(&ctx)?, [t.n, t.c, t.h, t.w])))
            .collect()
    }
}
