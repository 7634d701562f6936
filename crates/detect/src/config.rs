//! The detector's config, serialised with its weights.
use serde::{Deserialize, Serialize};

use crate::DetectError;

/// Metadata key of the config JSON in a detector's safetensors file.
pub const CONFIG_METADATA_KEY: &str = "dpod_detector_config";
/// Anchors per output scale (YOLOv3-tiny: 3).
pub const ANCHORS_PER_SCALE: usize = 3;
/// Output strides of the two heads, finest first.
pub const STRIDES: [usize; 2] = [16, 32];

/// The feature extractor in front of the detector's neck and heads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Backbone {
    /// Five stride-2 3×3 conv stages (conv + batch norm + ReLU) of `widths[0..5]` channels,
    /// trained from scratch.
    #[default]
    Plain,
    /// torchvision's MobileNetV2 `features.0`–`features.17` (width 1.0, ImageNet-pretrained
    /// weights loadable by [`crate::DetectorWeights::load_backbone`]): the stride-16 features
    /// are the output of `features.13` (96 channels), the stride-32 ones of `features.17`
    /// (320 channels); `widths[0..3]` are unused.
    MobilenetV2,
}

impl Backbone {
    pub fn is_plain(&self) -> bool {
        *self == Backbone::Plain
    }
}

/// A compact YOLOv3-tiny-like detector: a backbone ([`Backbone`]) with features at strides 16
/// and 32, one more 3×3 conv at stride 32 (`widths[4]` channels), a head at stride 32, and a
/// head at stride 16 on the stride-32 features reduced (1×1, `widths[3]`), upsampled ×2
/// (bilinear), concatenated with the stride-16 features and fused (3×3, `widths[3]`). Each
/// head predicts, per cell and anchor, `tx, ty, tw, th`, objectness and one logit per class.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Network input in pixels (multiples of 32); images are letterboxed into it.
    pub input_width: usize,
    pub input_height: usize,
    /// The feature extractor (absent in files written before it existed: plain).
    #[serde(default, skip_serializing_if = "Backbone::is_plain")]
    pub backbone: Backbone,
    /// Channels of the five stride-2 stages of the plain backbone (strides 2, 4, 8, 16, 32);
    /// `widths[3]` and `widths[4]` are also the neck's.
    pub widths: [usize; 5],
    /// BOP object ids in class-index order.
    pub objects: Vec<u32>,
    /// `2 * ANCHORS_PER_SCALE` anchor sizes `[w, h]` in input pixels, ascending area: the first
    /// three belong to the stride-16 head, the rest to the stride-32 head (fitted to the
    /// training boxes by [`crate::fit_anchors`]).
    pub anchors: Vec<[f32; 2]>,
}

impl DetectorConfig {
    pub fn classes(&self) -> usize {
        self.objects.len()
    }

    /// Channels per anchor: box (4) + objectness + classes.
    pub fn per_anchor(&self) -> usize {
        5 + self.classes()
    }

    /// Head output channels.
    pub fn head_channels(&self) -> usize {
        ANCHORS_PER_SCALE * self.per_anchor()
    }

    /// Cells `(h, w)` of head `s` (0: stride 16, 1: stride 32).
    pub fn grid(&self, s: usize) -> (usize, usize) {
        (
            self.input_height / STRIDES[s],
            self.input_width / STRIDES[s],
        )
    }

    /// The anchors of head `s`.
    pub fn head_anchors(&self, s: usize) -> &[[f32; 2]] {
        &self.anchors[s * ANCHORS_PER_SCALE..(s + 1) * ANCHORS_PER_SCALE]
    }

    pub fn validate(&self) -> Result<(), DetectError> {
        let bad = |m: String| Err(DetectError::Config(m));
        if self.input_width == 0
            || self.input_height == 0
            || !self.input_width.is_multiple_of(32)
            || !self.input_height.is_multiple_of(32)
        {
            return bad(format!(
                "input {}×{} must be positive multiples of 32",
                self.input_width, self.input_height
            ));
        }
        if self.widths.iter().any(|&w| w == 0 || !w.is_multiple_of(4)) {
            return bad(format!(
                "widths {:?} must be positive multiples of 4",
                self.widths
            ));
        }
        if self.objects.is_empty() {
            return bad("no objects".into());
        }
        if self.anchors.len() != 2 * ANCHORS_PER_SCALE
            || self
                .anchors
                .iter()
                .any(|a| !(a[0] > 0.0 && a[1] > 0.0 && a[0].is_finite() && a[1].is_finite()))
        {
            return bad(format!(
                "{} anchors {:?}: need {} of positive size",
                self.anchors.len(),
                self.anchors,
                2 * ANCHORS_PER_SCALE
            ));
        }
        Ok(())
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("config serialises")
    }

    pub fn from_json(s: &str) -> Result<Self, DetectError> {
        let c: Self = serde_json::from_str(s)
            .map_err(|e| DetectError::Config(format!("config JSON: {e}")))?;
        c.validate()?;
        Ok(c)
    }
}
