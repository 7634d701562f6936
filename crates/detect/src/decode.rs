//! From head logits to boxes: `x = (cell_x + σ(tx)) · stride`, `w = anchor_w · exp(tw)`, score
//! of class c = σ(objectness) · σ(class logit c) (YOLOv3), kept above a per-class threshold,
//! then per-class NMS.
use crate::config::{DetectorConfig, ANCHORS_PER_SCALE, STRIDES};
use crate::Detection;

fn sigmoid(z: f32) -> f32 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// Candidates of image `i` of a batch of `n` from the heads' NHWC logits (see
/// [`crate::Detector::forward`]), in network-input pixels: every (slot, class) whose score is
/// at least `thresholds[class]` (one per class), boxes clipped to the input.
pub fn decode(
    cfg: &DetectorConfig,
    heads: &[Vec<f32>; 2],
    n: usize,
    i: usize,
    thresholds: &[f32],
) -> Vec<Detection> {
    let per = cfg.per_anchor();
    let classes = cfg.classes();
    let min_thr = thresholds.iter().cloned().fold(f32::INFINITY, f32::min);
    let (iw, ih) = (cfg.input_width as f32, cfg.input_height as f32);
    let mut out = Vec::new();
    for (s, head) in heads.iter().enumerate() {
        let (gh, gw) = cfg.grid(s);
        debug_assert_eq!(head.len(), n * gh * gw * ANCHORS_PER_SCALE * per);
        let st = STRIDES[s] as f32;
        let anchors = cfg.head_anchors(s);
        for y in 0..gh {
            for x in 0..gw {
                for (a, an) in anchors.iter().enumerate() {
                    let k = (((i * gh + y) * gw + x) * ANCHORS_PER_SCALE + a) * per;
                    let z = &head[k..k + per];
                    let obj = sigmoid(z[4]);
                    if obj < min_thr {
                        continue;
                    }
                    let cx = (x as f32 + sigmoid(z[0])) * st;
                    let cy = (y as f32 + sigmoid(z[1])) * st;
                    let w = an[0] * z[2].min(8.0).exp();
                    let h = an[1] * z[3].min(8.0).exp();
                    let bbox = [
                        (cx - 0.5 * w).clamp(0.0, iw),
                        (cy - 0.5 * h).clamp(0.0, ih),
                        (cx + 0.5 * w).clamp(0.0, iw),
                        (cy + 0.5 * h).clamp(0.0, ih),
                    ];
                    for c in 0..classes {
                        let score = obj * sigmoid(z[5 + c]);
                        if score >= thresholds[c] && bbox[2] > bbox[0] && bbox[3] > bbox[1] {
                            out.push(Detection {
                                class: c,
                                score,
                                bbox,
                            });
                        }
                    }
                }
            }
        }
    }
    out
}
