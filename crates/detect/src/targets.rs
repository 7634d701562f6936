//! Training targets of the detection loss (YOLOv3's assignment): each ground-truth box is
//! assigned to the one anchor (over both heads) whose shape fits it best, at the cell holding
//! its centre; every other slot is a negative for objectness, except slots that should not be
//! punished for firing: other anchors at the box's centre cells whose shape overlaps the box
//! by more than [`IGNORE_IOU`] (a static version of YOLOv3's ignore rule, which uses the
//! predicted boxes), and the centre cells of boxes too occluded to be labelled.
use crate::config::{DetectorConfig, ANCHORS_PER_SCALE, STRIDES};

/// Anchors whose centred IoU with a box exceeds this are not negatives at its centre cell.
pub const IGNORE_IOU: f64 = 0.5;

/// A labelled box in network-input pixels `[x0, y0, x1, y1]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GtBox {
    pub class: usize,
    pub bbox: [f32; 4],
}

/// The labels of one training image.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ImageTargets {
    pub boxes: Vec<GtBox>,
    /// Visible but unlabelled objects (e.g. mostly occluded): their centre cells are neither
    /// positives nor negatives.
    pub ignore: Vec<[f32; 4]>,
}

/// IoU of two boxes of sizes `a` and `b` sharing their centre.
pub fn centred_iou(a: [f64; 2], b: [f64; 2]) -> f64 {
    let inter = a[0].min(b[0]) * a[1].min(b[1]);
    let union = a[0] * a[1] + b[0] * b[1] - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

fn cell(cfg: &DetectorConfig, s: usize, b: &[f32; 4]) -> (usize, usize, f64, f64) {
    let (gh, gw) = cfg.grid(s);
    let st = STRIDES[s] as f64;
    let cx = 0.5 * (b[0] + b[2]) as f64 / st;
    let cy = 0.5 * (b[1] + b[3]) as f64 / st;
    let ix = (cx.floor().max(0.0) as usize).min(gw - 1);
    let iy = (cy.floor().max(0.0) as usize).min(gh - 1);
    (
        iy,
        ix,
        (cx - ix as f64).clamp(0.0, 1.0),
        (cy - iy as f64).clamp(0.0, 1.0),
    )
}

/// The 8-float slot targets `[tx, ty, tw, th, box_w, obj_t, obj_w, cls]` of both heads for a
/// batch (slot order as `dpod_nn::Recorder::detection_loss` reads them): the positive of a box
/// has the centre's offset in its cell, `ln(size / anchor)`, box weight `2 − area / input
/// area` (YOLOv3's emphasis on small boxes), objectness 1 and its class; negatives have
/// objectness 0; ignored slots weight 0. When two boxes claim one slot the later one keeps it.
pub fn build_targets(cfg: &DetectorConfig, images: &[ImageTargets]) -> [Vec<f32>; 2] {
    let n = images.len();
    let mut out: [Vec<f32>; 2] = [0, 1].map(|s| {
        let (gh, gw) = cfg.grid(s);
        let mut v = Vec::with_capacity(8 * n * gh * gw * ANCHORS_PER_SCALE);
        for _ in 0..n * gh * gw * ANCHORS_PER_SCALE {
            v.extend_from_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0]);
        }
        v
    });
    let area = (cfg.input_width * cfg.input_height) as f64;
    let slot = |s: usize, i: usize, iy: usize, ix: usize, a: usize| {
        let (gh, gw) = cfg.grid(s);
        8 * (((i * gh + iy) * gw + ix) * ANCHORS_PER_SCALE + a)
    };
    for (i, im) in images.iter().enumerate() {
        for b in &im.ignore {
            for (s, o) in out.iter_mut().enumerate() {
                let (iy, ix, _, _) = cell(cfg, s, b);
                for a in 0..ANCHORS_PER_SCALE {
                    let k = slot(s, i, iy, ix, a);
                    if o[k + 5] == 0.0 {
                        o[k + 6] = 0.0;
                    }
                }
            }
        }
        for g in &im.boxes {
            let b = g.bbox;
            let wh = [
                ((b[2] - b[0]) as f64).max(1e-3),
                ((b[3] - b[1]) as f64).max(1e-3),
            ];
            let ious: Vec<f64> = cfg
                .anchors
                .iter()
                .map(|a| centred_iou(wh, [a[0] as f64, a[1] as f64]))
                .collect();
            let best = (0..ious.len())
                .max_by(|&x, &y| ious[x].total_cmp(&ious[y]).then(y.cmp(&x)))
                .expect("anchors");
            for (k, &iou) in ious.iter().enumerate() {
                if k == best || iou <= IGNORE_IOU {
                    continue;
                }
                let (s, a) = (k / ANCHORS_PER_SCALE, k % ANCHORS_PER_SCALE);
                let (iy, ix, _, _) = cell(cfg, s, &b);
                let j = slot(s, i, iy, ix, a);
                if out[s][j + 5] == 0.0 {
                    out[s][j + 6] = 0.0;
                }
            }
            let (s, a) = (best / ANCHORS_PER_SCALE, best % ANCHORS_PER_SCALE);
            let (iy, ix, fx, fy) = cell(cfg, s, &b);
            let an = cfg.anchors[best];
            let j = slot(s, i, iy, ix, a);
            out[s][j..j + 8].copy_from_slice(&[
                fx as f32,
                fy as f32,
                (wh[0] / an[0] as f64).ln() as f32,
                (wh[1] / an[1] as f64).ln() as f32,
                (2.0 - wh[0] * wh[1] / area) as f32,
                1.0,
                1.0,
                g.class as f32,
            ]);
        }
    }
    out
}
