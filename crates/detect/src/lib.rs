//! The 2D detector (paper, first stage; YOLOv3 in its experiments, and the pipeline is
//! agnostic to the detector): a compact YOLOv3-tiny-like single-shot network on the `dpod-nn`
//! kernels ([`DetectorConfig`]) with a plain backbone trained from scratch or the
//! ImageNet-pretrained MobileNetV2 features ([`Backbone`]), trained on synthetic multi-object
//! scenes with the YOLO loss
//! (`dpod_nn::Recorder::detection_loss`, targets by [`build_targets`]), anchors fitted to the
//! training boxes ([`fit_anchors`]), decoded per class ([`decode`]) and pruned by per-class
//! non-maximum suppression on the GPU ([`NmsKernel`], checked against [`nms_reference`]).
mod anchors;
mod boxes;
mod config;
mod decode;
mod detect;
mod error;
mod metrics;
mod net;
mod nms;
mod preprocess;
mod targets;
mod weights;

pub use anchors::fit_anchors;
pub use boxes::{iou, Detection};
pub use config::{Backbone, DetectorConfig, ANCHORS_PER_SCALE, CONFIG_METADATA_KEY, STRIDES};
pub use decode::decode;
pub use detect::DetectOptions;
pub use error::DetectError;
pub use metrics::{detection_metrics, DetectionMetrics};
pub use net::{AdamMoments, Detector, TrainableDetector};
pub use nms::{nms_mask_reference, nms_reference, NmsKernel};
pub use preprocess::{image_input, letterbox_input, Letterbox, MEAN, STD};
pub use targets::{build_targets, centred_iou, GtBox, ImageTargets, IGNORE_IOU};
pub use weights::{backbone_convs, layers, mobilenet_backbone, DetectorWeights, Extra, LayerDesc};
