//! Backward of the shape-preserving and resampling ops: activations, max pool, bilinear
//! resize, channel slices (concatenation), and in-place gradient accumulation.
//!
//! Every kernel gathers (one output element per invocation, fixed loop order): no atomics, so
//! results are bit for bit reproducible.
use dpod_gpu::Batch;

use crate::error::shape_err;
use crate::recorder::{max_pool_output, p16, quad_twin, u};
use crate::{Activation, Recorder, Result, Tensor};

impl Recorder {
    /// `dx = dy * act'(y)` from the activation's *output* `y` (ReLU: y > 0; ReLU6: 0 < y < 6;
    /// None: dy).
    pub fn activation_backward(
        &mut self,
        b: &mut Batch<'_>,
        y: &Tensor,
        dy: &Tensor,
        act: Activation,
    ) -> Result<Tensor> {
        if y.shape() != dy.shape() {
            return Err(shape_err(format!(
                "activation backward: output {:?} and its gradient {:?} differ",
                y.shape(),
                dy.shape()
            )));
        }
        let dx = self.tensor(y.shape())?;
        let bufs = [y.into(), dy.into(), (&dx).into()];
        let (shader, n) = quad_twin(
            y.len().is_multiple_of(4),
            "nn/grad/elem_act_backward.wgsl",
            "nn/grad/elem_act_backward_v4.wgsl",
            y.len(),
        );
        self.dispatch_1d(b, shader, &bufs, &p16(&[u(n), act.code()]), n)?;
        Ok(dx)
    }

    /// Channels `[c_offset, c_offset + c)` of `x` as a new tensor (backward of concatenation).
    pub fn slice_channels(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        c_offset: usize,
        c: usize,
    ) -> Result<Tensor> {
        if c_offset + c > x.c {
            return Err(shape_err(format!(
                "channel slice [{c_offset}, {}) of {:?}",
                c_offset + c,
                x.shape()
            )));
        }
        let out = self.tensor([x.n, x.h, x.w, c])?;
        let bufs = [x.into(), (&out).into()];
        if [c, x.c, c_offset].iter().all(|v| v.is_multiple_of(4)) {
            // Channel quads: the same copies, a quarter of the invocations.
            let p = p16(&[u(x.pixels()), u(c / 4), u(x.c / 4), u(c_offset / 4)]);
            self.dispatch_1d(b, "nn/grad/elem_slice_v4.wgsl", &bufs, &p, out.len() / 4)?;
        } else {
            let p = p16(&[u(x.pixels()), u(c), u(x.c), u(c_offset)]);
            self.dispatch_1d(b, "nn/grad/elem_slice.wgsl", &bufs, &p, out.len())?;
        }
        Ok(out)
    }

    /// dL/dx of [`Recorder::max_pool`]`(x, kernel, stride, pad)`: each window's gradient goes to
    /// the element the forward picked (the first maximum in row-major window order).
    pub fn max_pool_backward(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        dy: &Tensor,
        kernel: usize,
        stride: usize,
        pad: usize,
    ) -> Result<Tensor> {
        let (oh, ow) = max_pool_output(x, kernel, stride, pad, "max pool backward")?;
        if dy.shape() != [x.n, oh, ow, x.c] {
            return Err(shape_err(format!(
                "max pool backward: gradient {:?} is not the output shape [{}, {oh}, {ow}, {}] \
                 of k {kernel} s {stride} p {pad} on {:?}",
                dy.shape(),
                x.n,
                x.c,
                x.shape()
            )));
        }
        let dx = self.tensor(x.shape())?;
        let total = x.len();
        let p = p16(&[
            u(x.n),
            u(x.h),
            u(x.w),
            u(x.c),
            u(oh),
            u(ow),
            u(kernel),
            u(stride),
            u(pad),
            u(total),
        ]);
        self.dispatch_1d(
            b,
            "nn/grad/elem_maxpool_backward.wgsl",
            &[x.into(), dy.into(), (&dx).into()],
            &p,
            total,
        )?;
        Ok(dx)
    }

    /// dL/dx of [`Recorder::upsample_bilinear`] from an input of `(h, w)` to `dy`'s size.
    pub fn upsample_bilinear_backward(
        &mut self,
        b: &mut Batch<'_>,
        dy: &Tensor,
        h: usize,
        w: usize,
    ) -> Result<Tensor> {
        if h == 0 || w == 0 || dy.h == 0 || dy.w == 0 {
            return Err(shape_err(format!(
                "bilinear resize backward from ({h}, {w}) to {:?}: empty",
                dy.shape()
            )));
        }
        let dx = self.tensor([dy.n, h, w, dy.c])?;
        // Four channels per invocation where they divide: the index and weight arithmetic,
        // most of the kernel's work, is shared by the quad.
        let (shader, n) = quad_twin(
            dy.c.is_multiple_of(4),
            "nn/grad/elem_upsample_backward.wgsl",
            "nn/grad/elem_upsample_backward_v4.wgsl",
            dx.len(),
        );
        let p = p16(&[u(dy.n), u(h), u(w), u(dy.c), u(dy.h), u(dy.w), u(n)]);
        self.dispatch_1d(b, shader, &[dy.into(), (&dx).into()], &p, n)?;
        Ok(dx)
    }

    /// `acc += x` in place (same shapes): gradients of a tensor used twice.
    pub fn add_assign(&mut self, b: &mut Batch<'_>, acc: &Tensor, x: &Tensor) -> Result<()> {
        if acc.shape() != x.shape() {
            return Err(shape_err(format!(
                "add_assign of {:?} into {:?}",
                x.shape(),
                acc.shape()
            )));
        }
        if acc.buffer().buffer() == x.buffer().buffer() {
            return Err(shape_err(
                "add_assign of a tensor into itself (the buffers alias)",
            ));
        }
        let (shader, n) = quad_twin(
            x.len().is_multiple_of(4),
            "nn/grad/elem_add_assign.wgsl",
            "nn/grad/elem_add_assign_v4.wgsl",
            x.len(),
        );
        self.dispatch_1d(b, shader, &[acc.into(), x.into()], &p16(&[u(n)]), n)
    }
}
