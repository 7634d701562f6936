//! `--refine icp` on real RGB-D data (issue 17, item 3): every ground-truth instance of the
//! YCB-Video clip in `../shared/data/ycbv` with at least 10 % of its silhouette visible, its
//! pose perturbed by 5° about a random axis through the object and 15 mm along a random
//! direction (seeded), refined exactly as `dpod estimate --refine icp` refines an estimate
//! (`dpod::icp_refine::refine_with_depth`: the sensor points inside the box within 0.6
//! diameters of the estimate's depth, point-to-plane ICP from the estimate's front-facing model
//! points), with the ground-truth visible box (`bbox_visib`) as the detection; also from 10° and
//! 30 mm. Prints the fractions with ADD-S < 0.1 d and < 0.05 d and the mean ADD-S before and
//! after, and the time per object; the floors sit below the measured figures (README, "ICP on
//! real depth").
//!
//! With `DPOD_ICP_STARTS=FILE` the test also writes every start, ground truth and result, with
//! the models' ICP points, to FILE (JSON) for `tests/reference/open3d_icp_ycbv.py`, which runs
//! Open3D's point-to-plane ICP from the same starts on the same scene points.
use std::time::Instant;

use dpod::data::BopDataset;
use dpod::geometry::{adds, Camera, DepthImage, PointSet, Pose};
use dpod::icp_refine::IcpModel;
use dpod::render::{gt_info, RenderOptions, Renderer};
use dpod::render_image::{gt_view, open_scene};
use dpod_tests::multiview_scene::perturb;
use dpod_tests::{data_dir, gpu};
use rand::SeedableRng;

/// Floors on the fraction of instances with ADD-S below 0.1 d and 0.05 d after ICP, from
/// starts 5°/15 mm and 10°/30 mm off; measured values in the README ("ICP on real depth").
const FLOORS_5_15: (f64, f64) = (0.95, 0.95);
const FLOORS_10_30: (f64, f64) = (0.75, 0.75);

/// What one setting's run did: ADD-S / diameter before and after ICP of every instance, the
/// seconds ICP took in all, and per instance (as JSON) the start, the truth and the result.
struct IcpRun {
    errors: Vec<(f64, f64)>,
    seconds: f64,
    instances: Vec<serde_json::Value>,
    models: serde_json::Map<String, serde_json::Value>,
}

fn pose_json(p: &Pose) -> serde_json::Value {
    serde_json::json!({"R": p.r_row_major(), "t": p.t.to_array()})
}

/// ICP of every instance from starts `deg`° and `mm` mm off the ground truth.
fn icp_from_perturbed_starts(deg: f64, mm: f64, seed: u64) -> Option<IcpRun> {
    let data = data_dir()?;
    let ctx = gpu();
    let dataset = BopDataset::open(data.join("ycbv")).unwrap();
    let scene_id = dataset.scene_ids("test").unwrap()[0];
    let (scene, models) = open_scene(&dataset, "test", scene_id, &ctx).unwrap();
    let mut renderer = Renderer::new(ctx.clone());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut errors, mut seconds) = (Vec::new(), 0.0);
    let (mut instances, mut models_json) = (Vec::new(), serde_json::Map::new());
    let mut icp_models = std::collections::BTreeMap::new();
    for im_id in scene.image_ids() {
        let view = gt_view(&models, &scene, im_id).unwrap();
        let (_, stats) = gt_info(
            &mut renderer,
            &models.store,
            &view,
            &RenderOptions::default(),
        )
        .unwrap();
        let sensor = dpod::data::load_depth_mm(
            &scene.depth_path(im_id).unwrap(),
            scene.depth_scale(im_id).unwrap(),
        )
        .unwrap();
        let depth =
            DepthImage::new(sensor.width as usize, sensor.height as usize, sensor.data).unwrap();
        let k = view.intrinsics;
        let camera = Camera::new(k.fx, k.fy, k.cx, k.cy);
        for (inst, gt) in scene.gt[&im_id].iter().enumerate() {
            if stats[inst].visib_fract < 0.1 {
                continue;
            }
            let info = &models.infos[&gt.obj_id];
            let mesh = &models.meshes[models.index(gt.obj_id).unwrap()];
            let model = icp_models
                .entry(gt.obj_id)
                .or_insert_with(|| IcpModel::new(mesh, info));
            let points = PointSet::new(model.points.clone()).unwrap();
            let truth = Pose::from_row_major(&gt.cam_r_m2c, &gt.cam_t_m2c);
            let start = perturb(&truth, model.centre, deg, mm, &mut rng);
            let b = stats[inst].bbox_visib;
            let bbox = [b[0] as f64, b[1] as f64, b[2] as f64, b[3] as f64];
            let t = Instant::now();
            let refined = dpod::icp_refine::refine_with_depth(model, &start, bbox, &depth, &camera)
                .unwrap()
                .unwrap_or(start);
            let took = t.elapsed().as_secs_f64();
            seconds += took;
            models_json.entry(gt.obj_id.to_string()).or_insert_with(|| {
                let xyz = |v: &[glam::DVec3]| v.iter().map(|p| p.to_array()).collect::<Vec<_>>();
                serde_json::json!({
                    "points": xyz(&model.points),
                    "normals": xyz(&model.normals),
                    "centre": model.centre.to_array(),
                    "diameter": info.diameter,
                })
            });
            instances.push(serde_json::json!({
                "im_id": im_id,
                "obj_id": gt.obj_id,
                "depth": scene.depth_path(im_id).unwrap(),
                "depth_scale": scene.depth_scale(im_id).unwrap(),
                "camera": [k.fx, k.fy, k.cx, k.cy],
                "bbox_visib": bbox,
                "start": pose_json(&start),
                "truth": pose_json(&truth),
                "dpod": pose_json(&refined),
                "dpod_s": took,
            }));
            let before = adds(&start, &truth, &points).unwrap() / info.diameter;
            let after = adds(&refined, &truth, &points).unwrap() / info.diameter;
            eprintln!(
                "{deg}°/{mm} mm, image {im_id} object {}: ADD-S {:.1} % -> {:.1} % of the \
                 diameter",
                gt.obj_id,
                before * 100.0,
                after * 100.0
            );
            errors.push((before, after));
        }
    }
    Some(IcpRun {
        errors,
        seconds,
        instances,
        models: models_json,
    })
}

#[test]
fn icp_on_ycbv_sensor_depth_recovers_perturbed_poses() {
    let mut dump = Vec::new();
    for (deg, mm, floors) in [(5.0, 15.0, FLOORS_5_15), (10.0, 30.0, FLOORS_10_30)] {
        let Some(run) = icp_from_perturbed_starts(deg, mm, 17) else {
            return;
        };
        let (errors, seconds) = (&run.errors, run.seconds);
        dump.push(serde_json::json!({
            "deg": deg,
            "mm": mm,
            "instances": run.instances,
            "models": run.models,
        }));
        let n = errors.len();
        let within = |t: f64, after: bool| {
            errors
                .iter()
                .filter(|(b, a)| if after { *a } else { *b } < t)
                .count() as f64
                / n as f64
        };
        let mean = |after: bool| {
            errors
                .iter()
                .map(|(b, a)| if after { *a } else { *b })
                .sum::<f64>()
                / n as f64
        };
        eprintln!(
            "YCB-V ICP from {deg}°/{mm} mm: {n} instances; ADD-S < 0.1 d {:.3} -> {:.3}, < 0.05 d \
             {:.3} -> {:.3}, mean ADD-S {:.2} % -> {:.2} % of the diameter; {:.1} ms per object",
            within(0.1, false),
            within(0.1, true),
            within(0.05, false),
            within(0.05, true),
            100.0 * mean(false),
            100.0 * mean(true),
            seconds * 1e3 / n as f64
        );
        assert!(n >= 40, "only {n} instances");
        assert!(
            mean(true) < 0.7 * mean(false),
            "{deg}°/{mm} mm: mean ADD-S {:.3} -> {:.3}",
            mean(false),
            mean(true)
        );
        assert!(
            within(0.1, true) >= floors.0,
            "{deg}°/{mm} mm: {:.3} within 0.1 d after ICP",
            within(0.1, true)
        );
        assert!(
            within(0.05, true) >= floors.1,
            "{deg}°/{mm} mm: {:.3} within 0.05 d after ICP",
            within(0.05, true)
        );
    }
    if let Some(path) = std::env::var_os("DPOD_ICP_STARTS") {
        let json = serde_json::to_string(&dump).unwrap();
        std::fs::write(&path, json).unwrap();
        eprintln!("starts and results written to {}", path.to_string_lossy());
    }
}
