//! CENet's input and output sides (paper, "CENet" and "Implementation Details"): square crops
//! of detections with their crop ↔ image transform, the depth input parameterisation (eq. 8),
//! and decoding per-pixel mask and NOCS predictions into 2D–3D / 3D–3D correspondences.
//!
//! The network itself is [`Cenet`] (on `dpod-nn`), built from a [`CenetConfig`] and
//! [`CenetWeights`]; [`Cenet::forward`] runs all crops of an image in one submission and returns
//! a [`CenetOutput`] (foreground probability, argmax bins with neighbour probabilities → NOCS
//! map with optional sub-bin refinement, per-pixel confidence).
//!
//! # CENet architecture and tensor names
//!
//! - **Config** ([`CenetConfig`]): serialised as JSON in the safetensors `__metadata__` under
//!   the key [`CONFIG_METADATA_KEY`] (`"dpod_cenet_config"`); [`CenetWeights::load`] reads it
//!   back, [`CenetWeights::load_with_config`] takes it from the caller.
//! - **Encoder** (torchvision names and OIHW shapes, so PyTorch state dicts load directly):
//!   ResNet-18/34 `conv1.weight`, `bn1.{weight,bias,running_mean,running_var}`,
//!   `layer{1..4}.{b}.conv{1,2}.weight`, `.bn{1,2}.*`, `.downsample.0.weight`,
//!   `.downsample.1.*`; MobileNetV2 `features.0.0.weight`, `features.0.1.*`,
//!   `features.{i}.conv.{0.0,0.1,1.0,1.1,2,3}.*` (block 1: `conv.{0.0,0.1,1,2}`),
//!   `features.18.{0,1}.*`. Skip features at strides 2, 4, 8, 16, 32: ResNet relu(bn1(conv1)),
//!   layer1..layer4; MobileNetV2 outputs of features.1, .3, .6, .13, .18.
//! - **Decoder** trunk `t` (`shared`, or `mask`, `u`, `v`, `w` — the paper's four decoders),
//!   stages `k = 0..5` (output strides 16, 8, 4, 2, 1): bilinear ×2 upsampling
//!   (align_corners=False) of the previous stage (stage 0: the stride-32 feature), channel
//!   concatenation `[upsampled, skip]` with the stride-matching skip (none at stage 4), then ONE
//!   conv 3×3 (pad 1, no bias) + norm + ReLU: `decoder.{t}.{k}.conv.weight`
//!   `[decoder_channels[k], cin, 3, 3]`, `decoder.{t}.{k}.norm.{weight,bias}` (+
//!   `running_mean`, `running_var` for BatchNorm).
//! - **Heads** 1×1 convs with bias on the stride-1 trunk output: `head.mask.{weight,bias}`
//!   (2 logits: background, foreground), `head.{u,v,w}.{weight,bias}` (`bins` logits).
//! - **Norm**: BatchNorm (eps 1e-5) is folded into the convolutions; InstanceNorm (affine, eps
//!   1e-5, biased variance) runs after the convolution. The encoder's norms are of the same kind
//!   (torchvision `norm_layer`), with the same names.
//! - **Weights**: [`CenetWeights::init`] is deterministic from a seed (documented splitmix64 in
//!   [`splitmix_uniform`], Kaiming-uniform conv weights); [`CenetWeights::load_encoder`] loads
//!   torchvision encoder weights (e.g. the pretrained MobileNetV2 features).
mod config;
mod crop;
mod decode;
mod depth_input;
pub mod layout;
pub mod net;
mod train_net;
mod weights;

pub use config::{CenetConfig, EncoderKind, NormKind, CONFIG_METADATA_KEY};
pub use net::{Cenet, CenetLogits, CenetOutput, Feature};
pub use train_net::{AdamMoments, StepLoss, StepProfile, TrainTargets, TrainableCenet};
pub use weights::{fnv1a64, from_bf16, splitmix_uniform, to_bf16, CenetWeights, InitMode, Storage};

pub use crop::{crop_rgb, CropBox, CropTransform, IMAGENET_MEAN, IMAGENET_STD};
pub use decode::{decode_correspondences, refine_bin, CropPrediction, DecodeOptions};
pub use depth_input::{fill_holes_nearest, local_mean_subtract, prepare_depth_crop};

/// Errors of the crop and decoding steps.
#[derive(Debug, thiserror::Error)]
pub enum CenetError {
    #[error("box {0:?} is empty or not finite")]
    BadBox([f64; 4]),
    #[error("image of {width}x{height} has {len} values, expected {expected}")]
    ImageSize {
        width: usize,
        height: usize,
        len: usize,
        expected: usize,
    },
    #[error("prediction maps: {0}")]
    Prediction(String),
}

/// Errors of building, loading and running the network.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("config: {0}")]
    Config(String),
    #[error("weights: {0}")]
    Weights(String),
    #[error(transparent)]
    Nn(#[from] dpod_nn::NnError),
    #[error(transparent)]
    Gpu(#[from] dpod_gpu::GpuError),
}
