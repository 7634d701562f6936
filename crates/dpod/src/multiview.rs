//! Multi-view refinement of BOP results (`dpod refine`): the images of a scene are split into
//! sets of N views (closest, random or furthest cameras), and in each set every object's pose
//! is refined jointly by `dpod-refine`'s [`MultiViewRefiner`] from CENet's predictions in each
//! view and the per-view estimates; the refined pose is reported in every view of the set.
use std::collections::{BTreeMap, BTreeSet};

use anyhow::{bail, Context, Result};
use dpod_cenet::CropTransform;
use dpod_data::Scene;
use dpod_eval::Estimate;
use dpod_geometry::Pose;
use dpod_refine::{sample_views, MultiViewRefiner, RefineConfig, RefineView, ViewSampling};
use dpod_render::Intrinsics;
use glam::DVec3;

use crate::pipeline::CenetPredictor;

/// Where the relative camera transforms come from.
#[derive(Clone, Copy, Debug)]
pub enum CameraPoses {
    /// `cam_R_w2c` / `cam_t_w2c` of `scene_camera.json`.
    Scene,
    /// The ground-truth pose of this object in each image, taken as the world frame (the
    /// paper's evaluation: relative camera poses from ground-truth poses of a static scene).
    FromGroundTruth(u32),
}

/// World → camera pose of every image of `scene`.
pub fn camera_poses(scene: &Scene, how: CameraPoses) -> Result<BTreeMap<u32, Pose>> {
    let mut out = BTreeMap::new();
    for im in scene.image_ids() {
        let pose = match how {
            CameraPoses::Scene => {
                let c = &scene.cameras[&im];
                match (c.cam_r_w2c, c.cam_t_w2c) {
                    (Some(r), Some(t)) => Pose::from_row_major(&r, &t),
                    _ => {
                        bail!("image {im} has no cam_R_w2c / cam_t_w2c; use --camera-poses gt:OBJ")
                    }
                }
            }
            CameraPoses::FromGroundTruth(obj) => {
                let g = scene
                    .gt
                    .get(&im)
                    .and_then(|v| v.iter().find(|g| g.obj_id == obj))
                    .with_context(|| format!("image {im} has no ground truth of object {obj}"))?;
                Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c)
            }
        };
        out.insert(im, pose);
    }
    Ok(out)
}

/// `--sampling closest|random|furthest`.
pub fn parse_sampling(s: &str, seed: u64) -> Result<ViewSampling> {
    Ok(match s {
        "closest" => ViewSampling::Closest,
        "random" => ViewSampling::Random(seed),
        "furthest" => ViewSampling::Furthest,
        s => bail!("--sampling must be closest, random or furthest, not {s:?}"),
    })
}

/// `--camera-poses scene|gt:OBJ`.
pub fn parse_camera_poses(s: &str) -> Result<CameraPoses> {
    Ok(match s {
        "scene" => CameraPoses::Scene,
        s => match s.strip_prefix("gt:").and_then(|o| o.parse().ok()) {
            Some(o) => CameraPoses::FromGroundTruth(o),
            None => bail!("--camera-poses must be scene or gt:OBJ, not {s:?}"),
        },
    })
}

/// The refiner of each object of `ids` (meshes, symmetries and NOCS frames from the dataset).
pub fn refine_models(
    ctx: &std::sync::Arc<dpod_gpu::GpuContext>,
    ds: &dpod_data::BopDataset,
    infos: &BTreeMap<u32, dpod_mesh::ModelInfo>,
    ids: impl IntoIterator<Item = u32>,
) -> Result<BTreeMap<u32, RefineModel>> {
    let mut models = BTreeMap::new();
    for id in ids {
        let info = infos
            .get(&id)
            .with_context(|| format!("object {id} is not in models_info.json"))?;
        let mesh = dpod_mesh::load_mesh(&ds.model_path(id))?;
        let cont = info.continuous_symmetry_pairs();
        let sym = dpod_geometry::Symmetries::from_bop(&info.symmetries_discrete, &cont)?;
        let frame = dpod_geometry::NocsFrame::new(info.min.into(), info.size.into())?;
        let step = mesh.positions.len().div_ceil(2000).max(1);
        let points = mesh
            .positions
            .iter()
            .step_by(step)
            .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect();
        let refiner = MultiViewRefiner::new(ctx.clone(), &mesh, frame, sym, info.diameter)?;
        models.insert(id, RefineModel { refiner, points });
    }
    Ok(models)
}

/// Splits `images` into disjoint sets of up to `n` views.
pub fn view_sets(
    images: &[u32],
    cams: &BTreeMap<u32, Pose>,
    n: usize,
    how: ViewSampling,
) -> Vec<Vec<u32>> {
    let mut left: Vec<u32> = images.to_vec();
    let mut sets = Vec::new();
    while !left.is_empty() {
        let poses: Vec<Pose> = left.iter().map(|i| cams[i]).collect();
        let picked = sample_views(&poses, 0, n, how);
        let set: Vec<u32> = picked.iter().map(|&k| left[k]).collect();
        let taken: BTreeSet<usize> = picked.into_iter().collect();
        left = left
            .iter()
            .enumerate()
            .filter(|(k, _)| !taken.contains(k))
            .map(|(_, &i)| i)
            .collect();
        sets.push(set);
    }
    sets
}

/// An object's model as the refiner needs it.
pub struct RefineModel {
    pub refiner: MultiViewRefiner,
    /// Model vertices (a subset is enough) for the crop boxes.
    pub points: Vec<DVec3>,
}

/// Refines `estimates` (BOP rows of `scene`) in sets of views; returns the refined rows (one
/// per object and view of a set where any view had an estimate; a set the refiner fails on
/// keeps its per-view estimates).
#[allow(clippy::too_many_arguments)]
pub fn refine_scene(
    scene: &Scene,
    scene_id: u32,
    estimates: &[Estimate],
    cams: &BTreeMap<u32, Pose>,
    sets: &[Vec<u32>],
    predictor: &mut CenetPredictor,
    models: &mut BTreeMap<u32, RefineModel>,
    cfg: &RefineConfig,
) -> Result<Vec<Estimate>> {
    refine_scene_with_progress(
        scene,
        scene_id,
        estimates,
        cams,
        sets,
        predictor,
        models,
        cfg,
        &mut |_| {},
    )
}

/// [`refine_scene`], calling `set_done(set)` after each view set.
#[allow(clippy::too_many_arguments)]
pub fn refine_scene_with_progress(
    scene: &Scene,
    scene_id: u32,
    estimates: &[Estimate],
    cams: &BTreeMap<u32, Pose>,
    sets: &[Vec<u32>],
    predictor: &mut CenetPredictor,
    models: &mut BTreeMap<u32, RefineModel>,
    cfg: &RefineConfig,
    set_done: &mut dyn FnMut(&[u32]),
) -> Result<Vec<Estimate>> {
    // Best estimate per (image, object).
    let mut best: BTreeMap<(u32, u32), &Estimate> = BTreeMap::new();
    for e in estimates.iter().filter(|e| e.scene_id == scene_id) {
        let k = (e.im_id, e.obj_id);
        if best.get(&k).is_none_or(|b| e.score > b.score) {
            best.insert(k, e);
        }
    }
    let mut out = Vec::new();
    for set in sets {
        let objects: BTreeSet<u32> = best
            .keys()
            .filter(|(im, _)| set.contains(im))
            .map(|(_, o)| *o)
            .collect();
        for obj in objects {
            let Some(model) = models.get_mut(&obj) else {
                continue;
            };
            let Some((net, _)) = predictor.networks.get_mut(&obj) else {
                continue;
            };
            let size = net.config().input_size;
            // Any view's estimate, carried into the views without one, places the crops.
            let (&(seed_im, _), seed) = best
                .iter()
                .find(|((im, o), _)| *o == obj && set.contains(im))
                .expect("the object has an estimate in the set");
            let seed_pose = Pose::from_row_major(&seed.r, &seed.t);
            let seed_world = cams[&seed_im].inverse().compose(&seed_pose);
            let mut views = Vec::new();
            let mut ims = Vec::new();
            let mut input = Vec::new();
            let mut crops = Vec::new();
            for &im in set {
                let cam = &scene.cameras[&im];
                let (fx, fy, cx, cy) = cam.intrinsics();
                let initial = best
                    .get(&(im, obj))
                    .map(|e| Pose::from_row_major(&e.r, &e.t));
                let place = initial.unwrap_or_else(|| cams[&im].compose(&seed_world));
                let bbox = projected_box(&place, &model.points, (fx, fy, cx, cy));
                let Ok(t) = CropTransform::square(&bbox, size, 1.0) else {
                    continue;
                };
                let rgb_path = scene.rgb_path(im)?;
                let rgb = dpod_data::load_rgb(&rgb_path)?;
                crate::estimate::check_image_fits_camera(
                    &rgb_path,
                    (rgb.width, rgb.height),
                    &cam.cam_k,
                    None,
                )?;
                input.extend(dpod_cenet::crop_rgb(
                    &rgb.data,
                    rgb.width as usize,
                    rgb.height as usize,
                    &t,
                )?);
                crops.push((t, (fx, fy, cx, cy), initial));
                ims.push(im);
            }
            if ims.is_empty() {
                continue;
            }
            let pred = net.forward(&input, ims.len())?;
            for (k, (t, k4, initial)) in crops.iter().enumerate() {
                let (fx, fy, cx, cy) = t.crop_intrinsics(k4.0, k4.1, k4.2, k4.3);
                views.push(RefineView {
                    intrinsics: Intrinsics { fx, fy, cx, cy },
                    width: size as u32,
                    height: size as u32,
                    world_to_camera: cams[&ims[k]],
                    mask: pred.crop(k).mask_prob.to_vec(),
                    nocs: pred.nocs(k, true),
                    initial: *initial,
                });
            }
            let r = match model.refiner.refine(&views, cfg) {
                Ok(r) => r,
                Err(e) => {
                    // Unrefined: the per-view estimates go through unchanged.
                    log::info!("object {obj} in views {ims:?}: not refined ({e})");
                    out.extend(
                        set.iter()
                            .filter_map(|im| best.get(&(*im, obj)))
                            .map(|e| (*e).clone()),
                    );
                    continue;
                }
            };
            for (k, &im) in ims.iter().enumerate() {
                let score = best.get(&(im, obj)).map_or(seed.score, |e| e.score);
                let p = &r.poses[k];
                out.push(Estimate {
                    scene_id,
                    im_id: im,
                    obj_id: obj,
                    score,
                    r: p.r_row_major(),
                    t: p.t.to_array(),
                    time: -1.0,
                });
            }
        }
        set_done(set);
    }
    Ok(out)
}

/// The tight image box `[x, y, w, h]` of `points` under `pose` (the crop a detector's box
/// would give).
pub fn projected_box(pose: &Pose, points: &[DVec3], k: (f64, f64, f64, f64)) -> [f64; 4] {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in points {
        let c = pose.transform_point(*p);
        let z = c.z.max(1.0);
        let uv = [k.0 * c.x / z + k.2, k.1 * c.y / z + k.3];
        for d in 0..2 {
            lo[d] = lo[d].min(uv[d]);
            hi[d] = hi[d].max(uv[d]);
        }
    }
    [lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]]
}
