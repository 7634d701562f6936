//! The layers of a CENet and their tensor names, derived from a [`CenetConfig`]: one source for
//! weight initialisation, file validation and the forward pass.
use crate::{CenetConfig, EncoderKind, NormKind};

/// One convolution with its optional bias and following normalisation.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvDesc {
    /// Name of the OIHW weight, e.g. `layer2.0.conv1.weight`.
    pub weight: String,
    /// Name of the bias (heads only).
    pub bias: Option<String>,
    /// Prefix of the norm's tensors (`<prefix>.weight`, `.bias`, and for BatchNorm
    /// `.running_mean`, `.running_var`), e.g. `layer2.0.bn1`.
    pub norm: Option<String>,
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub stride: usize,
    pub groups: usize,
}

impl ConvDesc {
    fn new(prefix: &str, norm: Option<String>, cin: usize, cout: usize, k: usize) -> Self {
        Self {
            weight: format!("{prefix}.weight"),
            bias: None,
            norm,
            cin,
            cout,
            k,
            stride: 1,
            groups: 1,
        }
    }

    fn stride(mut self, s: usize) -> Self {
        self.stride = s;
        self
    }

    fn groups(mut self, g: usize) -> Self {
        self.groups = g;
        self
    }

    /// Symmetric zero padding `k / 2`.
    pub fn pad(&self) -> usize {
        self.k / 2
    }

    /// OIHW weight shape.
    pub fn weight_shape(&self) -> [usize; 4] {
        [self.cout, self.cin / self.groups, self.k, self.k]
    }

    /// Multiply-adds × 2 on an input of `h × w` (per image).
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let oh = (h + 2 * self.pad() - self.k) / self.stride + 1;
        let ow = (w + 2 * self.pad() - self.k) / self.stride + 1;
        2.0 * (oh * ow * self.cout * (self.cin / self.groups) * self.k * self.k) as f64
    }
}

/// A torchvision BasicBlock.
#[derive(Clone, Debug)]
pub struct BasicBlock {
    pub conv1: ConvDesc,
    pub conv2: ConvDesc,
    pub downsample: Option<ConvDesc>,
}

/// A torchvision MobileNetV2 InvertedResidual (`features.i`).
#[derive(Clone, Debug)]
pub struct InvertedResidual {
    pub expand: Option<ConvDesc>,
    pub depthwise: ConvDesc,
    pub project: ConvDesc,
    pub residual: bool,
}

/// Encoder layers; skip features at strides 2, 4, 8, 16, 32.
#[derive(Clone, Debug)]
pub enum EncoderLayout {
    /// Skips: relu(bn1(conv1)), layer1, layer2, layer3, layer4 (`layers[i]` = blocks of
    /// `layer{i+1}`); maxpool 3/2/1 after the stem.
    Resnet {
        stem: ConvDesc,
        layers: Vec<Vec<BasicBlock>>,
    },
    /// Skips: outputs of features.1, .3, .6, .13, .18 (`blocks[i]` is `features.{i+1}`).
    MobilenetV2 {
        stem: ConvDesc,
        blocks: Vec<InvertedResidual>,
        last: ConvDesc,
    },
}

/// Indices (in `features`) of the MobileNetV2 skip outputs.
pub const MOBILENET_SKIPS: [usize; 5] = [1, 3, 6, 13, 18];

/// Every layer of a network.
#[derive(Clone, Debug)]
pub struct Layout {
    pub encoder: EncoderLayout,
    /// Channels of the five skip features (strides 2, 4, 8, 16, 32).
    pub skip_channels: [usize; 5],
    /// Trunk names: `["shared"]` or `["mask", "u", "v", "w"]`.
    pub trunks: Vec<String>,
    /// `decoder[t][k]`: stage k (output stride 16, 8, 4, 2, 1) of trunk t.
    pub decoder: Vec<Vec<ConvDesc>>,
    /// Heads `mask` (2 logits), `u`, `v`, `w` (bins logits): 1×1 convs with bias.
    pub heads: [ConvDesc; 4],
}

/// Role of a parameter tensor (for initialisation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamRole {
    ConvWeight,
    ConvBias,
    NormWeight,
    NormBias,
    RunningMean,
    RunningVar,
}

/// torchvision's `_make_divisible(v, 8)`.
fn div8(v: f64) -> usize {
    let nv = ((v + 4.0) as usize / 8 * 8).max(8);
    if (nv as f64) < 0.9 * v {
        nv + 8
    } else {
        nv
    }
}

pub(crate) const MOBILENET_SETTINGS: [(usize, usize, usize, usize); 7] = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
];

/// The torchvision MobileNetV2 `features` (width multiplier `wm`, `in_channels` inputs) and the
/// channels of its five skip outputs (features.1, .3, .6, .13, .18; strides 2 to 32).
pub fn mobilenet_v2(in_channels: usize, wm: f64) -> (EncoderLayout, [usize; 5]) {
    let c0 = div8(32.0 * wm);
    let last_c = div8(1280.0 * wm.max(1.0));
    let stem = ConvDesc::new(
        "features.0.0",
        Some("features.0.1".into()),
        in_channels,
        c0,
        3,
    )
    .stride(2);
    let mut blocks = Vec::new();
    let mut outs = vec![c0];
    let mut cin = c0;
    for &(t, c, n, s) in &MOBILENET_SETTINGS {
        let cout = div8(c as f64 * wm);
        for i in 0..n {
            let stride = if i == 0 { s } else { 1 };
            let p = format!("features.{}.conv", blocks.len() + 1);
            let hidden = (cin as f64 * t as f64).round() as usize;
            let (expand, j) = if t != 1 {
                let e = ConvDesc::new(
                    &format!("{p}.0.0"),
                    Some(format!("{p}.0.1")),
                    cin,
                    hidden,
                    1,
                );
                (Some(e), 1)
            } else {
                (None, 0)
            };
            let depthwise = ConvDesc::new(
                &format!("{p}.{j}.0"),
                Some(format!("{p}.{j}.1")),
                hidden,
                hidden,
                3,
            )
            .stride(stride)
            .groups(hidden);
            let project = ConvDesc::new(
                &format!("{p}.{}", j + 1),
                Some(format!("{p}.{}", j + 2)),
                hidden,
                cout,
                1,
            );
            blocks.push(InvertedResidual {
                expand,
                depthwise,
                project,
                residual: stride == 1 && cin == cout,
            });
            outs.push(cout);
            cin = cout;
        }
    }
    let last = ConvDesc::new(
        "features.18.0",
        Some("features.18.1".into()),
        cin,
        last_c,
        1,
    );
    outs.push(last_c);
    let skips = MOBILENET_SKIPS.map(|i| outs[i]);
    (EncoderLayout::MobilenetV2 { stem, blocks, last }, skips)
}

impl Layout {
    pub fn new(cfg: &CenetConfig) -> Self {
        let wm = cfg.width_mult;
        let (encoder, skip_channels) = match cfg.encoder {
            EncoderKind::Resnet18 | EncoderKind::Resnet34 => {
                let counts = if cfg.encoder == EncoderKind::Resnet18 {
                    [2, 2, 2, 2]
                } else {
                    [3, 4, 6, 3]
                };
                let ch: Vec<usize> = [64.0, 128.0, 256.0, 512.0]
                    .iter()
                    .map(|c| ((c * wm).round() as usize).max(1))
                    .collect();
                let stem =
                    ConvDesc::new("conv1", Some("bn1".into()), cfg.in_channels, ch[0], 7).stride(2);
                let mut cin = ch[0];
                let mut layers = Vec::new();
                for (li, (&n, &c)) in counts.iter().zip(&ch).enumerate() {
                    let mut blocks = Vec::new();
                    for bi in 0..n {
                        let p = format!("layer{}.{bi}", li + 1);
                        let s = if bi == 0 && li > 0 { 2 } else { 1 };
                        let conv1 = ConvDesc::new(
                            &format!("{p}.conv1"),
                            Some(format!("{p}.bn1")),
                            cin,
                            c,
                            3,
                        )
                        .stride(s);
                        let conv2 =
                            ConvDesc::new(&format!("{p}.conv2"), Some(format!("{p}.bn2")), c, c, 3);
                        let downsample = (s != 1 || cin != c).then(|| {
                            ConvDesc::new(
                                &format!("{p}.downsample.0"),
                                Some(format!("{p}.downsample.1")),
                                cin,
                                c,
                                1,
                            )
                            .stride(s)
                        });
                        blocks.push(BasicBlock {
                            conv1,
                            conv2,
                            downsample,
                        });
                        cin = c;
                    }
                    layers.push(blocks);
                }
                (
                    EncoderLayout::Resnet { stem, layers },
                    [ch[0], ch[0], ch[1], ch[2], ch[3]],
                )
            }
            EncoderKind::MobilenetV2 => mobilenet_v2(cfg.in_channels, wm),
        };
        let trunks: Vec<String> = if cfg.shared_decoder {
            vec!["shared".into()]
        } else {
            ["mask", "u", "v", "w"].map(String::from).to_vec()
        };
        let dch = cfg.decoder_channels;
        let decoder = trunks
            .iter()
            .map(|t| {
                let mut cin = skip_channels[4];
                (0..5)
                    .map(|k| {
                        let skip = if k < 4 { skip_channels[3 - k] } else { 0 };
                        let p = format!("decoder.{t}.{k}");
                        let d = ConvDesc::new(
                            &format!("{p}.conv"),
                            Some(format!("{p}.norm")),
                            cin + skip,
                            dch[k],
                            3,
                        );
                        cin = dch[k];
                        d
                    })
                    .collect()
            })
            .collect();
        let heads = ["mask", "u", "v", "w"].map(|h| {
            let mut d = ConvDesc::new(
                &format!("head.{h}"),
                None,
                dch[4],
                if h == "mask" { 2 } else { cfg.bins },
                1,
            );
            d.bias = Some(format!("head.{h}.bias"));
            d
        });
        Self {
            encoder,
            skip_channels,
            trunks,
            decoder,
            heads,
        }
    }

    /// Every convolution, encoder first.
    pub fn convs(&self) -> Vec<&ConvDesc> {
        let mut v = Vec::new();
        match &self.encoder {
            EncoderLayout::Resnet { stem, layers } => {
                v.push(stem);
                for b in layers.iter().flatten() {
                    v.push(&b.conv1);
                    v.push(&b.conv2);
                    v.extend(b.downsample.as_ref());
                }
            }
            EncoderLayout::MobilenetV2 { stem, blocks, last } => {
                v.push(stem);
                for b in blocks {
                    v.extend(b.expand.as_ref());
                    v.push(&b.depthwise);
                    v.push(&b.project);
                }
                v.push(last);
            }
        }
        v.extend(self.decoder.iter().flatten());
        v.extend(self.heads.iter());
        v
    }

    /// Names, shapes and roles of every parameter tensor.
    pub fn params(&self, norm: NormKind) -> Vec<(String, Vec<usize>, ParamRole)> {
        let mut out = Vec::new();
        for c in self.convs() {
            out.push((
                c.weight.clone(),
                c.weight_shape().to_vec(),
                ParamRole::ConvWeight,
            ));
            if let Some(b) = &c.bias {
                out.push((b.clone(), vec![c.cout], ParamRole::ConvBias));
            }
            if let Some(p) = &c.norm {
                out.push((format!("{p}.weight"), vec![c.cout], ParamRole::NormWeight));
                out.push((format!("{p}.bias"), vec![c.cout], ParamRole::NormBias));
                if norm == NormKind::Batch {
                    out.push((
                        format!("{p}.running_mean"),
                        vec![c.cout],
                        ParamRole::RunningMean,
                    ));
                    out.push((
                        format!("{p}.running_var"),
                        vec![c.cout],
                        ParamRole::RunningVar,
                    ));
                }
            }
        }
        out
    }

    /// Multiply-adds × 2 of one forward pass per image of `size × size` (convolutions only).
    pub fn flops(&self, size: usize) -> f64 {
        // Input side of every conv, from its stride position in the network.
        let mut total = 0.0;
        let mut enc = |c: &ConvDesc, h: usize| {
            total += c.flops(h, h);
        };
        match &self.encoder {
            EncoderLayout::Resnet { stem, layers } => {
                enc(stem, size);
                let mut h = size / 4;
                for (li, l) in layers.iter().enumerate() {
                    for (bi, b) in l.iter().enumerate() {
                        let hin = h;
                        if bi == 0 && li > 0 {
                            h /= 2;
                        }
                        enc(&b.conv1, hin);
                        enc(&b.conv2, h);
                        if let Some(d) = &b.downsample {
                            enc(d, hin);
                        }
                    }
                }
            }
            EncoderLayout::MobilenetV2 { stem, blocks, last } => {
                enc(stem, size);
                let mut h = size / 2;
                for b in blocks {
                    if let Some(e) = &b.expand {
                        enc(e, h);
                    }
                    enc(&b.depthwise, h);
                    h /= b.depthwise.stride;
                    enc(&b.project, h);
                }
                enc(last, h);
            }
        }
        for t in &self.decoder {
            for (k, c) in t.iter().enumerate() {
                total += c.flops(size >> (4 - k), size >> (4 - k));
            }
        }
        for c in &self.heads {
            total += c.flops(size, size);
        }
        total
    }
}
