//! Greedy per-class non-maximum suppression: an f64 reference and a GPU kernel that computes the
//! pairwise suppression bitmask (torchvision's CUDA scheme) followed by a sequential CPU scan.
use std::sync::Arc;

use dpod_gpu::{GpuBuffer, GpuContext, UniformBuffer};

use crate::boxes::{iou, Detection};
use crate::DetectError;

const SHADER: &str = "detect/nms_mask.wgsl";
const WORKGROUP: u32 = 64;

/// Indices of `dets` by descending score, ties by ascending index. Scores compare by
/// `f32::total_cmp` with `-0.0` taken as `0.0` (a total order even with NaN).
fn score_order(dets: &[Detection]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| {
        let (sa, sb) = (dets[a].score + 0.0, dets[b].score + 0.0);
        sb.total_cmp(&sa).then(a.cmp(&b))
    });
    order
}

/// Words per mask row for `n` boxes.
fn words_per_row(n: usize) -> usize {
    n.div_ceil(32)
}

/// Greedy per-class NMS in f64: visits the detections by descending score (ties: lower index
/// first) and keeps one unless an already kept detection of the same class overlaps it with
/// [`iou`] `> iou_threshold`. Returns the kept indices into `dets`, by descending score.
pub fn nms_reference(dets: &[Detection], iou_threshold: f64) -> Vec<usize> {
    let mut kept: Vec<usize> = Vec::new();
    for i in score_order(dets) {
        let suppressed = kept.iter().any(|&k| {
            dets[k].class == dets[i].class && iou(&dets[k].bbox, &dets[i].bbox) > iou_threshold
        });
        if !suppressed {
            kept.push(i);
        }
    }
    kept
}

/// The suppression bitmask of `dets` taken in the order given (no sorting), in f64: row `i` has
/// `ceil(n / 32)` u32 words, and bit `j % 32` of word `j / 32` is set iff `j > i`, the classes
/// of `i` and `j` are equal and `iou(i, j) > iou_threshold`. Rows are concatenated. This is what
/// [`NmsKernel::suppression_mask`] computes in f32.
pub fn nms_mask_reference(dets: &[Detection], iou_threshold: f64) -> Vec<u32> {
    let n = dets.len();
    let words = words_per_row(n);
    let mut mask = vec![0u32; n * words];
    for i in 0..n {
        for j in i + 1..n {
            if dets[i].class == dets[j].class && iou(&dets[i].bbox, &dets[j].bbox) > iou_threshold {
                mask[i * words + j / 32] |= 1 << (j % 32);
            }
        }
    }
    mask
}

/// Checks that every box and score is finite and the classes fit the kernel's u32.
fn check(dets: &[Detection]) -> Result<(), DetectError> {
    for (i, d) in dets.iter().enumerate() {
        if !d.bbox.iter().all(|v| v.is_finite()) {
            return Err(DetectError::Input(format!(
                "NMS: detection {i} has a non-finite box {:?}",
                d.bbox
            )));
        }
        if !d.score.is_finite() {
            return Err(DetectError::Input(format!(
                "NMS: detection {i} has a non-finite score {}",
                d.score
            )));
        }
        if u32::try_from(d.class).is_err() {
            return Err(DetectError::Input(format!(
                "NMS: detection {i} has class {} (at most {} supported)",
                d.class,
                u32::MAX
            )));
        }
    }
    Ok(())
}

/// CPU mirror of `NmsParams` in nms_mask.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuNmsParams {
    n: u32,
    words: u32,
    threshold: f32,
    _pad: u32,
}

/// GPU non-maximum suppression with the same contract as [`nms_reference`], the IoU computed
/// in f32 (pairs whose IoU is within a few f32 rounding errors of the threshold may decide
/// differently from the f64 reference).
pub struct NmsKernel {
    ctx: Arc<GpuContext>,
    poison: bool,
}

impl NmsKernel {
    pub fn new(ctx: Arc<GpuContext>) -> Self {
        Self { ctx, poison: false }
    }

    /// With poisoning on, the mask buffer is filled with all-ones before the kernel runs, so a
    /// word the kernel fails to write shows up as suppression (for tests).
    pub fn set_poison(&mut self, on: bool) {
        self.poison = on;
    }

    /// Greedy per-class NMS of `dets`: the kept indices into `dets`, by descending score (ties:
    /// lower index first), a detection being suppressed by a kept one of the same class with
    /// IoU `> iou_threshold`. Errors on a non-finite box, score or threshold (naming the index).
    pub fn run(&self, dets: &[Detection], iou_threshold: f32) -> Result<Vec<usize>, DetectError> {
        check(dets)?;
        if dets.is_empty() {
            check_threshold(iou_threshold)?;
            return Ok(Vec::new());
        }
        let order = score_order(dets);
        let sorted: Vec<Detection> = order.iter().map(|&i| dets[i]).collect();
        let mask = self.suppression_mask(&sorted, iou_threshold)?;
        let n = sorted.len();
        let words = words_per_row(n);
        let mut removed = vec![0u32; words];
        let mut kept = Vec::new();
        for i in 0..n {
            if removed[i / 32] & (1 << (i % 32)) == 0 {
                kept.push(order[i]);
                let row = &mask[i * words..(i + 1) * words];
                for (r, m) in removed.iter_mut().zip(row) {
                    *r |= m;
                }
            }
        }
        Ok(kept)
    }

    /// The suppression bitmask of `dets` in the order given, computed on the GPU in f32; the
    /// layout and meaning are those of [`nms_mask_reference`].
    pub fn suppression_mask(
        &self,
        dets: &[Detection],
        iou_threshold: f32,
    ) -> Result<Vec<u32>, DetectError> {
        check(dets)?;
        check_threshold(iou_threshold)?;
        let n = dets.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        let words = words_per_row(n);
        let cells = n
            .checked_mul(words)
            .filter(|&c| c <= u32::MAX as usize)
            .ok_or_else(|| {
                DetectError::Input(format!(
                    "NMS: {n} detections need a {n} x {words} word mask, more than the \
                     kernel indexes"
                ))
            })?;
        let ctx = &self.ctx;
        let boxes: Vec<[f32; 4]> = dets.iter().map(|d| d.bbox).collect();
        let classes: Vec<u32> = dets.iter().map(|d| d.class as u32).collect();
        let params = UniformBuffer::new(
            ctx,
            "nms params",
            &GpuNmsParams {
                n: n as u32,
                words: words as u32,
                threshold: iou_threshold,
                _pad: 0,
            },
        );
        let boxes_buf = GpuBuffer::from_vec(ctx, "nms boxes", &boxes)?;
        let classes_buf = GpuBuffer::from_vec(ctx, "nms classes", &classes)?;
        let mask_buf = GpuBuffer::<u32>::zeros(ctx, "nms mask", &[n, words])?;
        if self.poison {
            mask_buf.fill(ctx, u32::MAX);
        }
        let mut b = ctx.batch("nms mask");
        b.dispatch(
            SHADER,
            "nms_mask",
            &[
                params.binding(),
                boxes_buf.binding(),
                classes_buf.binding(),
                mask_buf.binding(),
            ],
            ctx.grid_1d(cells as u64, WORKGROUP),
        )?;
        b.submit();
        Ok(mask_buf.read(ctx)?)
    }
}

fn check_threshold(t: f32) -> Result<(), DetectError> {
    if t.is_finite() {
        Ok(())
    } else {
        Err(DetectError::Input(format!(
            "NMS: the IoU threshold {t} is not finite"
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(class: usize, score: f32, bbox: [f32; 4]) -> Detection {
        Detection { class, score, bbox }
    }

    #[test]
    fn reference_keeps_by_score_per_class() {
        let dets = [
            det(0, 0.5, [0.0, 0.0, 10.0, 10.0]),
            det(0, 0.9, [1.0, 1.0, 11.0, 11.0]), // IoU 81/119 with the first
            det(1, 0.7, [0.0, 0.0, 10.0, 10.0]), // other class: kept
            det(0, 0.6, [20.0, 20.0, 30.0, 30.0]),
            det(0, 0.9, [20.0, 20.0, 30.0, 30.0]), // ties with 1: after it
        ];
        assert_eq!(nms_reference(&dets, 0.5), vec![1, 4, 2]);
        // Above the pair's IoU nothing of box 0 is suppressed.
        assert_eq!(nms_reference(&dets, 0.7), vec![1, 4, 2, 0]);
        assert!(nms_reference(&[], 0.5).is_empty());
    }

    #[test]
    fn greedy_scan_of_the_reference_mask_is_the_reference() {
        // A chain a > b > c where b suppresses c but b is itself suppressed by a: c survives.
        let dets = [
            det(0, 0.9, [0.0, 0.0, 10.0, 10.0]),
            det(0, 0.8, [4.0, 0.0, 14.0, 10.0]),
            det(0, 0.7, [8.0, 0.0, 18.0, 10.0]),
        ];
        assert_eq!(nms_reference(&dets, 0.3), vec![0, 2]);
        let mask = nms_mask_reference(&dets, 0.3);
        assert_eq!(mask, vec![0b010, 0b100, 0]);
    }

    #[test]
    fn order_ignores_the_sign_of_zero() {
        let dets = [
            det(0, 0.0, [0.0; 4]),
            det(0, -0.0, [0.0; 4]),
            det(0, 1.0, [0.0; 4]),
        ];
        assert_eq!(score_order(&dets), vec![2, 0, 1]);
    }
}
