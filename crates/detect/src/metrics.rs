//! Detection quality against labelled boxes: recall at IoU 0.5, mean IoU, precision.
use serde::{Deserialize, Serialize};

use crate::{iou, Detection};

/// Detection quality on a labelled set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DetectionMetrics {
    /// Objects matched by a box of their class with IoU >= 0.5 (greedy one-to-one matching in
    /// descending score order, each box to the unmatched object it overlaps most).
    pub recall: f64,
    /// Mean over objects of the best IoU of any box of their class (0 without one).
    pub mean_iou: f64,
    /// Matched boxes over all boxes.
    pub precision: f64,
    pub objects: usize,
}

/// Scores `detections` (per image) against `truth` (per image, (class, box)).
pub fn detection_metrics(
    detections: &[Vec<Detection>],
    truth: &[Vec<(usize, [f32; 4])>],
) -> DetectionMetrics {
    let (mut matched, mut objects, mut iou_sum, mut boxes) = (0usize, 0usize, 0.0, 0usize);
    for (dets, gts) in detections.iter().zip(truth) {
        objects += gts.len();
        boxes += dets.len();
        for (c, b) in gts {
            iou_sum += dets
                .iter()
                .filter(|d| d.class == *c)
                .map(|d| iou(&d.bbox, b))
                .fold(0.0, f64::max);
        }
        let mut order: Vec<usize> = (0..dets.len()).collect();
        order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
        let mut taken = vec![false; gts.len()];
        for k in order {
            let d = &dets[k];
            let best = gts
                .iter()
                .enumerate()
                .filter(|(j, (c, _))| !taken[*j] && *c == d.class)
                .map(|(j, (_, b))| (j, iou(&d.bbox, b)))
                .filter(|(_, v)| *v >= 0.5)
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)));
            if let Some((j, _)) = best {
                taken[j] = true;
                matched += 1;
            }
        }
    }
    let frac = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    DetectionMetrics {
        recall: frac(matched, objects),
        mean_iou: if objects > 0 {
            iou_sum / objects as f64
        } else {
            0.0
        },
        precision: frac(matched, boxes),
        objects,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(class: usize, score: f32, bbox: [f32; 4]) -> Detection {
        Detection { class, score, bbox }
    }

    #[test]
    fn greedy_matching_counts_each_object_once() {
        let gts = vec![(0, [0.0, 0.0, 10.0, 10.0]), (0, [20.0, 0.0, 30.0, 10.0])];
        // Two boxes on the first object (the second is a duplicate), one on nothing, one of
        // the wrong class on the second object.
        let dets = vec![
            det(0, 0.9, [0.0, 0.0, 10.0, 10.0]),
            det(0, 0.8, [1.0, 0.0, 10.0, 10.0]),
            det(0, 0.7, [50.0, 50.0, 60.0, 60.0]),
            det(1, 0.95, [20.0, 0.0, 30.0, 10.0]),
        ];
        let m = detection_metrics(&[dets], &[gts]);
        assert_eq!(m.objects, 2);
        assert!((m.recall - 0.5).abs() < 1e-12, "{m:?}");
        assert!((m.precision - 0.25).abs() < 1e-12, "{m:?}");
        // Best IoUs: 1 for the first object, 0 for the second (no box of its class).
        assert!((m.mean_iou - 0.5).abs() < 1e-12, "{m:?}");
    }

    #[test]
    fn nothing_to_find_scores_zero_not_nan() {
        let m = detection_metrics(&[vec![]], &[vec![]]);
        assert_eq!(
            (m.recall, m.mean_iou, m.precision, m.objects),
            (0.0, 0.0, 0.0, 0)
        );
    }
}
