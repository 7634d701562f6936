//! Whole-image detection: letterbox, forward, decode, per-class NMS, the best boxes per class.
use image::RgbImage;

use crate::{decode, image_input, DetectError, Detection, Detector, NmsKernel};

/// Post-processing of [`Detector::detect`].
#[derive(Clone, Debug, PartialEq)]
pub struct DetectOptions {
    /// Minimum score per class (one value for all when it has one element).
    pub score_thresholds: Vec<f32>,
    /// Boxes of one class overlapping a better one by more than this are suppressed.
    pub iou_threshold: f32,
    /// Keep at most this many boxes per class and image (LM-O and BOP's single-instance
    /// datasets: 1).
    pub max_per_class: usize,
}

impl Default for DetectOptions {
    fn default() -> Self {
        Self {
            score_thresholds: vec![0.1],
            iou_threshold: 0.45,
            max_per_class: 10,
        }
    }
}

impl Detector {
    /// Detections of each image, in image pixels, best first. Images may differ in size; they
    /// run in one batch.
    pub fn detect(
        &mut self,
        images: &[&RgbImage],
        opts: &DetectOptions,
    ) -> Result<Vec<Vec<Detection>>, DetectError> {
        let classes = self.config().classes();
        let thr: Vec<f32> = match opts.score_thresholds.len() {
            1 => vec![opts.score_thresholds[0]; classes],
            k if k == classes => opts.score_thresholds.clone(),
            k => {
                return Err(DetectError::Config(format!(
                    "{k} score thresholds for {classes} classes"
                )))
            }
        };
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let mut input = Vec::new();
        let mut boxes = Vec::new();
        for (i, im) in images.iter().enumerate() {
            if im.width() == 0 || im.height() == 0 {
                return Err(DetectError::Input(format!("image {i} is empty")));
            }
            let (x, lb) = image_input(self.config(), im);
            input.extend_from_slice(&x);
            boxes.push(lb);
        }
        let heads = self.forward(&input, images.len())?;
        let nms = NmsKernel::new(self.context().clone());
        let mut out = Vec::new();
        for (i, lb) in boxes.iter().enumerate() {
            let cand = decode(self.config(), &heads, images.len(), i, &thr);
            let kept = nms.run(&cand, opts.iou_threshold)?;
            let mut per_class = vec![0usize; classes];
            let mut dets = Vec::new();
            for k in kept {
                let d = cand[k];
                if per_class[d.class] < opts.max_per_class {
                    per_class[d.class] += 1;
                    let (w, h) = (images[i].width() as f32, images[i].height() as f32);
                    let b = lb.to_image(d.bbox);
                    dets.push(Detection {
                        bbox: [
                            b[0].clamp(0.0, w),
                            b[1].clamp(0.0, h),
                            b[2].clamp(0.0, w),
                            b[3].clamp(0.0, h),
                        ],
                        ..d
                    });
                }
            }
            out.push(dets);
        }
        Ok(out)
    }
}
