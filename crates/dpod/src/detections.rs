//! The built-in detector over a BOP scene: BOP default-detections JSON out, and recall at IoU
//! 0.5 / mean IoU against the ground truth's `bbox_visib` (the detector issue's report).
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use dpod_data::Scene;
use dpod_detect::{detection_metrics, DetectionMetrics};
use serde::Serialize;

use crate::estimate::BuiltinDetector;
use crate::pipeline::Detection;

/// The detections of one image.
#[derive(Clone, Debug)]
pub struct DetectedImage {
    pub scene_id: u32,
    pub im_id: u32,
    /// `[x, y, w, h]` boxes (w = x1 − x0 of the box's pixel extent), best first.
    pub detections: Vec<Detection>,
    /// Detector time (preprocessing, network, decoding, NMS), s.
    pub seconds: f64,
}

/// Runs `det` on every image of `scene`, calling `each` after each.
pub fn detect_scene(
    det: &mut BuiltinDetector,
    scene: &Scene,
    mut each: impl FnMut(&DetectedImage),
) -> Result<Vec<DetectedImage>> {
    let mut out = Vec::new();
    for im in scene.image_ids() {
        let path = scene.rgb_path(im)?;
        let rgb = dpod_data::load_rgb(&path)?;
        let img = image::RgbImage::from_raw(rgb.width, rgb.height, rgb.data)
            .with_context(|| format!("{}: RGB buffer", path.display()))?;
        let t = Instant::now();
        let detections = det
            .detect(&img)
            .with_context(|| format!("detecting objects in {}", path.display()))?;
        let d = DetectedImage {
            scene_id: scene.scene_id,
            im_id: im,
            detections,
            seconds: t.elapsed().as_secs_f64(),
        };
        each(&d);
        out.push(d);
    }
    Ok(out)
}

#[derive(Serialize)]
struct BopDetectionOut {
    scene_id: u32,
    image_id: u32,
    category_id: u32,
    bbox: [f64; 4],
    score: f64,
    time: f64,
}

/// Writes BOP default-detections JSON (what `dpod estimate --detections FILE` reads).
pub fn write_bop_detections(path: &Path, images: &[DetectedImage]) -> Result<()> {
    let list: Vec<BopDetectionOut> = images
        .iter()
        .flat_map(|im| {
            im.detections.iter().map(|d| BopDetectionOut {
                scene_id: im.scene_id,
                image_id: im.im_id,
                category_id: d.obj_id,
                bbox: d.bbox,
                score: d.score,
                time: im.seconds,
            })
        })
        .collect();
    dpod_data::write_atomic(path, serde_json::to_string_pretty(&list)?.as_bytes())
        .with_context(|| format!("writing {}", path.display()))
}

/// Detection quality overall and per object.
#[derive(Clone, Debug, Serialize)]
pub struct DetectionReport {
    pub overall: DetectionMetrics,
    pub per_object: BTreeMap<u32, DetectionMetrics>,
    pub images: usize,
    pub seconds_per_image: f64,
    /// The recall against a baseline's detections of the same images, when one was given
    /// (`dpod detect --baseline`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub comparison: Option<dpod_eval::compare::Comparison>,
}

/// One image's boxes and targets as the detection metrics take them: class indices into the
/// detector's `objects`, `[x0, y0, x1, y1]` pixel extents.
struct ScoredImage {
    scene_id: u32,
    im_id: u32,
    dets: Vec<dpod_detect::Detection>,
    truth: Vec<(usize, [f32; 4])>,
}

/// The boxes and targets of every image of `scenes`: every instance of one of `objects` with
/// visible pixels (`bbox_visib`, as a pixel extent `[x, y, x + w + 1, y + h + 1]`) is a
/// target.
fn scored_images(
    scenes: &[(&Scene, &[DetectedImage])],
    objects: &[u32],
) -> Result<Vec<ScoredImage>> {
    let class = |id: u32| objects.iter().position(|&o| o == id);
    let mut out = Vec::new();
    for (scene, images) in scenes {
        let info = scene.gt_info.as_ref().with_context(|| {
            format!(
                "{}: scoring detections needs scene_gt_info.json",
                scene.dir.display()
            )
        })?;
        for im in images.iter() {
            let gt = scene
                .gt
                .get(&im.im_id)
                .map(Vec::as_slice)
                .unwrap_or_default();
            let gi = info.get(&im.im_id).map(Vec::as_slice).unwrap_or_default();
            let truth: Vec<(usize, [f32; 4])> = gt
                .iter()
                .zip(gi)
                .filter_map(|(g, i)| {
                    let b = i.bbox_visib;
                    let c = class(g.obj_id)?;
                    (i.px_count_visib > 0 && b[2] >= 0 && b[3] >= 0).then_some((
                        c,
                        [
                            b[0] as f32,
                            b[1] as f32,
                            (b[0] + b[2] + 1) as f32,
                            (b[1] + b[3] + 1) as f32,
                        ],
                    ))
                })
                .collect();
            let dets: Vec<dpod_detect::Detection> = im
                .detections
                .iter()
                .filter_map(|d| {
                    Some(dpod_detect::Detection {
                        class: class(d.obj_id)?,
                        score: d.score as f32,
                        bbox: [
                            d.bbox[0] as f32,
                            d.bbox[1] as f32,
                            (d.bbox[0] + d.bbox[2]) as f32,
                            (d.bbox[1] + d.bbox[3]) as f32,
                        ],
                    })
                })
                .collect();
            out.push(ScoredImage {
                scene_id: scene.scene_id,
                im_id: im.im_id,
                dets,
                truth,
            });
        }
    }
    Ok(out)
}

/// The recall at IoU 0.5 of `images` split by image, as [`dpod_eval::compare`] takes it: per
/// image and object (its targets, the targets found), for a paired comparison of two
/// detectors on the same scenes. Matching pairs only boxes and targets of one class, so the
/// per-object counts add up to [`score_detections`]' recall.
pub fn recall_by_image(
    scenes: &[(&Scene, &[DetectedImage])],
    objects: &[u32],
) -> Result<Vec<dpod_eval::compare::ImageScore>> {
    Ok(scored_images(scenes, objects)?
        .into_iter()
        .map(|im| {
            let mut per_object = BTreeMap::new();
            for (c, &id) in objects.iter().enumerate() {
                let t: Vec<_> = im.truth.iter().filter(|x| x.0 == c).copied().collect();
                if t.is_empty() {
                    continue;
                }
                let d: Vec<_> = im.dets.iter().filter(|d| d.class == c).copied().collect();
                let m = detection_metrics(&[d], &[t]);
                let found = (m.recall * m.objects as f64).round();
                per_object.insert(id, (m.objects, found));
            }
            dpod_eval::compare::ImageScore {
                scene_id: im.scene_id,
                im_id: im.im_id,
                per_object,
            }
        })
        .collect())
}

/// Scores `images` against `scene`'s ground truth: every instance of one of `objects` with
/// visible pixels (`bbox_visib`, as a pixel extent `[x, y, x + w + 1, y + h + 1]`) is a
/// target; the best box of its object in the image is matched to it.
pub fn score_detections(
    scenes: &[(&Scene, &[DetectedImage])],
    objects: &[u32],
) -> Result<DetectionReport> {
    let secs: f64 = scenes
        .iter()
        .flat_map(|(_, images)| images.iter().map(|im| im.seconds))
        .sum();
    let (dets, truth): (Vec<_>, Vec<_>) = scored_images(scenes, objects)?
        .into_iter()
        .map(|im| (im.dets, im.truth))
        .unzip();
    let mut per_object = BTreeMap::new();
    for (c, &id) in objects.iter().enumerate() {
        let only = |v: &Vec<dpod_detect::Detection>| -> Vec<dpod_detect::Detection> {
            v.iter().filter(|d| d.class == c).copied().collect()
        };
        let d: Vec<_> = dets.iter().map(only).collect();
        let t: Vec<_> = truth
            .iter()
            .map(|v| v.iter().filter(|x| x.0 == c).copied().collect())
            .collect();
        let m = detection_metrics(&d, &t);
        if m.objects > 0 {
            per_object.insert(id, m);
        }
    }
    Ok(DetectionReport {
        overall: detection_metrics(&dets, &truth),
        per_object,
        images: dets.len(),
        seconds_per_image: secs / dets.len().max(1) as f64,
        comparison: None,
    })
}
