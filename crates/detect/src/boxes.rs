//! Detections and the box overlap they are compared by.

/// One detection: class index (0-based, into the detector's object list), score in [0, 1], box
/// `[x0, y0, x1, y1]` in pixels (`x1 >= x0`, `y1 >= y0`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detection {
    pub class: usize,
    pub score: f32,
    pub bbox: [f32; 4],
}

/// Intersection over union of two `[x0, y0, x1, y1]` boxes, computed in f64.
///
/// A box whose width or height is not positive (empty, inverted or NaN) overlaps nothing: the
/// IoU is 0 when either box is such a box. `shaders/detect/nms_mask.wgsl` mirrors this formula
/// step for step in f32.
pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f64 {
    let [ax0, ay0, ax1, ay1] = a.map(f64::from);
    let [bx0, by0, bx1, by1] = b.map(f64::from);
    let (wa, ha) = (ax1 - ax0, ay1 - ay0);
    let (wb, hb) = (bx1 - bx0, by1 - by0);
    if !(wa > 0.0 && ha > 0.0 && wb > 0.0 && hb > 0.0) {
        return 0.0;
    }
    let iw = (ax1.min(bx1) - ax0.max(bx0)).max(0.0);
    let ih = (ay1.min(by1) - ay0.max(by0)).max(0.0);
    let inter = iw * ih;
    let union = wa * ha + wb * hb - inter;
    inter / union
}

#[cfg(test)]
mod tests {
    use super::iou;

    #[test]
    fn iou_of_known_boxes() {
        let a = [0.0, 0.0, 2.0, 2.0];
        assert_eq!(iou(&a, &a), 1.0);
        // Half of each box overlaps: 2 / (4 + 4 - 2).
        assert!((iou(&a, &[1.0, 0.0, 3.0, 2.0]) - 1.0 / 3.0).abs() < 1e-15);
        // One box inside the other: 1 / 4.
        assert_eq!(iou(&a, &[0.5, 0.5, 1.5, 1.5]), 0.25);
        // Symmetric.
        let b = [0.3, -1.0, 2.5, 1.25];
        assert_eq!(iou(&a, &b), iou(&b, &a));
        // Disjoint and touching boxes.
        assert_eq!(iou(&a, &[3.0, 3.0, 4.0, 4.0]), 0.0);
        assert_eq!(iou(&a, &[2.0, 0.0, 4.0, 2.0]), 0.0);
        // Empty, inverted and NaN boxes overlap nothing, even themselves.
        for e in [
            [1.0, 1.0, 1.0, 2.0],
            [1.0, 1.0, 2.0, 1.0],
            [2.0, 2.0, 0.0, 0.0],
            [f32::NAN, 0.0, 1.0, 1.0],
        ] {
            assert_eq!(iou(&a, &e), 0.0, "{e:?}");
            assert_eq!(iou(&e, &a), 0.0, "{e:?}");
            assert_eq!(iou(&e, &e), 0.0, "{e:?}");
        }
    }
}
