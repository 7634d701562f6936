//! `dpod refine`'s path end to end on a calibrated multi-view sequence: a static `dpod synth`
//! scene of the demo object seen by 6 cameras (cam_R_w2c / cam_t_w2c written), per-view poses
//! from the shipped CENet with PnP-RANSAC, then joint refinement in sets of 2 views from the
//! same CENet's predictions. The refined poses must be closer to the ground truth: mean ADD at
//! most 0.8 × the per-view estimates' (measured: 32.7 → 23.1 mm; one set reaches 1.7 mm in
//! both views, the other two do not lower eq. 7's score in both of their views and keep
//! their per-view estimates, `RefineConfig::require_majority`; without that rule one of them
//! reached 16.9 mm and the other converged from its worse view's pose to 51.8 mm).
use std::collections::BTreeMap;
use std::path::PathBuf;

use dpod::data::{BopDataset, Scene};
use dpod::estimate::{estimate_scene, DetectionSource, NetworksConfig, StageTimes};
use dpod::geometry::{metrics, NocsFrame, Pose, Symmetries};
use dpod::multiview::{camera_poses, refine_scene, view_sets, CameraPoses, RefineModel};
use dpod::pipeline::{Pipeline, Variant};
use dpod::synth::{synthesize, SynthConfig};
use dpod_refine::{MultiViewRefiner, RefineConfig, ViewSampling};
use dpod_tests::gpu;
use glam::DVec3;

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn joint_refinement_improves_the_demo_models_per_view_poses() {
    let ctx = gpu();
    let models_dir = root().join("assets/demo/models");
    let infos = dpod::mesh::load_models_info(&models_dir.join("models_info.json")).unwrap();
    let mesh = dpod::mesh::load_mesh(&models_dir.join("obj_000001.ply")).unwrap();
    let models = BTreeMap::from([(1u32, mesh.clone())]);
    let dir = std::env::temp_dir().join(format!("dpod-refine-seq-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = SynthConfig {
        images: 6,
        objects_per_image: 1,
        seed: 4,
        static_scene_max_angle: Some(30.0),
        ..Default::default()
    };
    synthesize(&ctx, &models, &infos, &cfg, &dir, "test", |_, _| {}).unwrap();
    let ds = BopDataset::open(&dir).unwrap();
    let scene = Scene::open(&ds, "test", 0).unwrap();

    let nets = NetworksConfig::load(&root().join("assets/demo/cenet/networks.json")).unwrap();
    let predictor = nets.predictor(&ctx, &infos).unwrap();
    let mut pipeline = Pipeline::new(predictor, Variant::Rgb);
    let mut times = StageTimes::default();
    let estimates = estimate_scene(
        &mut pipeline,
        &ds,
        &scene,
        0,
        &mut DetectionSource::GroundTruth,
        None,
        &mut times,
        |_, _| Ok(()),
    )
    .unwrap();
    assert_eq!(estimates.len(), 6, "every view has a per-view pose");

    let cams = camera_poses(&scene, CameraPoses::Scene).unwrap();
    let sets = view_sets(&scene.image_ids(), &cams, 2, ViewSampling::Random(1));
    assert_eq!(sets.len(), 3);
    let info = &infos[&1];
    let frame = NocsFrame::new(info.min.into(), info.size.into()).unwrap();
    let points: Vec<DVec3> = mesh
        .positions
        .iter()
        .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    let refiner =
        MultiViewRefiner::new(ctx.clone(), &mesh, frame, Symmetries::none(), info.diameter)
            .unwrap();
    let mut rmodels = BTreeMap::from([(
        1u32,
        RefineModel {
            refiner,
            points: points.clone(),
        },
    )]);
    let refined = refine_scene(
        &scene,
        0,
        &estimates,
        &cams,
        &sets,
        &mut pipeline.predictor,
        &mut rmodels,
        &RefineConfig::default(),
    )
    .unwrap();
    assert_eq!(
        refined.len(),
        6,
        "a refined pose in every view of every set"
    );

    let add = |e: &dpod::eval::Estimate| {
        let g = &scene.gt[&e.im_id][0];
        let gt = Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c);
        metrics::add(&Pose::from_row_major(&e.r, &e.t), &gt, &points).unwrap()
    };
    let before: BTreeMap<u32, f64> = estimates.iter().map(|e| (e.im_id, add(e))).collect();
    let after: BTreeMap<u32, f64> = refined.iter().map(|e| (e.im_id, add(e))).collect();
    for (im, b) in &before {
        eprintln!("image {im}: ADD {b:.1} -> {:.1} mm", after[im]);
    }
    let mean = |m: &BTreeMap<u32, f64>| m.values().sum::<f64>() / m.len() as f64;
    eprintln!("mean ADD {:.1} -> {:.1} mm", mean(&before), mean(&after));
    assert!(
        mean(&after) < 0.8 * mean(&before),
        "refinement took the mean ADD from {:.1} to {:.1} mm",
        mean(&before),
        mean(&after)
    );
    let _ = std::fs::remove_dir_all(&dir);
}
