//! Layer parameters uploaded once, in the layouts of the kernels.
use dpod_gpu::{wgpu, GpuBuffer, GpuContext};

use crate::error::shape_err;
use crate::Result;

/// Activation fused into a kernel's epilogue.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Activation {
    #[default]
    None,
    /// `max(x, 0)` (torch.nn.ReLU).
    Relu,
    /// `min(max(x, 0), 6)` (torch.nn.ReLU6).
    Relu6,
}

impl Activation {
    pub(crate) fn code(self) -> u32 {
        match self {
            Activation::None => 0,
            Activation::Relu => 1,
            Activation::Relu6 => 2,
        }
    }

    /// The activation on the CPU (for references).
    pub fn apply(self, v: f64) -> f64 {
        match self {
            Activation::None => v,
            Activation::Relu => v.max(0.0),
            Activation::Relu6 => v.clamp(0.0, 6.0),
        }
    }
}

/// Which kernel runs a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvKind {
    /// groups = 1: register-tiled implicit GEMM (4 pixels x 8 output channels per invocation,
    /// vec4 channel loads when Cin % 4 == 0), weights of each 8-channel block in a 64 KiB
    /// uniform window (needs KH * KW * Cin <= 2048). Also runs 1x1 convolutions.
    Gemm,
    /// The same GEMM with weights in a storage buffer: any K (slower on lavapipe, whose
    /// storage loads at varying addresses loop over the SIMD lanes).
    GemmStorage,
    /// groups = Cin = Cout with Cin % 4 == 0: direct depthwise kernel, four channels per
    /// invocation.
    Depthwise,
    /// Anything (any groups): one output element per invocation.
    Direct,
}

/// Geometry of a convolution, as torch.nn.Conv2d: output size
/// `(h + pad_top + pad_bottom - dilation * (k - 1) - 1) / stride + 1`. Asymmetric padding
/// covers TensorFlow "SAME" (extra row/column at the bottom/right).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvSpec {
    /// (y, x).
    pub stride: [usize; 2],
    /// (top, bottom, left, right), zero padding.
    pub pad: [usize; 4],
    /// (y, x).
    pub dilation: [usize; 2],
    pub groups: usize,
    /// Forces a kernel (tests); `None` picks the fastest applicable one.
    pub kind: Option<ConvKind>,
}

impl ConvSpec {
    /// Symmetric stride, padding and dilation.
    pub fn new(stride: usize, pad: usize, dilation: usize, groups: usize) -> Self {
        Self {
            stride: [stride; 2],
            pad: [pad; 4],
            dilation: [dilation; 2],
            groups,
            kind: None,
        }
    }

    /// Whether a depthwise layer of kernel `kh x kw` with this geometry runs the 3x3 kernels
    /// `conv_dw3_s{1,2}`: 3x3, dilation 1, equal strides of 1 or 2.
    pub(crate) fn is_dw3(&self, kh: usize, kw: usize) -> bool {
        kh == 3
            && kw == 3
            && self.dilation == [1, 1]
            && self.stride[0] == self.stride[1]
            && (self.stride[0] == 1 || self.stride[0] == 2)
    }
}

/// A 2D convolution with bias, weights uploaded once in the layout of its kernel (see
/// [`ConvKind`]): Gemm `[KH][KW][Cin][Cout padded to 16]`, Depthwise `[KH][KW][C]`, Direct
/// `[Cout][KH][KW][Cin/groups]`. The PyTorch OIHW weights are kept on the CPU (for references
/// and a later backward pass).
pub struct Conv2d {
    pub cin: usize,
    pub cout: usize,
    pub kh: usize,
    pub kw: usize,
    pub spec: ConvSpec,
    pub kind: ConvKind,
    pub(crate) cout_pad: usize,
    pub(crate) weight: GpuBuffer<f32>,
    /// Gemm only, when a block's weights fit 64 KiB: a uniform buffer holding, per block of
    /// `4 * GEMM_QUADS` output channels, `[K][GEMM_QUADS][4]` at `offset = block * stride`.
    pub(crate) weight_ubo: Option<(wgpu::Buffer, u64)>,
    /// Gemm and GemmStorage, where the device can run `nn/conv_gemm_tex.wgsl`: the packed
    /// weights `[K][Cout_pad]` as an rgba32float texture of Cout_pad / 4 x K texels. 3x3
    /// depthwise layers of the `conv_dw3_s{1,2}_tex` kernels: `[9][C]`, C / 4 x 9 texels.
    pub(crate) weight_tex: Option<wgpu::Texture>,
    /// Set for trainable layers: the optimiser updates `weight`, so the texture is refreshed
    /// from it before every use.
    pub(crate) weights_change: bool,
    pub(crate) bias: GpuBuffer<f32>,
    /// OIHW `[cout, cin / groups, kh, kw]`.
    pub weight_oihw: Vec<f32>,
    pub bias_cpu: Vec<f32>,
}

impl Conv2d {
    /// From PyTorch OIHW weights of `shape = [cout, cin / groups, kh, kw]`, symmetric stride,
    /// padding and dilation; `bias` None means zeros.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        ctx: &GpuContext,
        weight_oihw: &[f32],
        bias: Option<&[f32]>,
        shape: [usize; 4],
        stride: usize,
        pad: usize,
        dilation: usize,
        groups: usize,
    ) -> Result<Self> {
        Self::with_spec(
            ctx,
            weight_oihw,
            bias,
            shape,
            ConvSpec::new(stride, pad, dilation, groups),
        )
    }

    /// As [`Conv2d::new`] with full geometry.
    pub fn with_spec(
        ctx: &GpuContext,
        weight_oihw: &[f32],
        bias: Option<&[f32]>,
        shape: [usize; 4],
        spec: ConvSpec,
    ) -> Result<Self> {
        let [cout, cin_g, kh, kw] = shape;
        let g = spec.groups;
        if g == 0 || cout % g != 0 || cout == 0 || cin_g == 0 || kh == 0 || kw == 0 {
            return Err(shape_err(format!(
                "conv weight shape {shape:?} with groups {g}"
            )));
        }
        if spec.stride.contains(&0) || spec.dilation.contains(&0) {
            return Err(shape_err("conv stride and dilation must be >= 1"));
        }
        if weight_oihw.len() != cout * cin_g * kh * kw {
            return Err(shape_err(format!(
                "conv weight has {} elements, shape {shape:?} needs {}",
                weight_oihw.len(),
                cout * cin_g * kh * kw
            )));
        }
        let bias_cpu = match bias {
            Some(b) if b.len() != cout => {
                return Err(shape_err(format!(
                    "conv bias has {} elements, cout {cout}",
                    b.len()
                )))
            }
            Some(b) => b.to_vec(),
            None => vec![0.0; cout],
        };
        let cin = cin_g * g;
        let fits_ubo = ubo_fits(ctx, kh * kw * cin);
        let auto = if g == 1 && fits_ubo {
            ConvKind::Gemm
        } else if g == 1 {
            ConvKind::GemmStorage
        } else if g == cin && g == cout && cin.is_multiple_of(4) {
            ConvKind::Depthwise
        } else {
            ConvKind::Direct
        };
        let kind = spec.kind.unwrap_or(auto);
        let ok = match kind {
            ConvKind::Gemm => g == 1 && fits_ubo,
            ConvKind::GemmStorage => g == 1,
            ConvKind::Depthwise => g == cin && g == cout && cin.is_multiple_of(4),
            ConvKind::Direct => true,
        };
        if !ok {
            return Err(shape_err(format!(
                "{kind:?} kernel cannot run shape {shape:?} groups {g}"
            )));
        }
        let w = |o: usize, i: usize, y: usize, x: usize| {
            weight_oihw[((o * cin_g + i) * kh + y) * kw + x]
        };
        let (data, bias_dev, cout_pad) = match kind {
            ConvKind::Gemm | ConvKind::GemmStorage => {
                let cp = cout.next_multiple_of(16);
                let mut d = vec![0.0; kh * kw * cin * cp];
                for y in 0..kh {
                    for x in 0..kw {
                        for i in 0..cin {
                            for o in 0..cout {
                                d[((y * kw + x) * cin + i) * cp + o] = w(o, i, y, x);
                            }
                        }
                    }
                }
                let mut b = bias_cpu.clone();
                b.resize(cp, 0.0);
                (d, b, cp)
            }
            ConvKind::Depthwise => {
                let mut d = vec![0.0; kh * kw * cout];
                for y in 0..kh {
                    for x in 0..kw {
                        for o in 0..cout {
                            d[(y * kw + x) * cout + o] = w(o, 0, y, x);
                        }
                    }
                }
                (d, bias_cpu.clone(), cout)
            }
            ConvKind::Direct => {
                let mut d = vec![0.0; cout * kh * kw * cin_g];
                for o in 0..cout {
                    for y in 0..kh {
                        for x in 0..kw {
                            for i in 0..cin_g {
                                d[((o * kh + y) * kw + x) * cin_g + i] = w(o, i, y, x);
                            }
                        }
                    }
                }
                (d, bias_cpu.clone(), cout)
            }
        };
        let weight_ubo = match kind {
            ConvKind::Gemm => Some(weight_blocks(ctx, &data, kh * kw * cin, cout_pad)),
            _ => None,
        };
        let max_tex = ctx.limits.max_texture_dimension_2d as usize;
        let weight_tex = match kind {
            ConvKind::Gemm | ConvKind::GemmStorage
                if tex_fits(ctx, cin, kh * kw * cin, cout_pad) =>
            {
                Some(weight_texture(ctx, &data, kh * kw * cin, cout_pad))
            }
            ConvKind::Depthwise if spec.is_dw3(kh, kw) && cout / 4 <= max_tex => {
                Some(weight_texture(ctx, &data, 9, cout))
            }
            _ => None,
        };
        Ok(Self {
            weight_ubo,
            weight_tex,
            weights_change: false,
            cin,
            cout,
            kh,
            kw,
            spec,
            kind,
            cout_pad,
            weight: GpuBuffer::from_vec(ctx, "conv weight", &data)?,
            bias: GpuBuffer::from_vec(ctx, "conv bias", &bias_dev)?,
            weight_oihw: weight_oihw.to_vec(),
            bias_cpu,
        })
    }

    /// Whether the layer holds its weights as a texture for a texture kernel: the GEMM one
    /// (dense, Cin % 8 == 0, subgroups of >= 8 invocations on the device) or the 3x3 depthwise
    /// ones (stride 1 or 2, dilation 1).
    pub fn has_texture_weights(&self) -> bool {
        self.weight_tex.is_some()
    }

    /// Output (height, width) for an input of (h, w); errors when the kernel does not fit.
    pub fn output_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let s = &self.spec;
        let eh = s.dilation[0] * (self.kh - 1) + 1;
        let ew = s.dilation[1] * (self.kw - 1) + 1;
        let ph = h + s.pad[0] + s.pad[1];
        let pw = w + s.pad[2] + s.pad[3];
        if ph < eh || pw < ew {
            return Err(shape_err(format!(
                "conv {}x{} (dilated {eh}x{ew}) does not fit a padded {ph}x{pw} input",
                self.kh, self.kw
            )));
        }
        Ok(((ph - eh) / s.stride[0] + 1, (pw - ew) / s.stride[1] + 1))
    }

    /// Multiply-adds x 2 of one forward pass on `n` images of (h, w).
    pub fn flops(&self, n: usize, h: usize, w: usize) -> f64 {
        let (oh, ow) = self.output_size(h, w).unwrap_or((0, 0));
        2.0 * (n * oh * ow * self.cout * (self.cin / self.spec.groups) * self.kh * self.kw) as f64
    }
}

/// Whether the texture GEMM kernel (`nn/conv_gemm_tex.wgsl`) can run a dense layer of `cin`
/// input channels, `k` = KH * KW * Cin and `cout_pad` padded output channels on this device:
/// subgroups of at least 8 invocations, Cin % 8 == 0, and the weight texture within the limits.
fn tex_fits(ctx: &GpuContext, cin: usize, k: usize, cout_pad: usize) -> bool {
    let max = ctx.limits.max_texture_dimension_2d as usize;
    ctx.subgroup_min_size >= 8 && cin.is_multiple_of(8) && k <= max && cout_pad / 4 <= max
}

/// Packed weights `[k][cout_pad]` (row-major) as an rgba32float texture of cout_pad / 4 x k
/// texels (see [`Conv2d::weight_tex`]).
fn weight_texture(ctx: &GpuContext, data: &[f32], k: usize, cout_pad: usize) -> wgpu::Texture {
    let tex = rgba32_texture(ctx, "conv weight texture", cout_pad / 4, k);
    ctx.queue.write_texture(
        wgpu::TexelCopyTextureInfo {
            texture: &tex,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        bytemuck::cast_slice(data),
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some((cout_pad * 4) as u32),
            rows_per_image: None,
        },
        tex.size(),
    );
    tex
}

/// An rgba32float texture of `width x height` texels that kernels sample (`textureLoad`) and
/// that copies and compute kernels (`textureStore`) fill.
pub(crate) fn rgba32_texture(
    ctx: &GpuContext,
    label: &str,
    width: usize,
    height: usize,
) -> wgpu::Texture {
    ctx.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width: width as u32,
            height: height as u32,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING
            | wgpu::TextureUsages::COPY_DST
            | wgpu::TextureUsages::STORAGE_BINDING,
        view_formats: &[],
    })
}

/// Size of the uniform window a GEMM kernel declares (`array<vec4<f32>, 4096>`).
pub(crate) const UBO_WINDOW: u64 = 65536;

/// Whether a GEMM block's `k * 4 * GEMM_QUADS` weights fit the uniform window.
fn ubo_fits(ctx: &GpuContext, k: usize) -> bool {
    (k * crate::recorder::GEMM_QUADS * 16) as u64 <= UBO_WINDOW
        && ctx.limits.max_uniform_buffer_binding_size >= UBO_WINDOW
}

/// The per-block uniform copy of GEMM weights `[K][cout_pad]` (see [`ConvKind::Gemm`]).
fn weight_blocks(ctx: &GpuContext, data: &[f32], k: usize, cout_pad: usize) -> (wgpu::Buffer, u64) {
    let q = crate::recorder::GEMM_QUADS;
    let block_bytes = (k * q * 16) as u64;
    let align = ctx.limits.min_uniform_buffer_offset_alignment.max(16) as u64;
    let stride = block_bytes.next_multiple_of(align);
    let blocks = cout_pad / (4 * q);
    let size = (blocks as u64 - 1) * stride + UBO_WINDOW;
    let mut bytes = vec![0u8; size as usize];
    for b in 0..blocks {
        let base = b as u64 * stride;
        for kk in 0..k {
            let src = &data[kk * cout_pad + b * 4 * q..kk * cout_pad + (b + 1) * 4 * q];
            let dst = base as usize + kk * q * 16;
            bytes[dst..dst + q * 16].copy_from_slice(bytemuck::cast_slice(src));
        }
    }
    let buffer = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("conv weight blocks"),
        size,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    ctx.queue.write_buffer(&buffer, 0, &bytes);
    (buffer, stride)
}

/// Folds inference batch norm `gamma * (z - mean) / sqrt(var + eps) + beta` into the preceding
/// convolution's OIHW `weight` (`cout` output channels) and `bias` (None = zeros):
/// returns `(weight * s, (bias - mean) * s + beta)` with `s = gamma / sqrt(var + eps)`.
pub fn fold_batch_norm(
    weight: &[f32],
    bias: Option<&[f32]>,
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f32,
) -> (Vec<f32>, Vec<f32>) {
    let cout = gamma.len();
    assert!(
        beta.len() == cout && mean.len() == cout && var.len() == cout && cout > 0,
        "fold_batch_norm: parameter lengths"
    );
    assert_eq!(weight.len() % cout, 0, "fold_batch_norm: weight length");
    let per = weight.len() / cout;
    let mut w = weight.to_vec();
    let mut b = vec![0.0f32; cout];
    for o in 0..cout {
        let s = gamma[o] as f64 / (var[o] as f64 + eps as f64).sqrt();
        for v in &mut w[o * per..(o + 1) * per] {
            *v = (*v as f64 * s) as f32;
        }
        let b0 = bias.map_or(0.0, |b| b[o] as f64);
        b[o] = ((b0 - mean[o] as f64) * s + beta[o] as f64) as f32;
    }
    (w, b)
}

/// Instance normalisation (torch.nn.InstanceNorm2d, biased variance over H x W per image and
/// channel) with an optional affine transform.
pub struct InstanceNorm {
    pub c: usize,
    pub eps: f32,
    pub(crate) gamma: GpuBuffer<f32>,
    pub(crate) beta: GpuBuffer<f32>,
}

impl InstanceNorm {
    /// `gamma` / `beta` None mean 1 / 0 (affine=False).
    pub fn new(
        ctx: &GpuContext,
        c: usize,
        gamma: Option<&[f32]>,
        beta: Option<&[f32]>,
        eps: f32,
    ) -> Result<Self> {
        let g = gamma.map_or(vec![1.0; c], <[f32]>::to_vec);
        let b = beta.map_or(vec![0.0; c], <[f32]>::to_vec);
        if g.len() != c || b.len() != c {
            return Err(shape_err(format!(
                "instance norm of {c} channels: gamma/beta lengths"
            )));
        }
        Ok(Self {
            c,
            eps,
            gamma: GpuBuffer::from_vec(ctx, "instnorm gamma", &g)?,
            beta: GpuBuffer::from_vec(ctx, "instnorm beta", &b)?,
        })
    }
}

/// A fused "1x1 conv F -> B bins, softmax over bins" head (see `shaders/nn/head_bins.wgsl`).
/// Weights `[F][B padded to 16]`, padded bins get bias -1e30.
pub struct BinHead {
    pub features: usize,
    pub bins: usize,
    pub(crate) bins_pad: usize,
    pub(crate) weight: GpuBuffer<f32>,
    pub(crate) bias: GpuBuffer<f32>,
}

impl BinHead {
    /// From a PyTorch 1x1 conv weight `[bins, features, 1, 1]` (or `[bins, features]`) and bias.
    /// Needs `features % 4 == 0`.
    pub fn new(
        ctx: &GpuContext,
        weight: &[f32],
        bias: Option<&[f32]>,
        bins: usize,
        features: usize,
    ) -> Result<Self> {
        if !features.is_multiple_of(4) || bins == 0 || weight.len() != bins * features {
            return Err(shape_err(format!(
                "bin head: {} weights for {bins} bins x {features} features (features % 4 == 0)",
                weight.len()
            )));
        }
        if bias.is_some_and(|b| b.len() != bins) {
            return Err(shape_err("bin head: bias length"));
        }
        let bp = bins.next_multiple_of(16);
        let mut w = vec![0.0; features * bp];
        for b in 0..bins {
            for f in 0..features {
                w[f * bp + b] = weight[b * features + f];
            }
        }
        let mut bb = vec![-1e30f32; bp];
        for (b, v) in bb.iter_mut().enumerate().take(bins) {
            *v = bias.map_or(0.0, |x| x[b]);
        }
        Ok(Self {
            features,
            bins,
            bins_pad: bp,
            weight: GpuBuffer::from_vec(ctx, "bin head weight", &w)?,
            bias: GpuBuffer::from_vec(ctx, "bin head bias", &bb)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::fold_batch_norm;

    #[test]
    fn folded_batch_norm_equals_conv_then_bn() {
        // Two output channels of a 1x1 conv on 3 inputs.
        let w = [0.5f32, -1.0, 2.0, 1.5, 0.25, -0.75];
        let bias = [0.1f32, -0.2];
        let (g, b, m, v) = (
            [1.5f32, 0.5],
            [0.3f32, -0.4],
            [0.2f32, -1.0],
            [4.0f32, 0.25],
        );
        let (fw, fb) = fold_batch_norm(&w, Some(&bias), &g, &b, &m, &v, 1e-5);
        let x = [0.7f64, -1.3, 2.1];
        for o in 0..2 {
            let z: f64 = (0..3).map(|i| w[o * 3 + i] as f64 * x[i]).sum::<f64>() + bias[o] as f64;
            let want = (z - m[o] as f64) / (v[o] as f64 + 1e-5).sqrt() * g[o] as f64 + b[o] as f64;
            let got: f64 = (0..3).map(|i| fw[o * 3 + i] as f64 * x[i]).sum::<f64>() + fb[o] as f64;
            assert!((got - want).abs() < 1e-5, "channel {o}: {got} vs {want}");
        }
    }
}
