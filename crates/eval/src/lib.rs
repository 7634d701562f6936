//! `dpod-eval`: the BOP 2019 pose-estimation protocol (VSD, MSSD, MSPD, AR) and ADD(-S) recall,
//! computed as bop_toolkit (`scripts/eval_bop19_pose.py`, `eval_calc_errors.py`,
//! `eval_calc_scores.py`) computes them. The crate mirrors bop_toolkit's separation:
//! [`errors`] (per (estimate, ground truth) pair, computed once), [`matching`], [`scores`],
//! [`results_csv`] (BOP results files), [`report`] (table and JSON) and [`correspondence`]
//! (the paper's correspondence error, aggregated from per-instance values); [`compare`] pairs
//! two evaluations of the same targets (the AR difference and its bootstrap interval).
//!
//! Flow of [`evaluate`], following `eval_calc_errors.py` / `eval_calc_scores.py`:
//! 1. Targets (`test_targets_bop19.json`) by scene, image and object. Estimates of other
//!    images or objects are ignored.
//! 2. Per target `(image, object, inst_count)`: the estimates sorted by decreasing score
//!    (stable), of which the first `inst_count` are kept (`n_top = -1`: "given by the number of
//!    GT poses" = `inst_count`); each gets its errors w.r.t. every ground-truth instance of the
//!    object in the image.
//! 3. Valid ground truth (`visib_gt_min = -1`): per image, the instances sorted by decreasing
//!    `visib_fract` (stable); for each target object the first `inst_count` of them are valid,
//!    the others are neither targets nor matchable. Without `scene_gt_info.json` every
//!    instance of a target object is valid.
//! 4. Matching and recalls per error type and threshold ([`matching`], [`scores`]).
//!
//! VSD needs the image's depth: images without a depth file are evaluated for MSSD, MSPD and
//! ADD(-S) only. `AR_VSD` is then computed over the targets of the images with depth, and the
//! headline AR is labelled accordingly (see [`report::EvalReport`]).
pub mod compare;
pub mod config;
pub mod correspondence;
pub mod errors;
pub mod matching;
pub mod models;
pub mod report;
pub mod results_csv;
pub mod scores;

use std::collections::{BTreeMap, HashMap};

use anyhow::{Context, Result};
use dpod_data::{BopDataset, Scene, TestTarget};
use dpod_geometry::{Camera, Pose};

pub use config::EvalConfig;
pub use errors::{DepthJob, DepthRenderer, GpuDepthRenderer, PairErrors};
pub use models::{EvalModel, EvalModels};
pub use report::EvalReport;
pub use results_csv::{load_results, parse_results, write_results, Estimate};

/// One ground-truth instance of an evaluated image.
#[derive(Clone, Debug, PartialEq)]
pub struct GtRecord {
    pub obj_id: u32,
    /// A target (see the crate documentation, step 3).
    pub valid: bool,
    pub visib_fract: Option<f64>,
}

/// One evaluated estimate with its errors.
#[derive(Clone, Debug, PartialEq)]
pub struct EstRecord {
    /// Index in the results list.
    pub est_index: usize,
    pub obj_id: u32,
    pub score: f64,
    /// Errors w.r.t. each ground-truth instance of the same object.
    pub pairs: Vec<PairErrors>,
}

/// Everything the scores need of one image.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageEval {
    pub scene_id: u32,
    pub im_id: u32,
    pub width: u32,
    pub height: u32,
    pub gts: Vec<GtRecord>,
    pub ests: Vec<EstRecord>,
    /// VSD was computed for this image.
    pub vsd: bool,
    /// Why not, when it was not.
    pub vsd_skipped: Option<String>,
}

/// Targets organised by (scene, image) → object → inst_count.
pub fn organize_targets(targets: &[TestTarget]) -> BTreeMap<(u32, u32), BTreeMap<u32, u32>> {
    let mut out: BTreeMap<(u32, u32), BTreeMap<u32, u32>> = BTreeMap::new();
    for t in targets {
        out.entry((t.scene_id, t.im_id))
            .or_default()
            .insert(t.obj_id, t.inst_count);
    }
    out
}

/// The valid ground-truth mask of one image (crate documentation, step 3).
pub fn valid_gts(
    obj_ids: &[u32],
    visib: Option<&[f64]>,
    targets: &BTreeMap<u32, u32>,
) -> Vec<bool> {
    let mut valid = vec![false; obj_ids.len()];
    match visib {
        Some(v) => {
            let mut order: Vec<usize> = (0..obj_ids.len()).collect();
            order.sort_by(|&a, &b| v[b].total_cmp(&v[a]));
            let mut to_add = targets.clone();
            for g in order {
                if let Some(n) = to_add.get_mut(&obj_ids[g]) {
                    if *n > 0 {
                        valid[g] = true;
                        *n -= 1;
                    }
                }
            }
        }
        None => {
            for (g, o) in obj_ids.iter().enumerate() {
                valid[g] = targets.contains_key(o);
            }
        }
    }
    valid
}

fn image_size(ds: &BopDataset, scene: &Scene, im_id: u32) -> Result<(u32, u32)> {
    if let Some(c) = ds.camera()? {
        return Ok((c.width, c.height));
    }
    let p = scene.rgb_path(im_id)?;
    image::image_dimensions(&p).with_context(|| format!("reading the size of {}", p.display()))
}

/// Computes the errors of every kept estimate of every target image (steps 1–3 of the crate
/// documentation). `renderer` renders VSD's depth images; without one VSD is skipped.
#[allow(clippy::too_many_arguments)]
pub fn compute_errors(
    ds: &BopDataset,
    split: &str,
    targets: &[TestTarget],
    estimates: &[Estimate],
    models: &EvalModels,
    cfg: &EvalConfig,
    mut renderer: Option<&mut dyn DepthRenderer>,
    progress: bool,
) -> Result<Vec<ImageEval>> {
    let org = organize_targets(targets);
    let mut ests_org: HashMap<(u32, u32, u32), Vec<usize>> = HashMap::new();
    for (i, e) in estimates.iter().enumerate() {
        ests_org
            .entry((e.scene_id, e.im_id, e.obj_id))
            .or_default()
            .push(i);
    }
    let mut scenes: BTreeMap<u32, Scene> = BTreeMap::new();
    let mut out = Vec::with_capacity(org.len());
    let n_images = org.len();
    for (k, (&(scene_id, im_id), im_targets)) in org.iter().enumerate() {
        if progress && (k % 10 == 0 || k + 1 == n_images) {
            eprintln!(
                "eval: image {}/{n_images} (scene {scene_id}, image {im_id})",
                k + 1
            );
        }
        if let std::collections::btree_map::Entry::Vacant(v) = scenes.entry(scene_id) {
            v.insert(Scene::open(ds, split, scene_id)?);
        }
        let scene = &scenes[&scene_id];
        let cam_info = scene
            .cameras
            .get(&im_id)
            .with_context(|| format!("scene {scene_id} has no camera for image {im_id}"))?;
        let camera = Camera::from_k_row_major(&cam_info.cam_k)
            .with_context(|| format!("scene {scene_id} image {im_id}: cam_K"))?;
        let gt = scene
            .gt
            .get(&im_id)
            .with_context(|| format!("scene {scene_id} has no ground truth for image {im_id}"))?;
        let (width, height) = image_size(ds, scene, im_id)?;
        let obj_ids: Vec<u32> = gt.iter().map(|g| g.obj_id).collect();
        let visib: Option<Vec<f64>> = match &scene.gt_info {
            Some(info) => {
                let v = info.get(&im_id).with_context(|| {
                    format!("scene {scene_id}: scene_gt_info.json has no image {im_id}")
                })?;
                anyhow::ensure!(
                    v.len() == gt.len(),
                    "scene {scene_id} image {im_id}: {} gt-info entries for {} ground-truth poses",
                    v.len(),
                    gt.len()
                );
                Some(v.iter().map(|i| i.visib_fract).collect())
            }
            None => None,
        };
        let valid = valid_gts(&obj_ids, visib.as_deref(), im_targets);
        let gts: Vec<GtRecord> = obj_ids
            .iter()
            .zip(&valid)
            .enumerate()
            .map(|(g, (&obj_id, &valid))| GtRecord {
                obj_id,
                valid,
                visib_fract: visib.as_ref().map(|v| v[g]),
            })
            .collect();
        let gt_poses: Vec<Pose> = gt
            .iter()
            .map(|g| Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c))
            .collect();

        // VSD availability.
        let depth_path = scene.depth_path(im_id);
        let (depth, vsd_skipped) = match (&depth_path, renderer.is_some()) {
            (None, _) => (None, Some("no depth image".to_string())),
            (Some(_), false) => (None, Some("no renderer".to_string())),
            (Some(p), true) => {
                let d = dpod_data::load_depth_mm(p, cam_info.depth_scale)?;
                dpod_data::expect_size(p, (d.width, d.height), (width, height))?;
                (Some(d), None)
            }
        };

        // Kept estimates (n_top = inst_count) and their errors.
        let mut ests = Vec::new();
        for (&obj_id, &inst_count) in im_targets {
            let Some(idx) = ests_org.get(&(scene_id, im_id, obj_id)) else {
                continue;
            };
            let mut idx = idx.clone();
            idx.sort_by(|&a, &b| estimates[b].score.total_cmp(&estimates[a].score));
            idx.truncate(inst_count as usize);
            let model = models.get(obj_id)?;
            for i in idx {
                let e = &estimates[i];
                let est_pose = Pose::from_row_major(&e.r, &e.t);
                let mut pairs = Vec::new();
                for (gt_id, g) in gt.iter().enumerate() {
                    if g.obj_id != obj_id {
                        continue;
                    }
                    let [mssd, mspd, ad] =
                        errors::pose_errors(&est_pose, &gt_poses[gt_id], model, &camera)
                            .with_context(|| {
                                format!("scene {scene_id} image {im_id} object {obj_id}")
                            })?;
                    pairs.push(PairErrors {
                        gt_id,
                        vsd: None,
                        mssd,
                        mspd,
                        ad,
                    });
                }
                ests.push(EstRecord {
                    est_index: i,
                    obj_id,
                    score: e.score,
                    pairs,
                });
            }
        }

        // VSD: render what the overlapping pairs need, in one batch per image.
        if let (Some(depth), Some(r)) = (&depth, renderer.as_deref_mut()) {
            let dist_test = errors::depth_to_dist(&depth.data, width, height, &camera);
            let mut jobs: Vec<DepthJob> = Vec::new();
            let mut gt_job: HashMap<usize, usize> = HashMap::new();
            let mut est_job: HashMap<usize, usize> = HashMap::new();
            for (ei, e) in ests.iter().enumerate() {
                let model = models.get(e.obj_id)?;
                let ep = Pose::from_row_major(&estimates[e.est_index].r, &estimates[e.est_index].t);
                for p in &e.pairs {
                    let gp = &gt_poses[p.gt_id];
                    if !errors::overlapping_sphere_projections(0.5 * model.diameter, ep.t, gp.t) {
                        continue;
                    }
                    let job = |pose: Pose| DepthJob {
                        obj_id: e.obj_id,
                        pose,
                        camera,
                        width,
                        height,
                    };
                    if let std::collections::hash_map::Entry::Vacant(v) = gt_job.entry(p.gt_id) {
                        v.insert(jobs.len());
                        jobs.push(job(*gp));
                    }
                    if let std::collections::hash_map::Entry::Vacant(v) = est_job.entry(ei) {
                        v.insert(jobs.len());
                        jobs.push(job(ep));
                    }
                }
            }
            let depths = r.render_depth(&jobs)?;
            let dists: Vec<Vec<f64>> = depths
                .iter()
                .map(|d| errors::depth_to_dist(d, width, height, &camera))
                .collect();
            for (ei, e) in ests.iter_mut().enumerate() {
                let diameter = models.get(e.obj_id)?.diameter;
                for p in &mut e.pairs {
                    let est_t = glam::DVec3::from_array(estimates[e.est_index].t);
                    let overlap = errors::overlapping_sphere_projections(
                        0.5 * diameter,
                        est_t,
                        gt_poses[p.gt_id].t,
                    );
                    let jobs = (est_job.get(&ei), gt_job.get(&p.gt_id));
                    p.vsd = Some(match jobs {
                        (Some(&je), Some(&jg)) if overlap => errors::vsd_errors(
                            &dist_test,
                            &dists[je],
                            &dists[jg],
                            cfg.vsd_delta,
                            &cfg.vsd_taus,
                            diameter,
                        ),
                        // eval_calc_errors.py: no overlap of the sphere projections → 1 per τ.
                        _ => vec![1.0; cfg.vsd_taus.len()],
                    });
                }
            }
        }

        out.push(ImageEval {
            scene_id,
            im_id,
            width,
            height,
            gts,
            ests,
            vsd: depth.is_some(),
            vsd_skipped,
        });
    }
    Ok(out)
}

/// The whole evaluation: models, errors, matching, scores and the report.
/// `dataset_name` only labels the report.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    ds: &BopDataset,
    split: &str,
    targets: &[TestTarget],
    estimates: &[Estimate],
    models: &EvalModels,
    cfg: &EvalConfig,
    renderer: Option<&mut dyn DepthRenderer>,
    progress: bool,
) -> Result<EvalReport> {
    let images = compute_errors(
        ds, split, targets, estimates, models, cfg, renderer, progress,
    )?;
    Ok(report::build_report(&images, models, cfg, estimates.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scores::{count, ErrorKind};

    #[test]
    fn valid_gts_take_the_most_visible_instances() {
        // Two instances of object 1 (visibility 0.2, 0.9), one of object 2, one of 3 (no target).
        let objs = [1, 2, 1, 3];
        let visib = [0.2, 0.5, 0.9, 1.0];
        let t: BTreeMap<u32, u32> = [(1, 1), (2, 1)].into_iter().collect();
        assert_eq!(
            valid_gts(&objs, Some(&visib), &t),
            vec![false, true, true, false]
        );
        let t2: BTreeMap<u32, u32> = [(1, 5)].into_iter().collect();
        assert_eq!(
            valid_gts(&objs, Some(&visib), &t2),
            vec![true, false, true, false]
        );
        assert_eq!(valid_gts(&objs, None, &t), vec![true, true, true, false]);
    }

    fn pair(gt_id: usize, mssd: f64) -> PairErrors {
        PairErrors {
            gt_id,
            vsd: None,
            mssd,
            mspd: 0.0,
            ad: 0.0,
        }
    }

    #[test]
    fn recall_counts_over_all_targets() {
        // Object 1 (diameter 100): 2 targets, one found (MSSD 4 mm), a second estimate with a
        // lower score and error 1 mm goes to the same GT only if free: GT 0 is taken by the
        // first, GT 1 has error 30 mm. Object 2: one target, no estimate.
        let im = ImageEval {
            scene_id: 1,
            im_id: 1,
            width: 640,
            height: 480,
            gts: vec![
                GtRecord {
                    obj_id: 1,
                    valid: true,
                    visib_fract: None,
                },
                GtRecord {
                    obj_id: 1,
                    valid: true,
                    visib_fract: None,
                },
                GtRecord {
                    obj_id: 2,
                    valid: true,
                    visib_fract: None,
                },
            ],
            ests: vec![
                EstRecord {
                    est_index: 0,
                    obj_id: 1,
                    score: 0.9,
                    pairs: vec![pair(0, 4.0), pair(1, 50.0)],
                },
                EstRecord {
                    est_index: 1,
                    obj_id: 1,
                    score: 0.5,
                    pairs: vec![pair(0, 1.0), pair(1, 30.0)],
                },
            ],
            vsd: false,
            vsd_skipped: None,
        };
        let d: BTreeMap<u32, f64> = [(1, 100.0), (2, 100.0)].into_iter().collect();
        let c = count(
            std::slice::from_ref(&im),
            ErrorKind::Mssd,
            0.05,
            &d,
            &|_| true,
        );
        assert_eq!((c.tp, c.targets), (1, 3));
        assert_eq!(c.per_object[&1], (1, 2));
        assert_eq!(c.per_object[&2], (0, 1));
        // At 0.35 both estimates match: the second takes GT 1.
        let c = count(
            std::slice::from_ref(&im),
            ErrorKind::Mssd,
            0.35,
            &d,
            &|_| true,
        );
        assert_eq!((c.tp, c.targets), (2, 3));
        // MSPD is scaled by 640 / width: 0 px stays 0.
        let c = count(std::slice::from_ref(&im), ErrorKind::Mspd, 5.0, &d, &|_| {
            true
        });
        assert_eq!(c.tp, 2);
    }
}
