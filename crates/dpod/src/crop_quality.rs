//! How CENet's predictions in an image compare with its ground truth, independently of the pose
//! solver: per crop, every annotated instance of the image is rendered through the crop's
//! intrinsics (so that they occlude each other), which gives the visible mask of the detected
//! instance and the true model coordinates of its pixels. Measured per crop: the mask IoU and
//! the paper's correspondence error (DPODv2 ablations, "Corr. Err.": the symmetry-aware median
//! distance between predicted and true model coordinates), each next to a trivial baseline the
//! network has to beat — the detection box as the mask, the model's bounding-box centre as the
//! prediction of every pixel.
use std::collections::BTreeMap;

use anyhow::{Context, Result};
use dpod_data::GtPose;
use dpod_geometry::{Camera, DVec2, DVec3, Pose, SymTransform, Symmetries};
use dpod_render::{Intrinsics, NocsFrame, RenderInstance, Renderer, View};

use crate::models::ObjectModels;
use crate::pipeline::CropCorrespondences;

/// One crop's figures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropQuality {
    pub obj_id: u32,
    /// IoU of the predicted mask (the crop pixels with a correspondence) and the rendered
    /// visible mask.
    pub mask_iou: f64,
    /// IoU of the detection box, taken as a mask, and the rendered visible mask.
    pub box_iou: f64,
    /// Median error (mm) of the predicted model coordinates over the pixels in both masks;
    /// `None` where they do not overlap.
    pub corr_err_mm: Option<f64>,
    /// The same error for the model's bounding-box centre predicted at those pixels.
    pub centre_err_mm: Option<f64>,
    /// The support of the true pose among the crop's correspondences, as PnP-RANSAC counts
    /// it: the fraction of them (every predicted pixel, on the object or not) whose model
    /// point, under the ground-truth pose (its best symmetric equivalent), projects within the
    /// inlier threshold of its pixel. `None` where the crop has no correspondence. A median
    /// error can fall while this falls too (heavier tails, more pixels off the object).
    pub true_pose_inliers: Option<f64>,
}

/// The ground truth of a set of objects on the GPU, for [`crop_quality`].
pub struct GroundTruthModels {
    pub renderer: Renderer,
    pub models: ObjectModels,
    /// Object id → (NOCS frame, BOP symmetry transformations).
    objects: BTreeMap<u32, (dpod_geometry::NocsFrame, Vec<SymTransform>)>,
}

impl GroundTruthModels {
    /// `models/obj_{id}.ply` of `ds` for each id (NOCS frames and symmetries from
    /// `models_info.json`).
    pub fn load(
        ctx: &std::sync::Arc<dpod_gpu::GpuContext>,
        ds: &dpod_data::BopDataset,
        ids: &[u32],
    ) -> Result<Self> {
        Self::new(ctx, ObjectModels::load(ds, ids, ctx)?)
    }

    /// Over models already on the GPU; every object needs its `models_info.json` entry.
    pub fn new(ctx: &std::sync::Arc<dpod_gpu::GpuContext>, models: ObjectModels) -> Result<Self> {
        let mut objects = BTreeMap::new();
        for &id in &models.ids {
            let info = models
                .infos
                .get(&id)
                .with_context(|| format!("object {id} has no models_info.json entry"))?;
            let sym =
                Symmetries::from_bop(&info.symmetries_discrete, &info.continuous_symmetry_pairs())
                    .with_context(|| format!("symmetries of object {id}"))?;
            let f = models.nocs_frame(id).expect("a loaded object");
            let frame = dpod_geometry::NocsFrame::new(f.min.into(), f.size.into())?;
            objects.insert(id, (frame, sym.bop_transformations()));
        }
        Ok(Self {
            renderer: Renderer::new(ctx.clone()),
            models,
            objects,
        })
    }
}

/// Per crop: the figures against the instance of its object in `gts` with the most visible
/// pixels inside the detection box, or `None` where the image has no visible instance of the
/// object in the crop. `inlier_threshold_px`: the reprojection threshold of
/// [`CropQuality::true_pose_inliers`] (the pipeline's `PnpRansacOptions::threshold`).
pub fn crop_quality(
    models: &mut GroundTruthModels,
    camera: &Camera,
    gts: &[GtPose],
    crops: &[CropCorrespondences],
    inlier_threshold_px: f64,
) -> Result<Vec<Option<CropQuality>>> {
    let mut views = Vec::new();
    let mut slots = Vec::new();
    for (k, c) in crops.iter().enumerate() {
        let (fx, fy, cx, cy) = c
            .crop
            .crop_intrinsics(camera.fx, camera.fy, camera.cx, camera.cy);
        let s = c.crop.size as u32;
        let mut v = View::new(Intrinsics { fx, fy, cx, cy }, s, s);
        let mut candidates = Vec::new();
        let mut poses = Vec::new();
        for g in gts {
            let (Some((frame, _)), Some(mesh)) =
                (models.objects.get(&g.obj_id), models.models.index(g.obj_id))
            else {
                continue;
            };
            if g.obj_id == c.detection.obj_id {
                candidates.push(v.instances.len() as u32);
            }
            let pose = Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c);
            poses.push(pose);
            v.instances.push(RenderInstance {
                mesh,
                rotation: pose.r_row_major(),
                translation: pose.t.to_array(),
                nocs: Some(NocsFrame {
                    min: frame.min.to_array(),
                    size: frame.size.to_array(),
                }),
            });
        }
        if candidates.is_empty() {
            continue;
        }
        views.push(v);
        slots.push((k, candidates, poses));
    }
    let mut out = vec![None; crops.len()];
    if views.is_empty() {
        return Ok(out);
    }
    let rendered = models
        .renderer
        .render(&models.models.store, &views, &Default::default())?;
    for (r, (k, candidates, poses)) in rendered.iter().zip(&slots) {
        let c = &crops[*k];
        let (frame, syms) = &models.objects[&c.detection.obj_id];
        let s = c.crop.size;
        let b = c.detection.bbox;
        let in_box: Vec<bool> = (0..s * s)
            .map(|i| {
                let q = c.crop.to_image(DVec2::new((i % s) as f64, (i / s) as f64));
                q.x >= b[0] && q.x < b[0] + b[2] && q.y >= b[1] && q.y < b[1] + b[3]
            })
            .collect();
        // The instance of the object with the most visible pixels in the box.
        let slot = *candidates
            .iter()
            .max_by_key(|&&k| {
                r.instance
                    .iter()
                    .zip(&in_box)
                    .filter(|&(&i, &inside)| i == k && inside)
                    .count()
            })
            .expect("at least one candidate");
        let pred = crate::overlay::predicted_points(&c.crop, &c.correspondences);
        let (mut inter, mut union, mut box_inter, mut box_union, mut gt_count) = (0, 0, 0, 0, 0);
        let (mut p3, mut g3) = (Vec::new(), Vec::new());
        for (i, (&inst, n)) in r.instance.iter().zip(&r.nocs).enumerate() {
            let gt = inst == slot;
            gt_count += gt as usize;
            box_inter += (gt && in_box[i]) as usize;
            box_union += (gt || in_box[i]) as usize;
            inter += (gt && pred[i].is_some()) as usize;
            union += (gt || pred[i].is_some()) as usize;
            if let (true, Some(p)) = (gt, pred[i]) {
                p3.push(p);
                g3.push(frame.min + DVec3::from_array(n.map(f64::from)) * frame.size);
            }
        }
        if gt_count == 0 {
            continue;
        }
        let iou = |i: usize, u: usize| if u > 0 { i as f64 / u as f64 } else { 0.0 };
        let (corr_err_mm, centre_err_mm) = if p3.is_empty() {
            (None, None)
        } else {
            let centre = vec![frame.min + 0.5 * frame.size; p3.len()];
            (
                Some(dpod_geometry::correspondence_error(&p3, &g3, syms)?),
                Some(dpod_geometry::correspondence_error(&centre, &g3, syms)?),
            )
        };
        out[*k] = Some(CropQuality {
            obj_id: c.detection.obj_id,
            mask_iou: iou(inter, union),
            box_iou: iou(box_inter, box_union),
            corr_err_mm,
            centre_err_mm,
            true_pose_inliers: true_pose_inliers(
                camera,
                &poses[slot as usize],
                syms,
                &c.correspondences,
                inlier_threshold_px,
            ),
        });
    }
    Ok(out)
}

/// See [`CropQuality::true_pose_inliers`]: the largest inlier fraction of `pose` composed with
/// any of `syms` (the identity when empty).
fn true_pose_inliers(
    camera: &Camera,
    pose: &Pose,
    syms: &[SymTransform],
    correspondences: &[dpod_geometry::Correspondence],
    threshold_px: f64,
) -> Option<f64> {
    if correspondences.is_empty() {
        return None;
    }
    let identity = [SymTransform::IDENTITY];
    let syms = if syms.is_empty() { &identity[..] } else { syms };
    let best = syms
        .iter()
        .map(|s| {
            let p = pose.compose(&s.as_pose());
            correspondences
                .iter()
                .filter(|c| {
                    let x = p.transform_point(c.model);
                    x.z > 0.0
                        && (camera.project(x) - c.pixel).length_squared()
                            <= threshold_px * threshold_px
                })
                .count()
        })
        .max()
        .unwrap_or(0);
    Some(best as f64 / correspondences.len() as f64)
}
