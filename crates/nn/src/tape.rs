//! A tiny tape for training: forward ops record what their backward needs, and
//! [`Tape::backward`] walks them in reverse, accumulating the gradient of every value that
//! needs one and the parameter gradients of every trainable layer in [`Params`].
//!
//! Values are arena tensors of one [`Recorder`] pass: a training step is `rec.begin()`, the
//! forward ops, the losses, [`Tape::backward`] and [`Params::adam_step`], all recorded into one
//! [`Batch`]. The same network records the same sequence every step, so the arena reuses its
//! buffers and a step allocates nothing.
use dpod_gpu::{Batch, GpuBuffer, GpuContext};

use crate::error::shape_err;
use crate::{
    Activation, AdamConfig, AdamState, BatchNorm, Conv2d, InstanceNorm, NormStats, Recorder,
    Result, Tensor,
};

/// A value on the tape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Var(usize);

/// A convolution in [`Params`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvId(pub usize);

/// A batch norm in [`Params`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BatchNormId(pub usize);

/// An instance norm in [`Params`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InstanceNormId(pub usize);

/// Adam moments by parameter name: `(name, m, v)` in the layers' GPU layout.
pub type AdamMoments = Vec<(String, Vec<f32>, Vec<f32>)>;

/// One trainable tensor: value, gradient and Adam moments.
pub struct Param {
    pub name: String,
    /// The buffer the layer reads (updated in place by the optimiser).
    value: GpuBuffer<f32>,
    pub grad: GpuBuffer<f32>,
    pub adam: AdamState,
}

impl Param {
    fn new(ctx: &GpuContext, name: String, value: &GpuBuffer<f32>) -> Result<Self> {
        let n = value.len();
        // The layer owns the value buffer; the optimiser writes through a handle to the same
        // wgpu buffer.
        Ok(Self {
            value: value.alias(),
            grad: GpuBuffer::zeros(ctx, &format!("{name} grad"), &[n])?,
            adam: AdamState::zeros(ctx, n)?,
            name,
        })
    }

    pub fn len(&self) -> usize {
        self.value.len()
    }

    pub fn is_empty(&self) -> bool {
        self.value.is_empty()
    }
}

/// A convolution with its trainable weight (and bias, for the heads).
pub struct TrainConv {
    pub conv: Conv2d,
    pub weight: Param,
    pub bias: Option<Param>,
    /// No parameter gradients, no updates (the input gradient still flows when needed).
    pub frozen: bool,
}

pub struct TrainBatchNorm {
    pub bn: BatchNorm,
    /// gamma, beta.
    pub params: [Param; 2],
    pub frozen: bool,
}

pub struct TrainInstanceNorm {
    pub norm: InstanceNorm,
    pub params: [Param; 2],
    pub frozen: bool,
}

/// The trainable layers of a network.
#[derive(Default)]
pub struct Params {
    pub convs: Vec<TrainConv>,
    pub batch_norms: Vec<TrainBatchNorm>,
    pub instance_norms: Vec<TrainInstanceNorm>,
}

impl Params {
    /// Adds a convolution built with [`Conv2d::trainable`]; `train_bias` makes its bias a
    /// parameter (else it stays as built, e.g. zeros before a norm).
    pub fn add_conv(
        &mut self,
        ctx: &GpuContext,
        name: &str,
        mut conv: Conv2d,
        train_bias: bool,
    ) -> Result<ConvId> {
        // The optimiser updates the weight buffer in place: textures copied from it go stale.
        conv.weights_change = true;
        let weight = Param::new(ctx, format!("{name}.weight"), conv.weight_buffer())?;
        let bias = if train_bias {
            Some(Param::new(ctx, format!("{name}.bias"), conv.bias_buffer())?)
        } else {
            None
        };
        self.convs.push(TrainConv {
            conv,
            weight,
            bias,
            frozen: false,
        });
        Ok(ConvId(self.convs.len() - 1))
    }

    pub fn add_batch_norm(
        &mut self,
        ctx: &GpuContext,
        name: &str,
        bn: BatchNorm,
    ) -> Result<BatchNormId> {
        let [g, b] = bn.params();
        let params = [
            Param::new(ctx, format!("{name}.weight"), g)?,
            Param::new(ctx, format!("{name}.bias"), b)?,
        ];
        self.batch_norms.push(TrainBatchNorm {
            bn,
            params,
            frozen: false,
        });
        Ok(BatchNormId(self.batch_norms.len() - 1))
    }

    pub fn add_instance_norm(
        &mut self,
        ctx: &GpuContext,
        name: &str,
        norm: InstanceNorm,
    ) -> Result<InstanceNormId> {
        let [g, b] = norm.params();
        let params = [
            Param::new(ctx, format!("{name}.weight"), g)?,
            Param::new(ctx, format!("{name}.bias"), b)?,
        ];
        self.instance_norms.push(TrainInstanceNorm {
            norm,
            params,
            frozen: false,
        });
        Ok(InstanceNormId(self.instance_norms.len() - 1))
    }

    /// Every parameter with whether it is frozen, in a fixed order (convs, batch norms,
    /// instance norms).
    pub fn all(&self) -> Vec<(&Param, bool)> {
        let mut v = Vec::new();
        for c in &self.convs {
            v.push((&c.weight, c.frozen));
            if let Some(b) = &c.bias {
                v.push((b, c.frozen));
            }
        }
        for n in &self.batch_norms {
            v.extend(n.params.iter().map(|p| (p, n.frozen)));
        }
        for n in &self.instance_norms {
            v.extend(n.params.iter().map(|p| (p, n.frozen)));
        }
        v
    }

    /// Number of trainable (not frozen) scalars.
    pub fn trainable_count(&self) -> usize {
        self.all()
            .iter()
            .filter(|(_, f)| !f)
            .map(|(p, _)| p.len())
            .sum()
    }

    /// Adam moments `(name, m, v)` of every parameter in [`Params::all`]'s order (checkpoints;
    /// waits for the GPU).
    pub fn optimizer_state(&self, ctx: &GpuContext) -> Result<AdamMoments> {
        self.all()
            .into_iter()
            .map(|(p, _)| {
                let (m, v) = p.adam.read(ctx)?;
                Ok((p.name.clone(), m, v))
            })
            .collect()
    }

    /// Restores moments saved by [`Params::optimizer_state`]: every parameter must be present
    /// by name with its length (else an error naming it).
    pub fn set_optimizer_state(
        &mut self,
        ctx: &GpuContext,
        state: &[(String, Vec<f32>, Vec<f32>)],
    ) -> Result<()> {
        let by_name: std::collections::HashMap<&str, (&Vec<f32>, &Vec<f32>)> =
            state.iter().map(|(n, m, v)| (n.as_str(), (m, v))).collect();
        let set = |p: &mut Param| -> Result<()> {
            let (m, v) = by_name
                .get(p.name.as_str())
                .ok_or_else(|| shape_err(format!("optimiser state lacks {:?}", p.name)))?;
            if m.len() != p.len() || v.len() != p.len() {
                return Err(shape_err(format!(
                    "optimiser state of {:?} has {} values, the parameter {}",
                    p.name,
                    m.len(),
                    p.len()
                )));
            }
            p.adam = AdamState::from_vecs(ctx, m, v)?;
            Ok(())
        };
        for c in &mut self.convs {
            set(&mut c.weight)?;
            if let Some(b) = &mut c.bias {
                set(b)?;
            }
        }
        for n in &mut self.batch_norms {
            for p in &mut n.params {
                set(p)?;
            }
        }
        for n in &mut self.instance_norms {
            for p in &mut n.params {
                set(p)?;
            }
        }
        Ok(())
    }

    /// Zeroes every gradient (start of a step).
    pub fn zero_grads(&self, b: &mut Batch<'_>) {
        for (p, frozen) in self.all() {
            if !frozen {
                b.clear(&p.grad);
            }
        }
    }

    /// One Adam update of every trainable parameter (`step` is 1-based).
    pub fn adam_step(
        &self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        cfg: &AdamConfig,
        lr: f32,
        step: u64,
    ) -> Result<()> {
        for (p, frozen) in self.all() {
            if !frozen {
                rec.adam_step(b, &p.value, &p.grad, &p.adam, cfg, lr, step)?;
            }
        }
        Ok(())
    }
}

enum Op {
    Input,
    Conv {
        x: Var,
        id: ConvId,
    },
    /// `act(bn(x))` (`act` None: the norm alone).
    BatchNorm {
        x: Var,
        id: BatchNormId,
        stats: NormStats,
        act: Activation,
    },
    InstanceNorm {
        x: Var,
        id: InstanceNormId,
        stats: NormStats,
        act: Activation,
    },
    Act {
        x: Var,
        act: Activation,
    },
    Add {
        a: Var,
        b: Var,
    },
    MaxPool {
        x: Var,
        k: usize,
        s: usize,
        p: usize,
    },
    Upsample {
        x: Var,
    },
    Concat {
        parts: Vec<Var>,
    },
}

/// The values and ops of one forward pass (see the module docs).
#[derive(Default)]
pub struct Tape {
    vals: Vec<Tensor>,
    ops: Vec<Op>,
    /// Whether a value's gradient is needed (it depends on a trainable parameter path).
    needs: Vec<bool>,
}

impl Tape {
    pub fn new() -> Self {
        Self::default()
    }

    fn push(&mut self, t: Tensor, op: Op, needs: bool) -> Var {
        self.vals.push(t);
        self.ops.push(op);
        self.needs.push(needs);
        Var(self.vals.len() - 1)
    }

    /// A value with no gradient (the network input).
    pub fn input(&mut self, t: Tensor) -> Var {
        self.push(t, Op::Input, false)
    }

    pub fn get(&self, v: Var) -> &Tensor {
        &self.vals[v.0]
    }

    /// `conv(x)` (bias included, nothing fused).
    pub fn conv(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        params: &Params,
        id: ConvId,
        x: Var,
    ) -> Result<Var> {
        let c = &params.convs[id.0];
        let y = rec.conv2d(b, self.get(x), &c.conv, Activation::None, None)?;
        let needs = self.needs[x.0] || !c.frozen;
        Ok(self.push(y, Op::Conv { x, id }, needs))
    }

    /// Batch norm in training mode (batch statistics, running averages updated).
    pub fn batch_norm(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        params: &Params,
        id: BatchNormId,
        x: Var,
    ) -> Result<Var> {
        self.batch_norm_act(rec, b, params, id, x, Activation::None)
    }

    /// `act(batch_norm(x))` in one pass over the tensor (the same values as
    /// [`Tape::batch_norm`] then [`Tape::act`], one tensor and one kernel less).
    pub fn batch_norm_act(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        params: &Params,
        id: BatchNormId,
        x: Var,
        act: Activation,
    ) -> Result<Var> {
        let n = &params.batch_norms[id.0];
        let (y, stats) = rec.batch_norm_act_train(b, self.get(x), &n.bn, act)?;
        let needs = self.needs[x.0] || !n.frozen;
        Ok(self.push(y, Op::BatchNorm { x, id, stats, act }, needs))
    }

    pub fn instance_norm(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        params: &Params,
        id: InstanceNormId,
        x: Var,
    ) -> Result<Var> {
        self.instance_norm_act(rec, b, params, id, x, Activation::None)
    }

    /// `act(instance_norm(x))` in one pass (as [`Tape::batch_norm_act`]).
    pub fn instance_norm_act(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        params: &Params,
        id: InstanceNormId,
        x: Var,
        act: Activation,
    ) -> Result<Var> {
        let n = &params.instance_norms[id.0];
        let (y, stats) = rec.instance_norm_act_train(b, self.get(x), &n.norm, act)?;
        let needs = self.needs[x.0] || !n.frozen;
        Ok(self.push(y, Op::InstanceNorm { x, id, stats, act }, needs))
    }

    /// `act(x)`; `Activation::None` returns `x` itself.
    pub fn act(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        x: Var,
        act: Activation,
    ) -> Result<Var> {
        if act == Activation::None {
            return Ok(x);
        }
        let y = rec.activation(b, self.get(x), act)?;
        let needs = self.needs[x.0];
        Ok(self.push(y, Op::Act { x, act }, needs))
    }

    pub fn add(&mut self, rec: &mut Recorder, b: &mut Batch<'_>, a: Var, c: Var) -> Result<Var> {
        let y = rec.add(b, self.get(a), self.get(c), Activation::None)?;
        let needs = self.needs[a.0] || self.needs[c.0];
        Ok(self.push(y, Op::Add { a, b: c }, needs))
    }

    pub fn max_pool(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        x: Var,
        k: usize,
        s: usize,
        p: usize,
    ) -> Result<Var> {
        let y = rec.max_pool(b, self.get(x), k, s, p)?;
        let needs = self.needs[x.0];
        Ok(self.push(y, Op::MaxPool { x, k, s, p }, needs))
    }

    pub fn upsample(
        &mut self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        x: Var,
        oh: usize,
        ow: usize,
    ) -> Result<Var> {
        let y = rec.upsample_bilinear(b, self.get(x), oh, ow)?;
        let needs = self.needs[x.0];
        Ok(self.push(y, Op::Upsample { x }, needs))
    }

    pub fn concat(&mut self, rec: &mut Recorder, b: &mut Batch<'_>, parts: &[Var]) -> Result<Var> {
        let ts: Vec<&Tensor> = parts.iter().map(|v| self.get(*v)).collect();
        let y = rec.concat(b, &ts)?;
        let needs = parts.iter().any(|v| self.needs[v.0]);
        Ok(self.push(
            y,
            Op::Concat {
                parts: parts.to_vec(),
            },
            needs,
        ))
    }

    /// Backpropagates the gradients `seeds` (dL/dv for some values, e.g. the heads' logits)
    /// through every recorded op, adding parameter gradients into `params` (zero them first:
    /// [`Params::zero_grads`]).
    pub fn backward(
        &self,
        rec: &mut Recorder,
        b: &mut Batch<'_>,
        params: &Params,
        seeds: Vec<(Var, Tensor)>,
    ) -> Result<()> {
        let mut grads: Vec<Option<Tensor>> = (0..self.vals.len()).map(|_| None).collect();
        for (v, g) in seeds {
            if g.shape() != self.get(v).shape() {
                return Err(shape_err(format!(
                    "gradient {:?} for a value of {:?}",
                    g.shape(),
                    self.get(v).shape()
                )));
            }
            accumulate(rec, b, &mut grads, v, g)?;
        }
        for i in (0..self.ops.len()).rev() {
            let Some(g) = grads[i].take() else { continue };
            let needs = |v: &Var| self.needs[v.0];
            match &self.ops[i] {
                Op::Input => {}
                Op::Conv { x, id } => {
                    let c = &params.convs[id.0];
                    if !c.frozen {
                        let gb = c.bias.as_ref().map(|p| &p.grad);
                        rec.conv2d_backward_params(
                            b,
                            self.get(*x),
                            &g,
                            &c.conv,
                            &c.weight.grad,
                            gb,
                        )?;
                    }
                    if needs(x) {
                        let dx = rec.conv2d_backward_input(b, &g, &c.conv, self.get(*x).shape())?;
                        accumulate(rec, b, &mut grads, *x, dx)?;
                    }
                }
                Op::BatchNorm { x, id, stats, act } => {
                    let n = &params.batch_norms[id.0];
                    // Through the activation first, from its output (this op's value).
                    let g = if *act == Activation::None {
                        g
                    } else {
                        rec.activation_backward(b, &self.vals[i], &g, *act)?
                    };
                    // The input gradient needs the same reductions as the parameter ones, so
                    // a frozen norm still computes them (into its unused gradient buffers).
                    let dx = rec.batch_norm_backward(
                        b,
                        self.get(*x),
                        &g,
                        stats,
                        &n.bn,
                        &n.params[0].grad,
                        &n.params[1].grad,
                    )?;
                    if needs(x) {
                        accumulate(rec, b, &mut grads, *x, dx)?;
                    }
                }
                Op::InstanceNorm { x, id, stats, act } => {
                    let n = &params.instance_norms[id.0];
                    let g = if *act == Activation::None {
                        g
                    } else {
                        rec.activation_backward(b, &self.vals[i], &g, *act)?
                    };
                    let dx = rec.instance_norm_backward(
                        b,
                        self.get(*x),
                        &g,
                        stats,
                        &n.norm,
                        &n.params[0].grad,
                        &n.params[1].grad,
                    )?;
                    if needs(x) {
                        accumulate(rec, b, &mut grads, *x, dx)?;
                    }
                }
                Op::Act { x, act } => {
                    if needs(x) {
                        let dx = rec.activation_backward(b, &self.vals[i], &g, *act)?;
                        accumulate(rec, b, &mut grads, *x, dx)?;
                    }
                }
                Op::Add { a, b: c } => {
                    if needs(c) {
                        let copy = rec.tensor(g.shape())?;
                        b.copy(g.buffer(), copy.buffer())?;
                        accumulate(rec, b, &mut grads, *c, copy)?;
                    }
                    if needs(a) {
                        accumulate(rec, b, &mut grads, *a, g)?;
                    }
                }
                Op::MaxPool { x, k, s, p } => {
                    if needs(x) {
                        let dx = rec.max_pool_backward(b, self.get(*x), &g, *k, *s, *p)?;
                        accumulate(rec, b, &mut grads, *x, dx)?;
                    }
                }
                Op::Upsample { x } => {
                    if needs(x) {
                        let t = self.get(*x);
                        let dx = rec.upsample_bilinear_backward(b, &g, t.h, t.w)?;
                        accumulate(rec, b, &mut grads, *x, dx)?;
                    }
                }
                Op::Concat { parts } => {
                    let mut off = 0;
                    for v in parts {
                        let c = self.get(*v).c;
                        if needs(v) {
                            let dx = rec.slice_channels(b, &g, off, c)?;
                            accumulate(rec, b, &mut grads, *v, dx)?;
                        }
                        off += c;
                    }
                }
            }
        }
        Ok(())
    }
}

fn accumulate(
    rec: &mut Recorder,
    b: &mut Batch<'_>,
    grads: &mut [Option<Tensor>],
    v: Var,
    g: Tensor,
) -> Result<()> {
    match &grads[v.0] {
        Some(acc) => rec.add_assign(b, acc, &g),
        None => {
            grads[v.0] = Some(g);
            Ok(())
        }
    }
}
