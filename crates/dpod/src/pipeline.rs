//! The pose pipeline after detection (paper, stages 2–3): detections → square crops →
//! correspondences → pose by the variant the paper names.
//!
//! - [`Variant::Rgb`]: 2D–3D correspondences, PnP-RANSAC.
//! - [`Variant::RgbDKabsch`]: the same correspondences lifted with the depth image, Kabsch-RANSAC.
//! - [`Variant::Rgbd`]: CENet on the depth crop (eq. 8 input), correspondences lifted with the
//!   depth image, Kabsch-RANSAC.
//!
//! The correspondence source is a [`CorrespondencePredictor`]: CENet once trained models exist,
//! or [`RenderedNocsPredictor`], which renders the NOCS of known poses with the hard rasterizer —
//! the "perfect predictions" used to measure the solvers' and refiner's upper bounds.
use std::collections::BTreeMap;

use anyhow::{bail, Context, Result};
use dpod_cenet::{decode_correspondences, CropPrediction, CropTransform, DecodeOptions};
use dpod_geometry::{
    kabsch_pairs, kabsch_ransac, pnp_pairs, pnp_ransac, Camera, Correspondence,
    KabschRansacOptions, NocsFrame, PnpRansacOptions, Pose,
};
use dpod_render::{Intrinsics, MeshStore, RenderInstance, RenderOptions, Renderer, View, NO_HIT};
use rayon::prelude::*;

/// How a pose is computed from correspondences.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// PnP + RANSAC on 2D–3D correspondences.
    Rgb,
    /// Correspondences lifted with the depth image, Kabsch + RANSAC.
    RgbDKabsch,
    /// CENet on depth, Kabsch + RANSAC on the lifted correspondences.
    Rgbd,
}

impl Variant {
    /// Whether the variant needs the depth image.
    pub fn needs_depth(self) -> bool {
        self != Variant::Rgb
    }

    /// The CENet input the variant takes: 3 (RGB) or 1 (depth) channels.
    pub fn input_channels(self) -> usize {
        if self == Variant::Rgbd {
            1
        } else {
            3
        }
    }
}

/// A 2D detection: object, BOP box `[x, y, w, h]`, score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    pub obj_id: u32,
    pub bbox: [f64; 4],
    pub score: f64,
}

/// One image as the pipeline sees it.
pub struct ImageInput<'a> {
    pub width: usize,
    pub height: usize,
    /// Interleaved RGB.
    pub rgb: &'a [u8],
    /// Depth in mm (0 = missing), when the variant needs it.
    pub depth: Option<&'a [f32]>,
    pub camera: Camera,
}

/// Produces correspondences for each detection's crop.
pub trait CorrespondencePredictor {
    fn predict(
        &mut self,
        image: &ImageInput<'_>,
        crops: &[(Detection, CropTransform)],
    ) -> Result<Vec<Vec<Correspondence>>>;

    /// The crop side the predictor takes for `obj_id`'s detections, where it has its own
    /// (each CENet has its own input size); `None` leaves it to [`Pipeline::crop_size`].
    fn crop_size_for(&self, _obj_id: u32) -> Option<usize> {
        None
    }
}

/// A pose estimate for one detection.
#[derive(Clone, Debug)]
pub struct PoseEstimate {
    pub detection: Detection,
    pub pose: Pose,
    /// RANSAC inliers over correspondences: the confidence BOP results carry.
    pub score: f64,
    pub inliers: usize,
    pub correspondences: usize,
}

/// A detection's crop and its predicted correspondences (kept for visualisation).
#[derive(Clone, Debug)]
pub struct CropCorrespondences {
    pub detection: Detection,
    pub crop: CropTransform,
    pub correspondences: Vec<Correspondence>,
}

/// Crops, predicts and solves.
pub struct Pipeline<P> {
    pub predictor: P,
    pub variant: Variant,
    /// The crop side for detections whose predictor names none
    /// ([`CorrespondencePredictor::crop_size_for`]).
    pub crop_size: usize,
    pub pnp: PnpRansacOptions,
    pub kabsch: KabschRansacOptions,
    /// Keep each call's crops and correspondences in `last_correspondences` (overlays).
    pub keep_correspondences: bool,
    pub last_correspondences: Vec<CropCorrespondences>,
    /// Seconds the last [`Pipeline::estimate`] spent per stage.
    pub last_times: PipelineTimes,
}

/// Seconds of one [`Pipeline::estimate`] call per stage.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PipelineTimes {
    /// Cropping, the correspondence predictor (CENet) and decoding.
    pub correspondences: f64,
    /// PnP- or Kabsch-RANSAC.
    pub solve: f64,
}

impl<P: CorrespondencePredictor> Pipeline<P> {
    pub fn new(predictor: P, variant: Variant) -> Self {
        Self {
            predictor,
            variant,
            crop_size: 128,
            pnp: PnpRansacOptions::default(),
            kabsch: KabschRansacOptions::default(),
            keep_correspondences: false,
            last_correspondences: Vec::new(),
            last_times: PipelineTimes::default(),
        }
    }

    /// Poses for every detection of one image (all crops go to the predictor together).
    /// Detections whose correspondences do not give a pose are left out, with the reason
    /// logged.
    pub fn estimate(
        &mut self,
        image: &ImageInput<'_>,
        detections: &[Detection],
    ) -> Result<Vec<PoseEstimate>> {
        if image.rgb.len() != image.width * image.height * 3 {
            bail!(
                "RGB image of {} bytes is not {}x{}",
                image.rgb.len(),
                image.width,
                image.height
            );
        }
        if self.variant.needs_depth() && image.depth.is_none() {
            bail!("the {:?} variant needs a depth image", self.variant);
        }
        // A box no crop can be cut from (not finite, empty, absurdly far out) is skipped with a
        // warning; the image's other detections go on.
        let mut crops = Vec::with_capacity(detections.len());
        for d in detections {
            let size = self
                .predictor
                .crop_size_for(d.obj_id)
                .unwrap_or(self.crop_size);
            match CropTransform::square(&d.bbox, size, 1.0) {
                Ok(t) => crops.push((*d, t)),
                Err(e) => log::warn!(
                    "object {}: detection box {:?} skipped: {e}",
                    d.obj_id,
                    d.bbox
                ),
            }
        }
        self.last_times = PipelineTimes::default();
        if crops.is_empty() {
            self.last_correspondences.clear();
            return Ok(Vec::new());
        }
        let started = std::time::Instant::now();
        let corrs = self.predictor.predict(image, &crops)?;
        let predicted = std::time::Instant::now();
        self.last_correspondences = if self.keep_correspondences {
            crops
                .iter()
                .zip(&corrs)
                .map(|((d, t), c)| CropCorrespondences {
                    detection: *d,
                    crop: *t,
                    correspondences: c.clone(),
                })
                .collect()
        } else {
            Vec::new()
        };
        // The crops' solves are independent (each RANSAC has its own seeded stream), so they
        // run in parallel: the same poses as one after the other, and the cores stay busy
        // through each solve's sequential parts (local optimisation, the final refit).
        let (variant, pnp, kabsch, camera) = (self.variant, self.pnp, self.kabsch, &image.camera);
        let solved: Vec<_> = corrs
            .par_iter()
            .map(|c| match variant {
                Variant::Rgb => {
                    let (p2, p3) = pnp_pairs(c);
                    pnp_ransac(camera, &p2, &p3, &pnp)
                }
                Variant::RgbDKabsch | Variant::Rgbd => {
                    let (m, cam) = kabsch_pairs(c);
                    kabsch_ransac(&m, &cam, &kabsch)
                }
            })
            .collect();
        self.last_times = PipelineTimes {
            correspondences: (predicted - started).as_secs_f64(),
            solve: predicted.elapsed().as_secs_f64(),
        };
        let mut out = Vec::new();
        for (((det, _), c), solved) in crops.iter().zip(&corrs).zip(solved) {
            match solved {
                Ok(r) => out.push(PoseEstimate {
                    detection: *det,
                    pose: r.model,
                    score: r.num_inliers as f64 / c.len().max(1) as f64,
                    inliers: r.num_inliers,
                    correspondences: c.len(),
                }),
                Err(e) => log::info!("object {} at {:?}: no pose ({e})", det.obj_id, det.bbox),
            }
        }
        Ok(out)
    }
}

/// Correspondences from NOCS rendered at given poses (the hard rasterizer's output as a
/// perfect prediction): each detection's crop is rendered through the crop's intrinsics with
/// the pose registered for its object, quantised to `bins` NOCS bins like CENet's heads, and
/// decoded exactly as CENet's output is.
pub struct RenderedNocsPredictor {
    pub renderer: Renderer,
    pub store: MeshStore,
    /// Object id → (mesh index in the store, NOCS frame).
    pub objects: BTreeMap<u32, (usize, NocsFrame)>,
    /// The pose to render for each detection, in the order of the detections (e.g. the
    /// ground truth of the image).
    pub poses: Vec<Pose>,
    pub bins: usize,
}

impl CorrespondencePredictor for RenderedNocsPredictor {
    fn predict(
        &mut self,
        image: &ImageInput<'_>,
        crops: &[(Detection, CropTransform)],
    ) -> Result<Vec<Vec<Correspondence>>> {
        let cam = &image.camera;
        if self.poses.len() != crops.len() {
            bail!("{} poses for {} detections", self.poses.len(), crops.len());
        }
        let mut views = Vec::with_capacity(crops.len());
        for ((det, t), pose) in crops.iter().zip(&self.poses) {
            let (mesh, frame) = self
                .objects
                .get(&det.obj_id)
                .with_context(|| format!("object {} unknown", det.obj_id))?;
            let (fx, fy, cx, cy) = t.crop_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy);
            let mut v = View::new(Intrinsics { fx, fy, cx, cy }, t.size as u32, t.size as u32);
            v.instances.push(RenderInstance {
                mesh: *mesh,
                rotation: pose.r_row_major(),
                translation: pose.t.to_array(),
                nocs: Some(dpod_render::NocsFrame {
                    min: frame.min.to_array(),
                    size: frame.size.to_array(),
                }),
            });
            views.push(v);
        }
        let rendered = self
            .renderer
            .render(&self.store, &views, &RenderOptions::default())?;
        let b = self.bins as f32;
        let mut out = Vec::with_capacity(crops.len());
        for ((det, t), r) in crops.iter().zip(rendered) {
            let n = t.size * t.size;
            let mask: Vec<f32> = r
                .instance
                .iter()
                .map(|&i| if i == NO_HIT { 0.0 } else { 1.0 })
                .collect();
            let bins: [Vec<u32>; 3] = std::array::from_fn(|d| {
                r.nocs
                    .iter()
                    .map(|c| ((c[d] * b).floor().clamp(0.0, b - 1.0)) as u32)
                    .collect()
            });
            let ones = vec![1.0f32; n];
            let pred = CropPrediction {
                size: t.size,
                n_bins: self.bins,
                mask_prob: &mask,
                bins: [&bins[0], &bins[1], &bins[2]],
                bin_prob: [&ones, &ones, &ones],
                neighbours: None,
            };
            let frame = self.objects[&det.obj_id].1;
            let depth = image.depth.map(|d| (d, image.width, image.height, cam));
            out.push(decode_correspondences(
                &pred,
                t,
                &frame,
                depth,
                &DecodeOptions::default(),
            )?);
        }
        Ok(out)
    }
}

/// Radius T of eq. 8's neighbourhood mean (paper: 5).
pub const DEPTH_NEIGHBOURHOOD: usize = 5;

/// Correspondences from trained CENets, one per object (paper, stage 2): every crop of an
/// object goes through its network in one batch, then is decoded (with the depth image for
/// [`Variant::RgbDKabsch`]).
pub struct CenetPredictor {
    /// Object id → (network, NOCS frame of its model).
    pub networks: BTreeMap<u32, (dpod_cenet::Cenet, NocsFrame)>,
    pub decode: DecodeOptions,
}

impl CenetPredictor {
    pub fn new() -> Self {
        Self {
            networks: BTreeMap::new(),
            decode: DecodeOptions::default(),
        }
    }

    /// Adds the network of `obj_id` (RGB: 3 input channels, depth: 1).
    pub fn insert(&mut self, obj_id: u32, net: dpod_cenet::Cenet, frame: NocsFrame) -> Result<()> {
        let c = net.config().in_channels;
        if c != 3 && c != 1 {
            bail!("the network for object {obj_id} takes {c} input channels (3 or 1 expected)");
        }
        self.networks.insert(obj_id, (net, frame));
        Ok(())
    }

    /// Checks that every network takes the input `variant` needs.
    pub fn check_variant(&self, variant: Variant) -> Result<()> {
        for (id, (n, _)) in &self.networks {
            if n.config().in_channels != variant.input_channels() {
                bail!(
                    "the network for object {id} takes {} input channels; the {variant:?} \
                     variant needs {}",
                    n.config().in_channels,
                    variant.input_channels()
                );
            }
        }
        Ok(())
    }
}

impl Default for CenetPredictor {
    fn default() -> Self {
        Self::new()
    }
}

impl CorrespondencePredictor for CenetPredictor {
    fn predict(
        &mut self,
        image: &ImageInput<'_>,
        crops: &[(Detection, CropTransform)],
    ) -> Result<Vec<Vec<Correspondence>>> {
        let mut out: Vec<Vec<Correspondence>> = vec![Vec::new(); crops.len()];
        if let Some((d, t, s)) = crops.iter().find_map(|(d, t)| {
            self.crop_size_for(d.obj_id)
                .filter(|&s| s != t.size)
                .map(|s| (d, t, s))
        }) {
            bail!(
                "object {}: a crop of {} px for a network that takes {s} px",
                d.obj_id,
                t.size
            );
        }
        let ids: std::collections::BTreeSet<u32> = crops.iter().map(|(d, _)| d.obj_id).collect();
        if let Some(id) = ids.iter().find(|id| !self.networks.contains_key(id)) {
            bail!("no CENet for object {id}");
        }
        // Each object's crops as one input; all objects' networks run in one submission.
        let mut jobs = Vec::new();
        for (id, (net, frame)) in self.networks.iter_mut() {
            if !ids.contains(id) {
                continue;
            }
            let which: Vec<usize> = (0..crops.len())
                .filter(|&i| crops[i].0.obj_id == *id)
                .collect();
            let mut input = Vec::new();
            let depth_net = net.config().in_channels == 1;
            for &i in &which {
                if depth_net {
                    let d = image
                        .depth
                        .context("a depth network needs the depth image")?;
                    input.extend(dpod_cenet::prepare_depth_crop(
                        d,
                        image.width,
                        image.height,
                        &crops[i].1,
                        DEPTH_NEIGHBOURHOOD,
                    )?);
                } else {
                    input.extend(dpod_cenet::crop_rgb(
                        image.rgb,
                        image.width,
                        image.height,
                        &crops[i].1,
                    )?);
                }
            }
            jobs.push((net, &*frame, which, input));
        }
        let mut runs: Vec<(&mut dpod_cenet::Cenet, &[f32], usize)> = jobs
            .iter_mut()
            .map(|(net, _, which, input)| (&mut **net, input.as_slice(), which.len()))
            .collect();
        let preds = dpod_cenet::Cenet::forward_together(&mut runs)?;
        for ((_, frame, which, _), pred) in jobs.iter().zip(&preds) {
            for (k, &i) in which.iter().enumerate() {
                let depth = image
                    .depth
                    .map(|d| (d, image.width, image.height, &image.camera));
                out[i] =
                    decode_correspondences(&pred.crop(k), &crops[i].1, frame, depth, &self.decode)?;
            }
        }
        Ok(out)
    }

    fn crop_size_for(&self, obj_id: u32) -> Option<usize> {
        self.networks
            .get(&obj_id)
            .map(|(n, _)| n.config().input_size)
    }
}
