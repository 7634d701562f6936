//! Poses for every image of a BOP scene: detections (ground-truth boxes, a BOP detections
//! file or the built-in detector) → [`Pipeline`] with trained CENets → BOP results rows with
//! per-stage timings.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use dpod_data::{BopDataset, Scene};
use dpod_eval::Estimate;
use dpod_geometry::{Camera, NocsFrame};
use dpod_gpu::GpuContext;
use serde::{Deserialize, Serialize};

use crate::pipeline::{CenetPredictor, Detection, ImageInput, Pipeline, PoseEstimate};

/// `--models CONFIG`: which trained network serves which object. Paths are relative to the
/// file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworksConfig {
    /// Object id → CENet weights (`dpod train`'s `model.safetensors`).
    pub networks: BTreeMap<u32, PathBuf>,
    /// The 2D detector (`dpod train --task detect`'s `detector.safetensors`) for
    /// `--detections builtin`.
    #[serde(default)]
    pub detector: Option<PathBuf>,
    /// Boxes per object and image the detector keeps (1: BOP's single-instance datasets such
    /// as LM-O).
    #[serde(default = "one")]
    pub detector_max_per_object: usize,
    /// The detector's minimum score.
    #[serde(default = "default_detector_score")]
    pub detector_score: f32,
}

fn one() -> usize {
    1
}

fn default_detector_score() -> f32 {
    0.1
}

impl NetworksConfig {
    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let mut cfg: Self = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a networks config", path.display()))?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in cfg.networks.values_mut().chain(cfg.detector.as_mut()) {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        if cfg.networks.is_empty() {
            bail!("{}: no networks", path.display());
        }
        Ok(cfg)
    }

    /// The built-in detector this config names, with its post-processing settings.
    pub fn builtin_detector(&self, ctx: &Arc<GpuContext>) -> Result<BuiltinDetector> {
        let p = self
            .detector
            .as_ref()
            .context("the networks config names no \"detector\"")?;
        let mut d = BuiltinDetector::load(ctx, p)?;
        d.options.max_per_class = self.detector_max_per_object.max(1);
        d.options.score_thresholds = vec![self.detector_score];
        Ok(d)
    }

    /// Loads every network onto `ctx` with the NOCS frame of its model from `models_info`.
    pub fn predictor(
        &self,
        ctx: &Arc<GpuContext>,
        infos: &BTreeMap<u32, dpod_mesh::ModelInfo>,
    ) -> Result<CenetPredictor> {
        let mut p = CenetPredictor::new();
        for (id, path) in &self.networks {
            let w = dpod_cenet::CenetWeights::load(path)?;
            let net = dpod_cenet::Cenet::new(ctx.clone(), &w)
                .with_context(|| format!("building the network of {}", path.display()))?;
            let info = infos
                .get(id)
                .with_context(|| format!("object {id} is not in models_info.json"))?;
            let frame = NocsFrame::new(info.min.into(), info.size.map(|s| s.max(1e-9)).into())?;
            p.insert(*id, net, frame)?;
        }
        Ok(p)
    }
}

/// Where the 2D boxes come from.
pub enum DetectionSource {
    /// The ground truth's `bbox_visib` (needs `scene_gt_info.json`).
    GroundTruth,
    /// Detections per (scene, image) of a BOP default-detections JSON (`scene_id, image_id,
    /// category_id, bbox, score`; see [`load_detections`]).
    File(BTreeMap<(u32, u32), Vec<Detection>>),
    /// The built-in detector.
    Builtin(Box<BuiltinDetector>),
}

/// The 2D detector of `dpod-detect` serving the pipeline: boxes as `[x, y, w, h]` with BOP
/// object ids.
pub struct BuiltinDetector {
    pub detector: dpod_detect::Detector,
    pub options: dpod_detect::DetectOptions,
}

impl BuiltinDetector {
    /// Loads `path` (a `detector.safetensors`) onto `ctx`; keeps the best box per object
    /// (BOP's single-instance datasets such as LM-O).
    pub fn load(ctx: &Arc<GpuContext>, path: &Path) -> Result<Self> {
        let w = dpod_detect::DetectorWeights::load(path)?;
        let detector = dpod_detect::Detector::new(ctx.clone(), &w)
            .with_context(|| format!("building the detector of {}", path.display()))?;
        Ok(Self {
            detector,
            options: dpod_detect::DetectOptions {
                max_per_class: 1,
                ..Default::default()
            },
        })
    }

    /// Detections of one image, best first.
    pub fn detect(&mut self, rgb: &image::RgbImage) -> Result<Vec<Detection>> {
        let objects = self.detector.config().objects.clone();
        let dets = self.detector.detect(&[rgb], &self.options)?;
        Ok(dets
            .into_iter()
            .flatten()
            .map(|d| Detection {
                obj_id: objects[d.class],
                bbox: [
                    d.bbox[0] as f64,
                    d.bbox[1] as f64,
                    (d.bbox[2] - d.bbox[0]) as f64,
                    (d.bbox[3] - d.bbox[1]) as f64,
                ],
                score: d.score as f64,
            })
            .collect())
    }
}

#[derive(Deserialize)]
struct BopDetection {
    scene_id: u32,
    image_id: u32,
    category_id: u32,
    bbox: [f64; 4],
    score: f64,
}

/// Detections per (scene, image) from a BOP detections file.
pub fn load_detections(path: &Path) -> Result<BTreeMap<(u32, u32), Vec<Detection>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let list: Vec<BopDetection> = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a BOP detections list", path.display()))?;
    let mut out: BTreeMap<(u32, u32), Vec<Detection>> = BTreeMap::new();
    for (i, d) in list.into_iter().enumerate() {
        // Boxes are pixels of an image: beyond a million pixels from the origin is no box.
        let sane = d.bbox.iter().all(|v| v.is_finite() && v.abs() <= 1e6);
        if !(sane && d.bbox[2] > 0.0 && d.bbox[3] > 0.0) {
            bail!(
                "{}: detection {i} has box {:?}: [x, y, w, h] must be finite pixels within \
                 1e6 with w, h > 0",
                path.display(),
                d.bbox
            );
        }
        if !d.score.is_finite() {
            bail!("{}: detection {i} has score {}", path.display(), d.score);
        }
        out.entry((d.scene_id, d.image_id))
            .or_default()
            .push(Detection {
                obj_id: d.category_id,
                bbox: d.bbox,
                score: d.score,
            });
    }
    Ok(out)
}

/// Seconds spent per stage over a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    pub load: f64,
    /// The built-in detector.
    pub detect: f64,
    /// ICP refinement (within `pipeline`), or the multi-view refiner (after it).
    pub refine: f64,
    pub pipeline: f64,
    /// Within `pipeline`: cropping + CENet + decoding the correspondences.
    #[serde(default)]
    pub correspondences: f64,
    /// Within `pipeline`: PnP- or Kabsch-RANSAC on the correspondences.
    #[serde(default)]
    pub solve: f64,
    pub images: usize,
}

impl StageTimes {
    /// Adds `other`'s seconds and images to these.
    pub fn add(&mut self, other: &StageTimes) {
        self.load += other.load;
        self.detect += other.detect;
        self.refine += other.refine;
        self.pipeline += other.pipeline;
        self.correspondences += other.correspondences;
        self.solve += other.solve;
        self.images += other.images;
    }

    /// What was spent since `before` (an earlier copy of these times).
    pub fn since(&self, before: &StageTimes) -> StageTimes {
        StageTimes {
            load: self.load - before.load,
            detect: self.detect - before.detect,
            refine: self.refine - before.refine,
            pipeline: self.pipeline - before.pipeline,
            correspondences: self.correspondences - before.correspondences,
            solve: self.solve - before.solve,
            images: self.images - before.images,
        }
    }
}

/// Refuses an image that does not fit its camera: its size must be the dataset's
/// `camera.json` size where there is one, and the principal point of `cam_K` must lie inside
/// it (a 320×240 image under a 640×480 camera would otherwise be used as if it fitted).
pub fn check_image_fits_camera(
    path: &Path,
    size: (u32, u32),
    cam_k: &[f64; 9],
    dataset_camera: Option<&dpod_data::CameraInfo>,
) -> Result<()> {
    if let Some(c) = dataset_camera {
        if size != (c.width, c.height) {
            bail!(
                "{}: the image is {}x{} but the dataset's camera.json says {}x{}",
                path.display(),
                size.0,
                size.1,
                c.width,
                c.height
            );
        }
    }
    let (cx, cy) = (cam_k[2], cam_k[5]);
    if !(cx >= 0.0 && cx <= size.0 as f64 && cy >= 0.0 && cy <= size.1 as f64) {
        bail!(
            "{}: the image is {}x{} but its camera's principal point ({cx}, {cy}) lies outside \
             it: the image does not belong to this camera",
            path.display(),
            size.0,
            size.1
        );
    }
    Ok(())
}

/// One image's results.
pub struct ImageResult {
    pub scene_id: u32,
    pub im_id: u32,
    /// The rows of the results file for this image (one per pose).
    pub estimates: Vec<Estimate>,
    pub poses: Vec<PoseEstimate>,
    pub seconds: f64,
    /// This image's share of the stage times.
    pub times: StageTimes,
    /// Crops and correspondences (when the pipeline keeps them).
    pub crops: Vec<crate::pipeline::CropCorrespondences>,
}

/// Runs the pipeline on every image of `scene`, calling `each` after each image (progress,
/// visualisation).
#[allow(clippy::too_many_arguments)]
pub fn estimate_scene(
    pipeline: &mut Pipeline<CenetPredictor>,
    ds: &BopDataset,
    scene: &Scene,
    scene_id: u32,
    detections: &mut DetectionSource,
    icp: Option<&BTreeMap<u32, crate::icp_refine::IcpModel>>,
    times: &mut StageTimes,
    each: impl FnMut(&ImageResult, &ImageInput<'_>) -> Result<()>,
) -> Result<Vec<Estimate>> {
    let images = scene.image_ids();
    estimate_images(
        pipeline, ds, scene, scene_id, &images, detections, icp, times, each,
    )
}

/// [`estimate_scene`] on the images `images` of `scene` only (the rest of a resumed run).
#[allow(clippy::too_many_arguments)]
pub fn estimate_images(
    pipeline: &mut Pipeline<CenetPredictor>,
    ds: &BopDataset,
    scene: &Scene,
    scene_id: u32,
    images: &[u32],
    detections: &mut DetectionSource,
    icp: Option<&BTreeMap<u32, crate::icp_refine::IcpModel>>,
    times: &mut StageTimes,
    mut each: impl FnMut(&ImageResult, &ImageInput<'_>) -> Result<()>,
) -> Result<Vec<Estimate>> {
    let dataset_camera = ds.camera()?;
    let mut out = Vec::new();
    for &im in images {
        let before = times.clone();
        let t0 = Instant::now();
        let rgb_path = scene.rgb_path(im)?;
        let rgb = dpod_data::load_rgb(&rgb_path)?;
        let cam = scene
            .cameras
            .get(&im)
            .with_context(|| format!("image {im} has no scene_camera entry"))?;
        check_image_fits_camera(
            &rgb_path,
            (rgb.width, rgb.height),
            &cam.cam_k,
            dataset_camera.as_ref(),
        )?;
        let needs_depth = pipeline.variant.needs_depth() || icp.is_some();
        let depth = match (needs_depth, scene.depth_path(im)) {
            (true, Some(p)) => {
                let d = dpod_data::load_depth_mm(&p, scene.depth_scale(im).unwrap_or(1.0))?;
                dpod_data::expect_size(&p, (d.width, d.height), (rgb.width, rgb.height))
                    .with_context(|| {
                        format!("the depth image must match {}", rgb_path.display())
                    })?;
                Some(d)
            }
            (true, None) => bail!(
                "image {im} has no depth for the {:?} variant{}",
                pipeline.variant,
                if icp.is_some() { " with ICP" } else { "" }
            ),
            (false, _) => None,
        };
        let k = cam.cam_k;
        let mut detect_s = 0.0;
        let dets: Vec<Detection> = match detections {
            DetectionSource::GroundTruth => {
                let gt = scene.gt.get(&im).map(Vec::as_slice).unwrap_or_default();
                let info = scene
                    .gt_info
                    .as_ref()
                    .and_then(|g| g.get(&im))
                    .with_context(|| {
                        format!("image {im}: ground-truth boxes need scene_gt_info.json")
                    })?;
                gt.iter()
                    .zip(info)
                    .filter(|(g, i)| {
                        pipeline.predictor.networks.contains_key(&g.obj_id)
                            && i.bbox_visib[2] > 0
                            && i.bbox_visib[3] > 0
                    })
                    .map(|(g, i)| Detection {
                        obj_id: g.obj_id,
                        bbox: i.bbox_visib.map(f64::from),
                        score: 1.0,
                    })
                    .collect()
            }
            DetectionSource::File(file) => file
                .get(&(scene_id, im))
                .map(|v| {
                    v.iter()
                        .filter(|d| pipeline.predictor.networks.contains_key(&d.obj_id))
                        .copied()
                        .collect()
                })
                .unwrap_or_default(),
            DetectionSource::Builtin(det) => {
                let img = image::RgbImage::from_raw(rgb.width, rgb.height, rgb.data.clone())
                    .with_context(|| format!("image {im}: RGB buffer"))?;
                let t = Instant::now();
                let d = det
                    .detect(&img)
                    .with_context(|| format!("detecting objects in image {im}"))?;
                detect_s = t.elapsed().as_secs_f64();
                d.into_iter()
                    .filter(|d| pipeline.predictor.networks.contains_key(&d.obj_id))
                    .collect()
            }
        };
        let image = ImageInput {
            width: rgb.width as usize,
            height: rgb.height as usize,
            rgb: &rgb.data,
            depth: depth.as_ref().map(|d| d.data.as_slice()),
            camera: Camera::new(k[0], k[4], k[2], k[5]),
        };
        let t1 = Instant::now();
        let mut poses = if dets.is_empty() {
            pipeline.last_correspondences.clear();
            Vec::new()
        } else {
            pipeline.estimate(&image, &dets)?
        };
        times.correspondences += pipeline.last_times.correspondences;
        times.solve += pipeline.last_times.solve;
        let crops = std::mem::take(&mut pipeline.last_correspondences);
        if let (Some(models), Some(d)) = (icp, &depth) {
            let t = Instant::now();
            let dimg = dpod_geometry::DepthImage::new(
                d.width as usize,
                d.height as usize,
                d.data.clone(),
            )?;
            for p in &mut poses {
                let Some(m) = models.get(&p.detection.obj_id) else {
                    continue;
                };
                if let Some(r) = crate::icp_refine::refine_with_depth(
                    m,
                    &p.pose,
                    p.detection.bbox,
                    &dimg,
                    &image.camera,
                )? {
                    p.pose = r;
                }
            }
            times.refine += t.elapsed().as_secs_f64();
        }
        let t2 = Instant::now();
        times.load += (t1 - t0).as_secs_f64() - detect_s;
        times.detect += detect_s;
        times.pipeline += (t2 - t1).as_secs_f64();
        times.images += 1;
        let seconds = (t2 - t0).as_secs_f64();
        let estimates: Vec<Estimate> = poses
            .iter()
            .map(|p| Estimate {
                scene_id,
                im_id: im,
                obj_id: p.detection.obj_id,
                score: p.score * p.detection.score,
                r: p.pose.r_row_major(),
                t: p.pose.t.to_array(),
                time: seconds,
            })
            .collect();
        out.extend(estimates.iter().cloned());
        each(
            &ImageResult {
                scene_id,
                im_id: im,
                estimates,
                poses,
                seconds,
                times: times.since(&before),
                crops,
            },
            &image,
        )?;
    }
    Ok(out)
}
