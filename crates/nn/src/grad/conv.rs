//! Convolution backward: dX (a transposed convolution of dY) and dW / db (reductions over
//! output pixels), for dense, depthwise and any grouped convolution.
//!
//! Kernels (`shaders/nn/grad/conv_*.wgsl`): dense dX is a register-tiled transposed implicit
//! GEMM (4 input pixels of one stride residue class x 8 input channels per invocation, weights
//! first transposed to `[KH][KW][Cout][Cin padded to 8]`); dense dW tiles 4 input x 8 output
//! channels of one tap per invocation. Parameter gradients are summed per chunk of dy rows
//! into a scratch buffer, then the chunks are added in order into the caller's buffer: no
//! atomics, bit-identical from run to run.
use dpod_gpu::{Batch, GpuBuffer, GpuContext};

use crate::error::shape_err;
use crate::recorder::{p16, quad_twin, u, ConvParams};
use crate::{Conv2d, ConvKind, ConvSpec, Recorder, Result, Tensor};

/// Most bytes of one chunked partial-sum scratch buffer (lavapipe binds at most 128 MiB).
const PARTIAL_BYTES: usize = 32 << 20;
/// Parameter-gradient invocations aimed for when choosing the chunk count (GPUs).
const TARGET_INVOCATIONS: usize = 8192;
/// The same on CPU adapters (lavapipe).
const CPU_TARGET_INVOCATIONS: usize = 2048;
/// Below this many (tap, ci octet) rows the texture dW kernel runs 8-invocation workgroups.
const SMALL_WGRAD_TILES: usize = 48;

#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct GradParams {
    v: [u32; 32],
}

/// Indices into [`GradParams`] (see `GradConvParams` in `conv_grad_common.wgsl`).
const NCHUNK: usize = 20;
const ROWS: usize = 21;
const TILES: usize = 22;
const NB: usize = 23;
const NBY: usize = 24;
const WLEN: usize = 25;
const TOTAL: usize = 26;
const CINP: usize = 19;
const FLIP: usize = 27;

fn geometry(layer: &Conv2d, x_shape: [usize; 4], oh: usize, ow: usize) -> GradParams {
    let s = &layer.spec;
    let g = s.groups;
    let [n, h, w, cin] = x_shape;
    let vals = [
        n,
        h,
        w,
        cin,
        oh,
        ow,
        layer.cout,
        layer.cout_pad,
        layer.kh,
        layer.kw,
        s.stride[0],
        s.stride[1],
        s.pad[0],
        s.pad[2],
        s.dilation[0],
        s.dilation[1],
        g,
        layer.cin / g,
        layer.cout / g,
        layer.cin.next_multiple_of(8),
    ];
    let mut p = GradParams::default();
    for (d, v) in p.v.iter_mut().zip(vals) {
        *d = u(v);
    }
    p
}

/// The kind `trainable` picks for a layer of `groups` with `cin` and `cout` channels.
fn trainable_kind(groups: usize, cin: usize, cout: usize) -> ConvKind {
    if groups == 1 {
        ConvKind::GemmStorage
    } else if groups == cin && groups == cout && cin.is_multiple_of(4) {
        ConvKind::Depthwise
    } else {
        ConvKind::Direct
    }
}

impl Conv2d {
    /// A layer for training: weights in one storage buffer that the optimiser updates in place
    /// (kind GemmStorage for groups = 1, Depthwise or Direct otherwise; never the uniform-window
    /// copy, which would go stale). `spec.kind` None picks as described.
    pub fn trainable(
        ctx: &GpuContext,
        weight_oihw: &[f32],
        bias: Option<&[f32]>,
        shape: [usize; 4],
        spec: ConvSpec,
    ) -> Result<Self> {
        if spec.kind == Some(ConvKind::Gemm) {
            return Err(shape_err(
                "a trainable conv cannot use the uniform-window Gemm kind (use GemmStorage)",
            ));
        }
        let cin = shape[1] * spec.groups;
        let kind = spec
            .kind
            .unwrap_or_else(|| trainable_kind(spec.groups, cin, shape[0]));
        let mut layer = Self::with_spec(
            ctx,
            weight_oihw,
            bias,
            shape,
            ConvSpec {
                kind: Some(kind),
                ..spec
            },
        )?;
        layer.spec.kind = spec.kind;
        layer.weights_change = true;
        debug_assert!(layer.weight_ubo.is_none());
        Ok(layer)
    }

    /// The packed weights the kernels read (layout of `self.kind`, see [`Conv2d::with_spec`]);
    /// gradients from [`Recorder::conv2d_backward_params`] use the same layout and length,
    /// padding entries get zero gradient.
    pub fn weight_buffer(&self) -> &GpuBuffer<f32> {
        &self.weight
    }

    /// The (possibly padded) bias the kernels read.
    pub fn bias_buffer(&self) -> &GpuBuffer<f32> {
        &self.bias
    }

    /// Reads the current weights back as OIHW `[cout, cin / groups, kh, kw]` and the bias
    /// `[cout]` (waits for submitted work).
    pub fn read_params(&self, ctx: &GpuContext) -> Result<(Vec<f32>, Vec<f32>)> {
        let packed = self.weight.read(ctx)?;
        let mut bias = self.bias.read(ctx)?;
        bias.truncate(self.cout);
        let (cout, kh, kw) = (self.cout, self.kh, self.kw);
        let cin_g = self.cin / self.spec.groups;
        let mut w = vec![0.0; cout * cin_g * kh * kw];
        for o in 0..cout {
            for i in 0..cin_g {
                for y in 0..kh {
                    for x in 0..kw {
                        let src = match self.kind {
                            ConvKind::Gemm | ConvKind::GemmStorage => {
                                ((y * kw + x) * self.cin + i) * self.cout_pad + o
                            }
                            ConvKind::Depthwise => (y * kw + x) * cout + o,
                            ConvKind::Direct => ((o * kh + y) * kw + x) * cin_g + i,
                        };
                        w[((o * cin_g + i) * kh + y) * kw + x] = packed[src];
                    }
                }
            }
        }
        Ok((w, bias))
    }
}

impl Recorder {
    /// Checks `x_shape` and `dy` against `layer`; returns the output size.
    fn check_backward(layer: &Conv2d, x_shape: [usize; 4], dy: &Tensor) -> Result<(usize, usize)> {
        if x_shape[3] != layer.cin {
            return Err(shape_err(format!(
                "conv backward: input {x_shape:?} has {} channels, the layer {}",
                x_shape[3], layer.cin
            )));
        }
        let (oh, ow) = layer.output_size(x_shape[1], x_shape[2])?;
        let want = [x_shape[0], oh, ow, layer.cout];
        if dy.shape() != want {
            return Err(shape_err(format!(
                "conv backward: dy {:?} is not the output shape {want:?} of input {x_shape:?}",
                dy.shape()
            )));
        }
        Ok((oh, ow))
    }

    fn dispatch_grad(
        &self,
        b: &mut Batch<'_>,
        shader: &str,
        bufs: &[&GpuBuffer<f32>],
        params: &GradParams,
        grid: [u32; 3],
    ) -> Result<()> {
        let ub = self.uniform(params);
        let mut res: Vec<_> = bufs.iter().map(|r| r.binding()).collect();
        res.push(ub.binding());
        b.dispatch(shader, "main", &res, grid)?;
        Ok(())
    }

    /// dL/dx of `y = conv(x)` (bias, no activation or residual: training records those as
    /// separate ops) from `dy` `[n, oh, ow, cout]`; `x_shape` is the forward input's shape.
    pub fn conv2d_backward_input(
        &mut self,
        b: &mut Batch<'_>,
        dy: &Tensor,
        layer: &Conv2d,
        x_shape: [usize; 4],
    ) -> Result<Tensor> {
        let (oh, ow) = Self::check_backward(layer, x_shape, dy)?;
        let dx = self.tensor(x_shape)?;
        let [n, h, w, cin] = x_shape;
        if dx.is_empty() {
            return Ok(dx);
        }
        if dy.is_empty() {
            // No output pixel: the gradient is zero.
            b.clear(dx.buffer());
            return Ok(dx);
        }
        self.count_conv_flops(layer.flops(n, h, w));
        let mut p = geometry(layer, x_shape, oh, ow);
        let s = &layer.spec;
        if self.dx_as_texture_conv(b, dy, layer, &dx, &p)?
            || self.dx_as_texture_dw3(b, dy, layer, &dx)?
        {
            return Ok(dx);
        }
        match layer.kind {
            ConvKind::Gemm | ConvKind::GemmStorage => {
                let cinp = cin.next_multiple_of(8);
                let wt_t = self.f32_buffer(&[layer.kh * layer.kw * layer.cout * cinp])?;
                self.transpose_weights(b, layer, &wt_t, &mut p)?;
                let [sh, sw] = s.stride;
                let nb = w.div_ceil(sw).div_ceil(4);
                let nby = h.div_ceil(sh);
                let blocks = n * sh * nby * sw * nb;
                p.v[NB] = u(nb);
                p.v[NBY] = u(nby);
                p.v[TOTAL] = u(blocks);
                let g = self.ctx().grid_1d(blocks as u64, 64);
                let shader = if layer.cout.is_multiple_of(4) {
                    "nn/grad/conv_dx_dense_v4.wgsl"
                } else {
                    "nn/grad/conv_dx_dense_s.wgsl"
                };
                let grid = [g[0], g[1], u(cinp / 8)];
                self.dispatch_grad(b, shader, &[dy.buffer(), &wt_t, dx.buffer()], &p, grid)?;
            }
            ConvKind::Depthwise => {
                let pixels = n * h * w;
                p.v[TOTAL] = u(pixels);
                let g = self.ctx().grid_1d(pixels as u64, 64);
                self.dispatch_grad(
                    b,
                    "nn/grad/conv_dx_depthwise.wgsl",
                    &[dy.buffer(), &layer.weight, dx.buffer()],
                    &p,
                    [g[0], g[1], u(cin / 4)],
                )?;
            }
            ConvKind::Direct => {
                let total = dx.len();
                p.v[TOTAL] = u(total);
                let grid = self.ctx().grid_1d(total as u64, 64);
                self.dispatch_grad(
                    b,
                    "nn/grad/conv_dx_direct.wgsl",
                    &[dy.buffer(), &layer.weight, dx.buffer()],
                    &p,
                    grid,
                )?;
            }
        }
        Ok(dx)
    }

    /// dX of a dense stride-1 convolution as a convolution of `dy` with the rotated, transposed
    /// kernel, run by the texture GEMM kernel (`nn/conv_gemm_tex.wgsl`): dx[iy, ix, ci] =
    /// sum over taps and co of dy[iy - ph' + ky dh, ix - pw' + kx dw, co] W[KH-1-ky][KW-1-kx][ci][co]
    /// with ph' = dh (KH - 1) - pad_top, pw' = dw (KW - 1) - pad_left. Returns false (nothing
    /// recorded) where it does not apply: another kind or stride, Cout % 8 != 0, padding beyond
    /// the dilated kernel, or the texture kernel unavailable.
    fn dx_as_texture_conv(
        &mut self,
        b: &mut Batch<'_>,
        dy: &Tensor,
        layer: &Conv2d,
        dx: &Tensor,
        geom: &GradParams,
    ) -> Result<bool> {
        let s = &layer.spec;
        let (eh, ew) = (
            s.dilation[0] * (layer.kh - 1),
            s.dilation[1] * (layer.kw - 1),
        );
        let k = layer.kh * layer.kw * layer.cout;
        let cinp = layer.cin.next_multiple_of(16);
        let max = self.ctx().limits.max_texture_dimension_2d as usize;
        let applies = matches!(layer.kind, ConvKind::Gemm | ConvKind::GemmStorage)
            && s.stride == [1, 1]
            && s.pad[0] <= eh
            && s.pad[2] <= ew
            && k <= max
            && cinp / 4 <= max
            && self.texture_input_fits(dy);
        if !applies {
            return Ok(false);
        }
        let wt_t = self.f32_buffer(&[k * cinp])?;
        let mut p = *geom;
        p.v[CINP] = u(cinp);
        p.v[FLIP] = 1;
        self.transpose_weights(b, layer, &wt_t, &mut p)?;
        let wtex = self.texture(u(cinp / 4), u(k));
        b.copy_to_texture(&wt_t, &wtex, u(cinp / 4), u(k))?;
        let zero_bias = self.f32_buffer(&[cinp])?;
        b.clear(&zero_bias);
        let (n, h, w, cin, cout) = (dx.n, dx.h, dx.w, dx.c, layer.cout);
        let vals = [
            n,
            dy.h,
            dy.w,
            cout,
            h,
            w,
            cin,
            cinp,
            layer.kh,
            layer.kw,
            1,
            1,
            eh - s.pad[0],
            ew - s.pad[2],
            s.dilation[0],
            s.dilation[1],
            1,
            cout,
            cin,
            0,
            cout,
            0,
            cin,
            0,
            cin,
            0,
            0,
            n * h * w,
        ];
        let cp = ConvParams::new(vals);
        self.texture_conv_dispatch(b, dy, &wtex, &zero_bias, None, dx, &cp, cinp)?;
        Ok(true)
    }

    /// dX of a 3x3 depthwise stride-1 layer as the depthwise convolution of `dy` with the
    /// rotated kernel (`conv_dw3_s1_tex.wgsl`; padding 2 - pad). Returns false (nothing
    /// recorded) for other layers, padding over 2, or with textures off.
    fn dx_as_texture_dw3(
        &mut self,
        b: &mut Batch<'_>,
        dy: &Tensor,
        layer: &Conv2d,
        dx: &Tensor,
    ) -> Result<bool> {
        let s = &layer.spec;
        let c = layer.cout;
        let applies = layer.kind == ConvKind::Depthwise
            && layer.has_texture_weights()
            && s.stride == [1, 1]
            && s.pad[0] <= 2
            && s.pad[2] <= 2
            && self.texture_copy_fits(dy);
        if !applies {
            return Ok(false);
        }
        let wtex = self.texture(u(c / 4), 9);
        let view = wtex.create_view(&Default::default());
        let flip = self.uniform(&[u(c / 4), 0, 0, 0]);
        let grid = self.ctx().grid_1d((9 * c / 4) as u64, 64);
        b.dispatch(
            "nn/grad/dw3_flip_to_texture.wgsl",
            "main",
            &[
                layer.weight.binding(),
                dpod_gpu::wgpu::BindingResource::TextureView(&view),
                flip.binding(),
            ],
            grid,
        )?;
        let zero_bias = self.f32_buffer(&[c])?;
        b.clear(&zero_bias);
        let (n, h, w) = (dx.n, dx.h, dx.w);
        let vals = [
            n,
            dy.h,
            dy.w,
            c,
            h,
            w,
            c,
            c,
            3,
            3,
            1,
            1,
            2 - s.pad[0],
            2 - s.pad[2],
            1,
            1,
            c,
            1,
            1,
            0,
            c,
            0,
            c,
            0,
            c,
            0,
            0,
            n * h * w,
        ];
        let cp = ConvParams::new(vals);
        self.dw3_texture_dispatch(b, dy, &wtex, &zero_bias, None, dx, &cp, 1)?;
        Ok(true)
    }

    /// Records entry point `entry` of a texture weight-gradient kernel `shader` (bindings: x texture, dy texture,
    /// partial sums `[nchunk][wlen]` with `nchunk` and `wlen` from `p`, params) and adds the
    /// chunks in order into `grad_w`.
    #[allow(clippy::too_many_arguments)]
    fn wgrad_texture(
        &mut self,
        b: &mut Batch<'_>,
        shader: &str,
        entry: &str,
        x: &Tensor,
        dy: &Tensor,
        p: &GradParams,
        grid: [u32; 3],
        grad_w: &GpuBuffer<f32>,
    ) -> Result<()> {
        let nchunk = p.v[NCHUNK] as usize;
        let partial = self.f32_buffer(&[nchunk * p.v[WLEN] as usize])?;
        let xv = self.texture_copy(b, x)?;
        let dv = self.texture_copy(b, dy)?;
        let ub = self.uniform(p);
        b.dispatch(
            shader,
            entry,
            &[
                dpod_gpu::wgpu::BindingResource::TextureView(&xv),
                dpod_gpu::wgpu::BindingResource::TextureView(&dv),
                partial.binding(),
                ub.binding(),
            ],
            grid,
        )?;
        self.count_texture_dispatch();
        self.reduce_chunks(b, &partial, grad_w, nchunk)
    }

    /// Adds dL/dW into `grad_w` (same layout and length as [`Conv2d::weight_buffer`]) and,
    /// when given, dL/db into `grad_b` (length of [`Conv2d::bias_buffer`]).
    pub fn conv2d_backward_params(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        dy: &Tensor,
        layer: &Conv2d,
        grad_w: &GpuBuffer<f32>,
        grad_b: Option<&GpuBuffer<f32>>,
    ) -> Result<()> {
        let (oh, ow) = Self::check_backward(layer, x.shape(), dy)?;
        let wlen = layer.weight.len();
        if grad_w.len() != wlen {
            return Err(shape_err(format!(
                "conv backward: grad_w has {} elements, the {:?} weights {wlen}",
                grad_w.len(),
                layer.kind
            )));
        }
        if let Some(gb) = grad_b {
            if gb.len() != layer.bias.len() {
                return Err(shape_err(format!(
                    "conv backward: grad_b has {} elements, the bias {}",
                    gb.len(),
                    layer.bias.len()
                )));
            }
        }
        let rows = x.n * oh;
        if rows == 0 || ow == 0 {
            return Ok(());
        }
        self.count_conv_flops(layer.flops(x.n, x.h, x.w));
        let mut p = geometry(layer, x.shape(), oh, ow);
        let taps = layer.kh * layer.kw;
        // (The kernel's pixel arithmetic is exact below 2^24 pixels.)
        let tex = matches!(layer.kind, ConvKind::Gemm | ConvKind::GemmStorage)
            && layer.cout.is_multiple_of(16)
            && rows * ow < 1 << 24
            && self.texture_input_fits(x)
            && self.texture_input_fits(dy);
        let dw_tex = layer.kind == ConvKind::Depthwise
            && layer.has_texture_weights()
            && self.texture_copy_fits(x)
            && self.texture_copy_fits(dy);
        if dw_tex {
            // 3x3 depthwise texture kernel: one invocation per (chunk, channel quad).
            let quads = layer.cout / 4;
            let max_chunks = (PARTIAL_BYTES / 4 / wlen).max(1);
            let nchunk = self
                .target_invocations()
                .div_ceil(quads)
                .clamp(1, rows)
                .min(max_chunks);
            p.v[NCHUNK] = u(nchunk);
            p.v[ROWS] = u(rows);
            p.v[WLEN] = u(wlen);
            let g = self.ctx().grid_1d(nchunk as u64, 64);
            let shader = if layer.spec.stride[0] == 1 {
                "nn/grad/conv_wgrad_dw3_s1_tex.wgsl"
            } else {
                "nn/grad/conv_wgrad_dw3_s2_tex.wgsl"
            };
            let grid = [g[0], g[1], u(quads)];
            self.wgrad_texture(b, shader, "main", x, dy, &p, grid, grad_w)?;
        }
        if tex {
            // Texture kernel: invocations are (tap, ci octet) rows, workgroup_id.z = (chunk,
            // block of 16 output channels); chunks are ranges of the flattened dy pixels.
            // Workgroups of 8 where a 64-wide one would be mostly clamped copies.
            let tiles = taps * layer.cin / 8;
            let nblk = layer.cout_pad / 16;
            let wg = if tiles < SMALL_WGRAD_TILES { 8 } else { 64 };
            let pixels = rows * ow;
            let max_chunks = (PARTIAL_BYTES / 4 / wlen).max(1);
            let nchunk = self
                .target_invocations()
                .div_ceil(tiles.next_multiple_of(wg) * nblk)
                .clamp(1, pixels.div_ceil(8))
                .min(max_chunks)
                .min((u32::MAX as usize) / pixels)
                .min(self.ctx().limits.max_compute_workgroups_per_dimension as usize / nblk);
            p.v[NCHUNK] = u(nchunk);
            p.v[ROWS] = u(pixels);
            p.v[TILES] = u(tiles);
            p.v[WLEN] = u(wlen);
            let g = self.ctx().grid_1d(tiles as u64, wg as u32);
            let grid = [g[0], g[1], u(nchunk * nblk)];
            let entry = if wg == 8 { "main_small" } else { "main" };
            self.wgrad_texture(
                b,
                "nn/grad/conv_wgrad_tex.wgsl",
                entry,
                x,
                dy,
                &p,
                grid,
                grad_w,
            )?;
        }
        let (shader, tiles) = match layer.kind {
            ConvKind::Gemm | ConvKind::GemmStorage => {
                let xv = if layer.cin.is_multiple_of(4) {
                    "x4"
                } else {
                    "x1"
                };
                let dv = if layer.cout.is_multiple_of(4) {
                    "d4"
                } else {
                    "d1"
                };
                (
                    format!("nn/grad/conv_wgrad_dense_{xv}_{dv}.wgsl"),
                    layer.cin.div_ceil(4) * layer.cout_pad / 8,
                )
            }
            ConvKind::Depthwise => ("nn/grad/conv_wgrad_depthwise.wgsl".into(), layer.cin / 4),
            ConvKind::Direct => (
                "nn/grad/conv_wgrad_direct.wgsl".into(),
                layer.cout * (layer.cin / layer.spec.groups),
            ),
        };
        let max_chunks = (PARTIAL_BYTES / 4 / wlen).max(1);
        let nchunk = self
            .target_invocations()
            .div_ceil(tiles * taps)
            .clamp(1, rows)
            .min(max_chunks);
        p.v[NCHUNK] = u(nchunk);
        p.v[ROWS] = u(rows);
        p.v[TILES] = u(tiles);
        p.v[WLEN] = u(wlen);
        if !tex && !dw_tex {
            let partial = self.f32_buffer(&[nchunk * wlen])?;
            let g = self.ctx().grid_1d((nchunk * tiles) as u64, 64);
            self.dispatch_grad(
                b,
                &shader,
                &[x.buffer(), dy.buffer(), &partial],
                &p,
                [g[0], g[1], u(taps)],
            )?;
            self.reduce_chunks(b, &partial, grad_w, nchunk)?;
        }
        if let Some(gb) = grad_b {
            let blen = gb.len();
            // Bias: one invocation per (chunk, channel); aim for enough of them.
            let bchunk = self
                .target_invocations()
                .div_ceil(blen)
                .clamp(1, rows)
                .min((PARTIAL_BYTES / 4 / blen).max(1));
            p.v[NCHUNK] = u(bchunk);
            p.v[WLEN] = u(blen);
            let bpart = self.f32_buffer(&[bchunk * blen])?;
            let grid = self.ctx().grid_1d((bchunk * blen) as u64, 64);
            self.dispatch_grad(
                b,
                "nn/grad/conv_bgrad.wgsl",
                &[dy.buffer(), &bpart],
                &p,
                grid,
            )?;
            self.reduce_chunks(b, &bpart, gb, bchunk)?;
        }
        Ok(())
    }

    /// Parameter-gradient invocations aimed for when choosing a chunk count: a CPU adapter
    /// runs few at once (cores x SIMD lanes), and every extra chunk costs the reduction a
    /// pass over the weights (train_step bench, lavapipe: backward 860 -> 720 ms per step).
    fn target_invocations(&self) -> usize {
        if self.ctx().adapter.device_type == "Cpu" {
            CPU_TARGET_INVOCATIONS
        } else {
            TARGET_INVOCATIONS
        }
    }

    /// The dense weights in the dX kernels' layout `[KH][KW][Cout][Cinp]` into `wt_t`
    /// (`p.v[CINP]`, a multiple of 4, and `p.v[FLIP]` set by the caller; sets `p.v[TOTAL]`).
    fn transpose_weights(
        &self,
        b: &mut Batch<'_>,
        layer: &Conv2d,
        wt_t: &GpuBuffer<f32>,
        p: &mut GradParams,
    ) -> Result<()> {
        debug_assert!(p.v[CINP].is_multiple_of(4), "Cinp is a multiple of 4");
        let quads = wt_t.len() / 4;
        p.v[TOTAL] = u(quads);
        let grid = self.ctx().grid_1d(quads as u64, 64);
        self.dispatch_grad(
            b,
            "nn/grad/conv_transpose_weights.wgsl",
            &[&layer.weight, wt_t],
            p,
            grid,
        )
    }

    /// `grad[e] += Σ_c partial[c][e]` in chunk order.
    fn reduce_chunks(
        &self,
        b: &mut Batch<'_>,
        partial: &GpuBuffer<f32>,
        grad: &GpuBuffer<f32>,
        nchunk: usize,
    ) -> Result<()> {
        let len = grad.len();
        // Four elements per invocation where they divide (the same sums).
        let (shader, n) = quad_twin(
            len.is_multiple_of(4),
            "nn/grad/conv_grad_reduce.wgsl",
            "nn/grad/conv_grad_reduce_v4.wgsl",
            len,
        );
        let p = p16(&[u(n), u(nchunk)]);
        self.dispatch_1d(b, shader, &[partial.into(), grad.into()], &p, n)
    }
}
