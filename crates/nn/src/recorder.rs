//! Records layers into one [`Batch`]: a whole forward pass is one submission with no CPU
//! round-trips, intermediate tensors coming from a pooled arena.
use std::sync::Arc;

use dpod_gpu::{wgpu, Batch, BufferPool, GpuBuffer, GpuContext, UniformBuffer};

use crate::error::shape_err;
use crate::{Activation, BinHead, Conv2d, ConvKind, InstanceNorm, Result, Tensor};

/// `ConvParams` of `shaders/nn/conv_common.wgsl`.
#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct ConvParams {
    pub(crate) v: [u32; 32],
}

impl ConvParams {
    /// The first 28 fields in the order of `ConvParams` (n, h, w, cin, oh, ow, cout, cout_pad,
    /// kh, kw, sh, sw, ph, pw, dh, dw, groups, cin_g, cout_g, act, in_cstride, in_coff,
    /// out_cstride, out_coff, res_cstride, res_coff, has_res, m); the rest zero.
    pub(crate) fn new(vals: [usize; 28]) -> Self {
        let mut p = Self::default();
        for (d, v) in p.v.iter_mut().zip(vals) {
            *d = u(v);
        }
        p
    }

    /// Whether every store of the output (and every residual read) is a whole channel quad:
    /// Cout and the output's channel stride and offset multiples of 4, and the residual's
    /// where there is one. Then the `_v4` twins of the texture GEMM kernels can store
    /// vec4s (`conv_common_v4.wgsl`).
    pub(crate) fn quad_stores(&self) -> bool {
        let v = &self.v;
        let res: &[usize] = if v[CP_HAS_RES] != 0 {
            &[CP_RES_CSTRIDE, CP_RES_COFF]
        } else {
            &[]
        };
        [CP_COUT, CP_OUT_CSTRIDE, CP_OUT_COFF]
            .iter()
            .chain(res)
            .all(|&i| v[i].is_multiple_of(4))
    }
}

/// Index of `m` (output pixels) in [`ConvParams`].
pub(crate) const CP_M: usize = 27;
/// Indices of Cout, the output's and the residual's channel strides and offsets, and
/// `has_res` in [`ConvParams`].
const CP_COUT: usize = 6;
const CP_OUT_CSTRIDE: usize = 22;
const CP_OUT_COFF: usize = 23;
const CP_RES_CSTRIDE: usize = 24;
const CP_RES_COFF: usize = 25;
const CP_HAS_RES: usize = 26;

#[repr(C)]
#[derive(Clone, Copy, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub(crate) struct P16 {
    pub(crate) v: [u32; 16],
}

pub(crate) fn p16(vals: &[u32]) -> P16 {
    let mut p = P16::default();
    p.v[..vals.len()].copy_from_slice(vals);
    p
}

/// Output size `(oh, ow)` of a max pool (torch.nn.MaxPool2d, ceil_mode=False, dilation 1) of
/// `x`, or an error naming `what` when the geometry is invalid (zero kernel or stride, padding
/// over half the kernel, a kernel larger than the padded input).
pub(crate) fn max_pool_output(
    x: &Tensor,
    kernel: usize,
    stride: usize,
    pad: usize,
    what: &str,
) -> Result<(usize, usize)> {
    if kernel == 0
        || stride == 0
        || pad > kernel / 2
        || x.h + 2 * pad < kernel
        || x.w + 2 * pad < kernel
    {
        return Err(shape_err(format!(
            "{what} k {kernel} s {stride} p {pad} on {:?}",
            x.shape()
        )));
    }
    Ok((
        (x.h + 2 * pad - kernel) / stride + 1,
        (x.w + 2 * pad - kernel) / stride + 1,
    ))
}

/// Register tile of the generated GEMM kernels (`crates/nn/tools/gen_gemm.py`): output pixels
/// and output-channel quads per invocation.
pub(crate) const GEMM_PIXELS: usize = 4;
pub(crate) const GEMM_QUADS: usize = 2;
/// Register tile of the texture GEMM kernel (`crates/nn/tools/gen_gemm_tex.py`).
const TEX_PIXELS: usize = 8;
/// Below this many output pixels the texture GEMM runs its 8-invocation workgroups: a
/// 64-invocation one covers 512 pixels, so under 2048 at least a quarter of its work would be
/// clamped copies.
const SMALL_GEMM_PIXELS: u64 = 2048;
/// Below this many, the one-pixel-per-invocation variant (`nn/conv_gemm_tex1.wgsl`, same
/// output-channel tile): an 8-invocation workgroup of 8 pixels each covers 64.
const TINY_GEMM_PIXELS: u64 = 64;
const TEX1_PIXELS: usize = 1;
const TEX_QUADS: usize = 4;
/// Pixels per invocation of the fused bin head (`crates/nn/tools/gen_head.py`).
const HEAD_PIXELS: usize = 4;
/// Output pixels per invocation of the 3x3 depthwise kernels (`crates/nn/tools/gen_dw.py`).
const DW_TILE: usize = 4;

pub(crate) fn u(v: usize) -> u32 {
    v as u32
}

/// A kernel and its channel-quad twin (`*_v4.wgsl`, the same arithmetic per element, four
/// elements per invocation): `(v4, n / 4)` where `quads` holds, else `(scalar, n)`, the shader
/// to dispatch and its invocation count.
pub(crate) fn quad_twin(
    quads: bool,
    scalar: &'static str,
    v4: &'static str,
    n: usize,
) -> (&'static str, usize) {
    if quads {
        (v4, n / 4)
    } else {
        (scalar, n)
    }
}

/// Per-pixel bin prediction: `index` `[n, h, w]` (argmax), `prob` `[n, h, w, k]`: for
/// [`Recorder::bin_head`] k = 3 (probabilities of bins argmax - 1, argmax, argmax + 1, 0 where
/// absent), for [`Recorder::argmax`] k = 1 (probability of the argmax).
pub struct BinPrediction {
    pub index: GpuBuffer<u32>,
    pub prob: GpuBuffer<f32>,
}

/// Records network layers into a [`Batch`]. Output tensors come from an arena of pooled
/// buffers: the i-th tensor handed out after [`Recorder::begin`] reuses the buffer of the i-th
/// tensor of the previous pass, so a repeated forward pass allocates nothing, and a tensor is
/// valid until a later pass hands its slot out again.
pub struct Recorder {
    ctx: Arc<GpuContext>,
    pool: BufferPool,
    next: usize,
    free: Vec<String>,
    ubo_min_pixels: usize,
    texture_conv: bool,
    /// Input textures of the texture GEMM kernel, handed out in order after `begin` like the
    /// arena tensors (`next_texture` is the cursor).
    textures: Vec<wgpu::Texture>,
    next_texture: usize,
    texture_dispatches: usize,
    /// Multiply-adds × 2 of the convolutions recorded so far (forward, dX, dW).
    conv_flops: f64,
    dummy: GpuBuffer<f32>,
    poison: Option<f32>,
    /// Largest tensor seen, in floats per image (for sizing batches).
    peak_per_image: usize,
}

impl Recorder {
    pub fn new(ctx: Arc<GpuContext>) -> Result<Self> {
        let dummy = GpuBuffer::zeros(&ctx, "nn dummy", &[4])?;
        Ok(Self {
            ctx,
            pool: BufferPool::new(),
            next: 0,
            free: Vec::new(),
            ubo_min_pixels: 16384,
            texture_conv: std::env::var("DPOD_TEXTURE_CONV").map_or(true, |v| v != "0"),
            textures: Vec::new(),
            next_texture: 0,
            texture_dispatches: 0,
            conv_flops: 0.0,
            dummy,
            poison: None,
            peak_per_image: 0,
        })
    }

    /// The largest tensor recorded so far, in floats per image: with [`Recorder::max_batch`]
    /// it tells how many images a pass of the same network can take.
    pub fn peak_floats_per_image(&self) -> usize {
        self.peak_per_image
    }

    pub fn ctx(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    /// Starts a new pass: arena slots are handed out from the first again.
    pub fn begin(&mut self) {
        self.next = 0;
        self.next_texture = 0;
        self.free.clear();
    }

    /// Returns `t`'s arena slot for reuse by later tensors of this pass (GPU work recorded
    /// before keeps reading the old contents: dispatches run in recording order). Only pass
    /// tensors this recorder handed out; a repeated pass releasing in the same order reuses
    /// the same buffers.
    pub fn release(&mut self, t: Tensor) {
        let label = t.buffer().label().to_string();
        if label.starts_with("nn.arena.") {
            self.free.push(label);
        }
    }

    /// Below `pixels` output pixels (default 16384) a [`ConvKind::Gemm`] layer runs the
    /// storage-weight kernel in one dispatch instead of one dispatch per 8 output channels with
    /// uniform-window weights, whose fixed cost outweighs the faster weight loads on small
    /// layers. 0 always uses the uniform windows (tests).
    pub fn set_uniform_weights_min_pixels(&mut self, pixels: usize) {
        self.ubo_min_pixels = pixels;
    }

    /// Whether dense convolutions with Cin % 8 == 0 run the texture GEMM kernel
    /// (`nn/conv_gemm_tex.wgsl`) where the device supports it (default true unless the
    /// environment sets `DPOD_TEXTURE_CONV=0`; false runs the storage / uniform-buffer kernels,
    /// for comparison).
    pub fn set_texture_conv(&mut self, enabled: bool) {
        self.texture_conv = enabled;
    }

    /// Whether the texture GEMM kernel is enabled and can read `x` (Cin % 8 == 0, the texture
    /// of `x` within the device's limits).
    pub(crate) fn texture_input_fits(&self, x: &Tensor) -> bool {
        self.ctx.subgroup_min_size >= 8 && x.c.is_multiple_of(8) && self.texture_copy_fits(x)
    }

    /// Whether the texture kernels are enabled and `t` (C % 4 == 0) fits the texture of
    /// [`Recorder::texture_copy`] within the device's limits.
    pub(crate) fn texture_copy_fits(&self, t: &Tensor) -> bool {
        let max = self.ctx.limits.max_texture_dimension_2d as usize;
        self.texture_conv && t.w * t.c / 4 <= max && t.n * t.h <= max
    }

    /// Records `nn/conv_gemm_tex.wgsl`: `x` copied into an input texture, weights `wtex`
    /// (`[K][cout_pad / 4]` texels), `params` the convolution's [`ConvParams`] (input channel
    /// stride `x.c`, no input offset); one dispatch for all output-channel blocks.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn texture_conv_dispatch(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        wtex: &wgpu::Texture,
        bias: &GpuBuffer<f32>,
        residual: Option<&Tensor>,
        out: &Tensor,
        params: &ConvParams,
        cout_pad: usize,
    ) -> Result<()> {
        let m = params.v[CP_M] as u64;
        // Few output pixels: workgroups of 8 invocations, not 64, and for the fewest one
        // pixel per invocation, not 8 (see the shader).
        let tex1 = ("nn/conv_gemm_tex1.wgsl", "nn/conv_gemm_tex1_v4.wgsl");
        let tex = ("nn/conv_gemm_tex.wgsl", "nn/conv_gemm_tex_v4.wgsl");
        let ((scalar, v4), entry, per_group) = if m < TINY_GEMM_PIXELS {
            (tex1, "main_small", 8 * TEX1_PIXELS as u32)
        } else if m < SMALL_GEMM_PIXELS {
            (tex, "main_small", 8 * TEX_PIXELS as u32)
        } else {
            (tex, "main", 64 * TEX_PIXELS as u32)
        };
        let pix = self.ctx.grid_1d(m, per_group);
        let z = u(cout_pad / (4 * TEX_QUADS));
        let grid = [pix[0], pix[1], z];
        // Every store a whole channel quad: the twin with vec4 stores.
        let shader = if params.quad_stores() { v4 } else { scalar };
        self.dispatch_conv_texture(b, shader, entry, x, wtex, bias, residual, out, params, grid)
    }

    /// Records the texture convolution `shader` (bindings: input texture copied from `x`,
    /// weight texture, bias, residual, output, params).
    #[allow(clippy::too_many_arguments)]
    fn dispatch_conv_texture(
        &mut self,
        b: &mut Batch<'_>,
        shader: &str,
        entry: &str,
        x: &Tensor,
        wtex: &wgpu::Texture,
        bias: &GpuBuffer<f32>,
        residual: Option<&Tensor>,
        out: &Tensor,
        params: &ConvParams,
        grid: [u32; 3],
    ) -> Result<()> {
        let xv = self.texture_copy(b, x)?;
        let wv = wtex.create_view(&wgpu::TextureViewDescriptor::default());
        let ub = self.uniform(params);
        let bindings = [
            wgpu::BindingResource::TextureView(&xv),
            wgpu::BindingResource::TextureView(&wv),
            bias.binding(),
            residual.map_or(self.dummy.binding(), |r| r.buffer().binding()),
            out.buffer().binding(),
            ub.binding(),
        ];
        b.dispatch(shader, entry, &bindings, grid)?;
        self.count_texture_dispatch();
        Ok(())
    }

    /// Records `nn/conv_dw3_s{stride}_tex.wgsl` (3x3 depthwise, `stride` 1 or 2): `x` copied
    /// into an input texture, weights `wtex` (C / 4 x 9 texels), `params` the layer's
    /// [`ConvParams`] (input channel stride `x.c`, no input offset).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn dw3_texture_dispatch(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        wtex: &wgpu::Texture,
        bias: &GpuBuffer<f32>,
        residual: Option<&Tensor>,
        out: &Tensor,
        params: &ConvParams,
        stride: usize,
    ) -> Result<()> {
        let (oh, ow, c) = (
            params.v[4] as usize,
            params.v[5] as usize,
            params.v[6] as usize,
        );
        let shader = if stride == 1 {
            "nn/conv_dw3_s1_tex.wgsl"
        } else {
            "nn/conv_dw3_s2_tex.wgsl"
        };
        let (entry, grid) = self.dw3_grid(x.n * oh * ow.div_ceil(DW_TILE), c);
        self.dispatch_conv_texture(b, shader, entry, x, wtex, bias, residual, out, params, grid)
    }

    /// Entry point and grid of the 3x3 depthwise kernels for `tiles` output tiles of `c`
    /// channels: a workgroup row per channel quad (`main`), or, with fewer than 64 tiles,
    /// (tile, quad) pairs numbered across the workgroups (`main_flat`), so that the deep layers
    /// of small crops do not leave most invocations idle.
    fn dw3_grid(&self, tiles: usize, c: usize) -> (&'static str, [u32; 3]) {
        if tiles < 64 {
            ("main_flat", self.ctx.grid_1d((tiles * (c / 4)) as u64, 64))
        } else {
            let g = self.ctx.grid_1d(tiles as u64, 64);
            ("main", [g[0], g[1], u(c / 4)])
        }
    }

    /// Multiply-adds × 2 of every convolution recorded so far (forward passes, dL/dx and
    /// dL/dW), cumulative.
    pub fn conv_flops(&self) -> f64 {
        self.conv_flops
    }

    pub(crate) fn count_conv_flops(&mut self, flops: f64) {
        self.conv_flops += flops;
    }

    pub(crate) fn count_texture_dispatch(&mut self) {
        self.texture_dispatches += 1;
    }

    /// How many convolution kernels (forward, dX or dW) this recorder has run with textures so
    /// far.
    pub fn texture_dispatches(&self) -> usize {
        self.texture_dispatches
    }

    /// Records a copy of `t` (C % 4 == 0) into the next texture of this pass, texel
    /// (ix * C / 4 + c, n * H + iy) = channels 4c .. 4c + 3 of pixel (n, iy, ix), and returns its
    /// view.
    pub(crate) fn texture_copy(
        &mut self,
        b: &mut Batch<'_>,
        t: &Tensor,
    ) -> Result<wgpu::TextureView> {
        let (tw, th) = (u(t.w * t.c / 4), u(t.n * t.h));
        let tex = self.texture(tw, th);
        b.copy_to_texture(t.buffer(), &tex, tw, th)?;
        Ok(tex.create_view(&wgpu::TextureViewDescriptor::default()))
    }

    /// The next texture of this pass, `width x height` rgba32float texels.
    pub(crate) fn texture(&mut self, width: u32, height: u32) -> wgpu::Texture {
        let i = self.next_texture;
        self.next_texture += 1;
        if let Some(t) = self.textures.get(i) {
            if t.width() == width && t.height() == height {
                return t.clone();
            }
        }
        let t = crate::layers::rgba32_texture(
            &self.ctx,
            "nn input texture",
            width as usize,
            height as usize,
        );
        if i < self.textures.len() {
            self.textures[i] = t.clone();
        } else {
            self.textures.push(t.clone());
        }
        t
    }

    /// Fills every tensor handed out from now on with `value` before use (tests: NaN poison).
    pub fn set_poison(&mut self, value: Option<f32>) {
        self.poison = value;
    }

    /// The largest batch whose biggest per-image tensor of `floats_per_image` f32 fits one
    /// storage binding of this adapter (at least 1).
    pub fn max_batch(&self, floats_per_image: usize) -> usize {
        let limit = self
            .ctx
            .limits
            .max_storage_buffer_binding_size
            .min(self.ctx.limits.max_buffer_size);
        ((limit / 4) as usize / floats_per_image.max(1)).max(1)
    }

    fn slot(&mut self) -> String {
        if let Some(l) = self.free.pop() {
            return l;
        }
        let l = format!("nn.arena.{}", self.next);
        self.next += 1;
        l
    }

    /// A fresh arena tensor `[n, h, w, c]` (contents undefined unless poisoned).
    pub fn tensor(&mut self, shape: [usize; 4]) -> Result<Tensor> {
        self.peak_per_image = self.peak_per_image.max(shape[1] * shape[2] * shape[3]);
        let label = self.slot();
        let buf = self.pool.get::<f32>(&self.ctx, &label, &shape)?;
        if let Some(v) = self.poison {
            buf.fill(&self.ctx, v);
        }
        Tensor::from_buffer(buf, shape)
    }

    pub(crate) fn u32_buffer(&mut self, shape: &[usize]) -> Result<GpuBuffer<u32>> {
        let label = self.slot();
        let buf = self.pool.get::<u32>(&self.ctx, &label, shape)?;
        if self.poison.is_some() {
            buf.fill(&self.ctx, u32::MAX);
        }
        Ok(buf)
    }

    pub(crate) fn f32_buffer(&mut self, shape: &[usize]) -> Result<GpuBuffer<f32>> {
        let label = self.slot();
        let buf = self.pool.get::<f32>(&self.ctx, &label, shape)?;
        if let Some(v) = self.poison {
            buf.fill(&self.ctx, v);
        }
        Ok(buf)
    }

    pub(crate) fn uniform<T: bytemuck::Pod>(&self, v: &T) -> UniformBuffer<T> {
        UniformBuffer::new(&self.ctx, "nn params", v)
    }

    pub(crate) fn dispatch_1d(
        &self,
        b: &mut Batch<'_>,
        shader: &str,
        bufs: &[wgpu_binding::Res<'_>],
        params: &P16,
        n: usize,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let ub = self.uniform(params);
        let mut res: Vec<_> = bufs.iter().map(|r| r.binding()).collect();
        res.push(ub.binding());
        b.dispatch(shader, "main", &res, self.ctx.grid_1d(n as u64, 64))?;
        Ok(())
    }

    /// `act(conv(x) + bias + residual)` into a new tensor `[n, oh, ow, cout]`; `residual` must
    /// have the output's shape. Batch norm is folded into the weights beforehand
    /// ([`crate::fold_batch_norm`]).
    pub fn conv2d(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        layer: &Conv2d,
        act: Activation,
        residual: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (oh, ow) = layer.output_size(x.h, x.w)?;
        let out = self.tensor([x.n, oh, ow, layer.cout])?;
        self.conv2d_into(b, x, layer, act, residual, &out, 0)?;
        Ok(out)
    }

    /// As [`Recorder::conv2d`], writing channels `[c_offset, c_offset + cout)` of `out`
    /// (`[n, oh, ow, C >= c_offset + cout]`): concatenation without a copy.
    #[allow(clippy::too_many_arguments)]
    pub fn conv2d_into(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        layer: &Conv2d,
        act: Activation,
        residual: Option<&Tensor>,
        out: &Tensor,
        c_offset: usize,
    ) -> Result<()> {
        if x.c != layer.cin {
            return Err(shape_err(format!(
                "conv expects {} input channels, got {}",
                layer.cin, x.c
            )));
        }
        let (oh, ow) = layer.output_size(x.h, x.w)?;
        if out.n != x.n || out.h != oh || out.w != ow || out.c < c_offset + layer.cout {
            return Err(shape_err(format!(
                "conv output {:?} cannot hold [{}, {oh}, {ow}, {}] at channel {c_offset}",
                out.shape(),
                x.n,
                layer.cout
            )));
        }
        if let Some(r) = residual {
            if r.shape() != [x.n, oh, ow, layer.cout] {
                return Err(shape_err(format!(
                    "residual {:?} differs from the conv output [{}, {oh}, {ow}, {}]",
                    r.shape(),
                    x.n,
                    layer.cout
                )));
            }
        }
        let m = x.n * oh * ow;
        if m == 0 {
            return Ok(());
        }
        self.count_conv_flops(layer.flops(x.n, x.h, x.w));
        let s = &layer.spec;
        let g = s.groups;
        let pv = [
            x.n,
            x.h,
            x.w,
            x.c,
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
            act.code() as usize,
            x.c,
            0,
            out.c,
            c_offset,
            layer.cout,
            0,
            residual.is_some() as usize,
            m,
        ];
        let mut params = ConvParams::new(pv);
        let dense = matches!(layer.kind, ConvKind::Gemm | ConvKind::GemmStorage);
        if let Some(wtex) = layer
            .weight_tex
            .as_ref()
            .filter(|_| dense && self.texture_input_fits(x))
        {
            if layer.weights_change {
                let k = layer.kh * layer.kw * layer.cin;
                b.copy_to_texture(&layer.weight, wtex, u(layer.cout_pad / 4), u(k))?;
            }
            return self.texture_conv_dispatch(
                b,
                x,
                wtex,
                &layer.bias,
                residual,
                out,
                &params,
                layer.cout_pad,
            );
        }
        let res = || residual.map_or(self.dummy.binding(), |r| r.buffer().binding());
        let pix = self.ctx.grid_1d(m as u64, 64 * GEMM_PIXELS as u32);
        let ubo = layer
            .weight_ubo
            .as_ref()
            .filter(|_| m >= self.ubo_min_pixels);
        if let (ConvKind::Gemm, Some((wbuf, stride))) = (layer.kind, ubo) {
            // One dispatch per 8-channel block, its weights bound as a uniform window.
            let shader = if x.c.is_multiple_of(4) {
                "nn/conv_gemm_v4_ubo.wgsl"
            } else {
                "nn/conv_gemm_s_ubo.wgsl"
            };
            for blk in 0..layer.cout_pad / (4 * GEMM_QUADS) {
                params.v[28] = blk as u32;
                let ub = self.uniform(&params);
                let wbind =
                    dpod_gpu::wgpu::BindingResource::Buffer(dpod_gpu::wgpu::BufferBinding {
                        buffer: wbuf,
                        offset: blk as u64 * stride,
                        size: std::num::NonZeroU64::new(crate::layers::UBO_WINDOW),
                    });
                let bindings = [
                    x.buffer().binding(),
                    wbind,
                    layer.bias.binding(),
                    res(),
                    out.buffer().binding(),
                    ub.binding(),
                ];
                b.dispatch(shader, "main", &bindings, [pix[0], pix[1], 1])?;
            }
            return Ok(());
        }
        let ub = self.uniform(&params);
        let bindings = [
            x.buffer().binding(),
            layer.weight.binding(),
            layer.bias.binding(),
            res(),
            out.buffer().binding(),
            ub.binding(),
        ];
        match layer.kind {
            ConvKind::Gemm | ConvKind::GemmStorage => {
                let shader = if x.c.is_multiple_of(4) {
                    "nn/conv_gemm_v4.wgsl"
                } else {
                    "nn/conv_gemm_s.wgsl"
                };
                let z = u(layer.cout_pad / (4 * GEMM_QUADS));
                b.dispatch(shader, "main", &bindings, [pix[0], pix[1], z])?;
            }
            ConvKind::Depthwise => {
                let sp = &layer.spec;
                let dw3 = sp.is_dw3(layer.kh, layer.kw);
                let tex = layer
                    .weight_tex
                    .as_ref()
                    .filter(|_| self.texture_copy_fits(x));
                if let (true, Some(wtex)) = (dw3, tex) {
                    if layer.weights_change {
                        b.copy_to_texture(&layer.weight, wtex, u(layer.cout / 4), 9)?;
                    }
                    self.dw3_texture_dispatch(
                        b,
                        x,
                        wtex,
                        &layer.bias,
                        residual,
                        out,
                        &params,
                        sp.stride[0],
                    )?;
                } else if dw3 {
                    let shader = if sp.stride[0] == 1 {
                        "nn/conv_dw3_s1.wgsl"
                    } else {
                        "nn/conv_dw3_s2.wgsl"
                    };
                    let (entry, grid) = self.dw3_grid(x.n * oh * ow.div_ceil(DW_TILE), layer.cout);
                    b.dispatch(shader, entry, &bindings, grid)?;
                } else {
                    let pix = self.ctx.grid_1d(m as u64, 64);
                    b.dispatch(
                        "nn/conv_dw.wgsl",
                        "main",
                        &bindings,
                        [pix[0], pix[1], u(layer.cout / 4)],
                    )?;
                }
            }
            ConvKind::Direct => {
                let grid = self.ctx.grid_1d((m * layer.cout) as u64, 64);
                b.dispatch("nn/conv_direct.wgsl", "main", &bindings, grid)?;
            }
        }
        Ok(())
    }

    /// `act(x)` elementwise (ReLU, ReLU6).
    pub fn activation(&mut self, b: &mut Batch<'_>, x: &Tensor, act: Activation) -> Result<Tensor> {
        let out = self.tensor(x.shape())?;
        let p = p16(&[u(x.len()), act.code()]);
        self.dispatch_1d(b, "nn/act.wgsl", &[x.into(), (&out).into()], &p, x.len())?;
        Ok(out)
    }

    /// `act(x + y)` elementwise (same shapes).
    pub fn add(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        y: &Tensor,
        act: Activation,
    ) -> Result<Tensor> {
        if x.shape() != y.shape() {
            return Err(shape_err(format!(
                "add of {:?} and {:?}",
                x.shape(),
                y.shape()
            )));
        }
        let out = self.tensor(x.shape())?;
        let p = p16(&[u(x.len()), act.code()]);
        self.dispatch_1d(
            b,
            "nn/add.wgsl",
            &[x.into(), y.into(), (&out).into()],
            &p,
            x.len(),
        )?;
        Ok(out)
    }

    /// Max pooling as torch.nn.MaxPool2d(kernel, stride, padding) with ceil_mode=False,
    /// dilation 1; padding must be at most half the kernel.
    pub fn max_pool(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        kernel: usize,
        stride: usize,
        pad: usize,
    ) -> Result<Tensor> {
        let (oh, ow) = max_pool_output(x, kernel, stride, pad, "max pool")?;
        let out = self.tensor([x.n, oh, ow, x.c])?;
        let total = out.len();
        let p = p16(&[
            u(x.n),
            u(x.h),
            u(x.w),
            u(x.c),
            u(oh),
            u(ow),
            u(kernel),
            u(kernel),
            u(stride),
            u(stride),
            u(pad),
            u(pad),
            1,
            1,
            u(total),
            0,
        ]);
        self.dispatch_1d(b, "nn/maxpool.wgsl", &[x.into(), (&out).into()], &p, total)?;
        Ok(out)
    }

    /// Global average pooling to `[n, 1, 1, c]` (torch.nn.AdaptiveAvgPool2d(1)).
    pub fn global_avg_pool(&mut self, b: &mut Batch<'_>, x: &Tensor) -> Result<Tensor> {
        let out = self.tensor([x.n, 1, 1, x.c])?;
        let p = p16(&[u(x.n), u(x.h), u(x.w), u(x.c)]);
        self.dispatch_1d(
            b,
            "nn/avgpool.wgsl",
            &[x.into(), (&out).into()],
            &p,
            x.n * x.c,
        )?;
        Ok(out)
    }

    /// Bilinear resize to (oh, ow), as `F.interpolate(x, size=(oh, ow), mode="bilinear",
    /// align_corners=False)`: `src = (dst + 0.5) * in / out - 0.5`, clamped at 0.
    pub fn upsample_bilinear(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        oh: usize,
        ow: usize,
    ) -> Result<Tensor> {
        if x.h == 0 || x.w == 0 {
            return Err(shape_err("upsample of an empty tensor"));
        }
        let out = self.tensor([x.n, oh, ow, x.c])?;
        // Four channels per invocation where they divide.
        let (shader, n) = quad_twin(
            x.c.is_multiple_of(4),
            "nn/upsample.wgsl",
            "nn/upsample_v4.wgsl",
            out.len(),
        );
        let p = p16(&[u(x.n), u(x.h), u(x.w), u(x.c), u(oh), u(ow), u(n)]);
        self.dispatch_1d(b, shader, &[x.into(), (&out).into()], &p, n)?;
        Ok(out)
    }

    /// Copies `src` into channels `[c_offset, c_offset + src.c)` of `dst` (same n, h, w).
    pub fn copy_channels_into(
        &mut self,
        b: &mut Batch<'_>,
        src: &Tensor,
        dst: &Tensor,
        c_offset: usize,
    ) -> Result<()> {
        if src.n != dst.n || src.h != dst.h || src.w != dst.w || c_offset + src.c > dst.c {
            return Err(shape_err(format!(
                "cannot copy {:?} into {:?} at channel {c_offset}",
                src.shape(),
                dst.shape()
            )));
        }
        let bufs = [src.into(), dst.into()];
        if [src.c, dst.c, c_offset].iter().all(|v| v.is_multiple_of(4)) {
            // Channel quads: the same copies, a quarter of the invocations.
            let p = p16(&[u(src.pixels()), u(src.c / 4), u(dst.c / 4), u(c_offset / 4)]);
            self.dispatch_1d(b, "nn/copy_channels_v4.wgsl", &bufs, &p, src.len() / 4)
        } else {
            let p = p16(&[u(src.pixels()), u(src.c), u(dst.c), u(c_offset)]);
            self.dispatch_1d(b, "nn/copy_channels.wgsl", &bufs, &p, src.len())
        }
    }

    /// Channel concatenation (torch.cat(dim=1)).
    pub fn concat(&mut self, b: &mut Batch<'_>, parts: &[&Tensor]) -> Result<Tensor> {
        let first = parts
            .first()
            .ok_or_else(|| shape_err("concat of nothing"))?;
        let c: usize = parts.iter().map(|t| t.c).sum();
        let out = self.tensor([first.n, first.h, first.w, c])?;
        let mut off = 0;
        for t in parts {
            self.copy_channels_into(b, t, &out, off)?;
            off += t.c;
        }
        Ok(out)
    }

    /// `act(instance_norm(x))` (torch.nn.InstanceNorm2d, biased variance, eps of `norm`).
    pub fn instance_norm(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        norm: &InstanceNorm,
        act: Activation,
    ) -> Result<Tensor> {
        if x.c != norm.c {
            return Err(shape_err(format!(
                "instance norm of {} channels on {:?}",
                norm.c,
                x.shape()
            )));
        }
        let stats = self.f32_buffer(&[x.n * x.c * 2])?;
        let out = self.tensor(x.shape())?;
        let dims = [u(x.n), u(x.h), u(x.w), u(x.c)];
        let ps = p16(&[dims[0], dims[1], dims[2], dims[3], norm.eps.to_bits()]);
        self.dispatch_1d(
            b,
            "nn/instnorm_stats.wgsl",
            &[x.into(), (&stats).into()],
            &ps,
            x.n * x.c,
        )?;
        let pa = p16(&[dims[0], dims[1], dims[2], dims[3], act.code(), u(x.len())]);
        let bufs = [
            x.into(),
            (&stats).into(),
            (&norm.gamma).into(),
            (&norm.beta).into(),
            (&out).into(),
        ];
        self.dispatch_1d(b, "nn/instnorm_apply.wgsl", &bufs, &pa, x.len())?;
        Ok(out)
    }

    /// Per-pixel softmax over channels (torch.softmax(x, dim=1)); e.g. the 2-class mask.
    pub fn softmax(&mut self, b: &mut Batch<'_>, x: &Tensor) -> Result<Tensor> {
        let out = self.tensor(x.shape())?;
        let p = p16(&[u(x.pixels()), u(x.c)]);
        self.dispatch_1d(
            b,
            "nn/softmax.wgsl",
            &[x.into(), (&out).into()],
            &p,
            x.pixels(),
        )?;
        Ok(out)
    }

    /// Per-pixel argmax over channels and its softmax probability (`prob` `[n, h, w, 1]`).
    pub fn argmax(&mut self, b: &mut Batch<'_>, x: &Tensor) -> Result<BinPrediction> {
        let index = self.u32_buffer(&[x.n, x.h, x.w])?;
        let prob = self.f32_buffer(&[x.n, x.h, x.w, 1])?;
        let p = p16(&[u(x.pixels()), u(x.c)]);
        self.dispatch_1d(
            b,
            "nn/argmax.wgsl",
            &[x.into(), (&index).into(), (&prob).into()],
            &p,
            x.pixels(),
        )?;
        Ok(BinPrediction { index, prob })
    }

    /// Fused 1x1 conv to `head.bins` logits + per-pixel softmax: argmax bin and the
    /// probabilities of its neighbours, without materialising the logits.
    pub fn bin_head(
        &mut self,
        b: &mut Batch<'_>,
        x: &Tensor,
        head: &BinHead,
    ) -> Result<BinPrediction> {
        if x.c != head.features {
            return Err(shape_err(format!(
                "bin head of {} features on {:?}",
                head.features,
                x.shape()
            )));
        }
        let m = x.pixels();
        let index = self.u32_buffer(&[x.n, x.h, x.w])?;
        let prob = self.f32_buffer(&[x.n, x.h, x.w, 3])?;
        if m == 0 {
            return Ok(BinPrediction { index, prob });
        }
        let p = p16(&[
            u(m),
            u(head.features),
            u(head.bins),
            u(head.bins_pad),
            u(x.c),
            0,
        ]);
        let ub = self.uniform(&p);
        let bindings = [
            x.buffer().binding(),
            head.weight.binding(),
            head.bias.binding(),
            index.binding(),
            prob.binding(),
            ub.binding(),
        ];
        b.dispatch(
            "nn/head_bins.wgsl",
            "main",
            &bindings,
            self.ctx.grid_1d(m as u64, 64 * HEAD_PIXELS as u32),
        )?;
        Ok(BinPrediction { index, prob })
    }
}

pub(crate) mod wgpu_binding {
    use dpod_gpu::GpuBuffer;

    use crate::Tensor;

    /// A storage buffer of f32 or u32 to bind.
    pub enum Res<'a> {
        F(&'a GpuBuffer<f32>),
        U(&'a GpuBuffer<u32>),
    }

    impl Res<'_> {
        pub fn binding(&self) -> dpod_gpu::wgpu::BindingResource<'_> {
            match self {
                Res::F(b) => b.binding(),
                Res::U(b) => b.binding(),
            }
        }
    }

    impl<'a> From<&'a Tensor> for Res<'a> {
        fn from(t: &'a Tensor) -> Self {
            Res::F(t.buffer())
        }
    }

    impl<'a> From<&'a GpuBuffer<f32>> for Res<'a> {
        fn from(t: &'a GpuBuffer<f32>) -> Self {
            Res::F(t)
        }
    }

    impl<'a> From<&'a GpuBuffer<u32>> for Res<'a> {
        fn from(t: &'a GpuBuffer<u32>) -> Self {
            Res::U(t)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::{GEMM_PIXELS, GEMM_QUADS, TEX1_PIXELS, TEX_PIXELS, TEX_QUADS};

    #[test]
    fn generated_gemm_kernels_match_the_tile_constants() {
        let tile = format!("(P = {GEMM_PIXELS}, Q = {GEMM_QUADS})");
        for name in [
            "nn/conv_gemm_v4.wgsl",
            "nn/conv_gemm_s.wgsl",
            "nn/conv_gemm_v4_ubo.wgsl",
            "nn/conv_gemm_s_ubo.wgsl",
        ] {
            let src = dpod_gpu::shaders::source(name).expect("embedded");
            assert!(
                src.contains(&tile),
                "{name} was generated with another tile than {tile}"
            );
        }
        for (name, pixels) in [
            ("nn/conv_gemm_tex.wgsl", TEX_PIXELS),
            ("nn/conv_gemm_tex1.wgsl", TEX1_PIXELS),
            ("nn/conv_gemm_tex_v4.wgsl", TEX_PIXELS),
            ("nn/conv_gemm_tex1_v4.wgsl", TEX1_PIXELS),
        ] {
            let tile = format!("(P = {pixels}, Q = {TEX_QUADS})");
            let src = dpod_gpu::shaders::source(name).expect("embedded");
            assert!(
                src.contains(&tile),
                "{name} was generated with another tile than {tile}"
            );
        }
    }
}
