//! The pipeline end to end on a `dpod synth` dataset of the demo object, with the hard
//! rasterizer's NOCS at the ground-truth poses as perfect predictions (quantised to 256 bins
//! like CENet's heads): crops → correspondences → PnP-RANSAC (RGB) or Kabsch-RANSAC on the depth
//! (RGB + D-Kabsch) → BOP results → `dpod eval`. Any error in crops, crop intrinsics, decoding,
//! the solvers or the evaluation shows as lost recall.
use std::collections::BTreeMap;

use dpod::crop_quality::{crop_quality, GroundTruthModels};
use dpod::data::{BopDataset, Scene};
use dpod::eval::{evaluate, Estimate, EvalConfig, EvalModels, GpuDepthRenderer};
use dpod::geometry::{Camera, NocsFrame, Pose};
use dpod::mesh::ModelInfo;
use dpod::pipeline::{Detection, ImageInput, Pipeline, RenderedNocsPredictor, Variant};
use dpod::render::{MeshStore, Renderer};
use dpod::synth::{synthesize, SynthConfig};
use dpod_tests::gpu;

#[test]
fn perfect_correspondences_give_full_recall_for_both_variants() {
    let ctx = gpu();
    let mesh = dpod::mesh::primitives::demo_object();
    let info = ModelInfo::from_mesh(&mesh);
    let (mut models, mut infos) = (BTreeMap::new(), BTreeMap::new());
    models.insert(1u32, mesh.clone());
    infos.insert(1u32, info.clone());
    let dir = std::env::temp_dir().join(format!("dpod-test-pipeline-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = SynthConfig {
        images: 4,
        objects_per_image: 3,
        seed: 21,
        ..Default::default()
    };
    synthesize(&ctx, &models, &infos, &cfg, &dir, "test", |_, _| {}).unwrap();
    let ds = BopDataset::open(&dir).unwrap();
    let scene = Scene::open(&ds, "test", 0).unwrap();
    let frame = NocsFrame::new(info.min.into(), info.size.into()).unwrap();
    let predictor = RenderedNocsPredictor {
        renderer: Renderer::new(ctx.clone()),
        store: MeshStore::new(&ctx, &[&mesh]).unwrap(),
        objects: BTreeMap::from([(1, (0, frame))]),
        poses: Vec::new(),
        bins: 256,
    };
    let mut pipeline = Pipeline::new(predictor, Variant::Rgb);
    pipeline.keep_correspondences = true;
    let mut truth =
        GroundTruthModels::load(&ctx, &ds, &infos.keys().copied().collect::<Vec<_>>()).unwrap();
    let mut quality = Vec::new();
    let eval_models = EvalModels::load(&ds, &[1]).unwrap();
    let targets = ds.test_targets().unwrap().unwrap();
    for variant in [Variant::Rgb, Variant::RgbDKabsch] {
        pipeline.variant = variant;
        let mut estimates = Vec::new();
        for im in scene.image_ids() {
            let rgb = dpod::data::load_rgb(&scene.rgb_path(im).unwrap()).unwrap();
            let depth = dpod::data::load_depth_mm(&scene.depth_path(im).unwrap(), 1.0).unwrap();
            let k = scene.cameras[&im].cam_k;
            let gt = &scene.gt[&im];
            let info = &scene.gt_info.as_ref().unwrap()[&im];
            let detections: Vec<Detection> = gt
                .iter()
                .zip(info)
                .map(|(g, i)| Detection {
                    obj_id: g.obj_id,
                    bbox: i.bbox_visib.map(f64::from),
                    score: 1.0,
                })
                .collect();
            pipeline.predictor.poses = gt
                .iter()
                .map(|g| Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c))
                .collect();
            let image = ImageInput {
                width: rgb.width as usize,
                height: rgb.height as usize,
                rgb: &rgb.data,
                depth: Some(&depth.data),
                camera: Camera::new(k[0], k[4], k[2], k[5]),
            };
            let poses = pipeline.estimate(&image, &detections).unwrap();
            if variant == Variant::Rgb {
                let q = crop_quality(
                    &mut truth,
                    &image.camera,
                    gt,
                    &pipeline.last_correspondences,
                    pipeline.pnp.threshold,
                )
                .unwrap();
                assert_eq!(q.len(), detections.len());
                quality.extend(
                    q.into_iter()
                        .map(|q| q.expect("every crop has its instance")),
                );
                // Against poses 30 mm off (about 15 px here), the same correspondences
                // support the "true" pose nowhere.
                let shifted: Vec<_> = gt
                    .iter()
                    .map(|g| {
                        let mut g = g.clone();
                        g.cam_t_m2c[0] += 30.0;
                        g
                    })
                    .collect();
                let off = crop_quality(
                    &mut truth,
                    &image.camera,
                    &shifted,
                    &pipeline.last_correspondences,
                    pipeline.pnp.threshold,
                )
                .unwrap();
                for q in off.into_iter().flatten() {
                    let f = q.true_pose_inliers.unwrap();
                    assert!(f < 0.05, "{f} of the correspondences fit a pose 30 mm off");
                }
            }
            assert_eq!(
                poses.len(),
                detections.len(),
                "{variant:?} image {im}: a detection got no pose"
            );
            for p in poses {
                assert!(p.correspondences > 100 && p.inliers * 10 >= p.correspondences * 9);
                estimates.push(Estimate {
                    scene_id: 0,
                    im_id: im,
                    obj_id: p.detection.obj_id,
                    score: p.score,
                    r: p.pose.r_row_major(),
                    t: p.pose.t.to_array(),
                    time: -1.0,
                });
            }
        }
        let mut depth_renderer = GpuDepthRenderer::new(ctx.clone(), &eval_models).unwrap();
        let report = evaluate(
            &ds,
            "test",
            &targets,
            &estimates,
            &eval_models,
            &EvalConfig::default(),
            Some(&mut depth_renderer),
            false,
        )
        .unwrap();
        eprintln!(
            "{variant:?}: AR {:.3} ({}), VSD {:?}, MSSD {:.3}, MSPD {:.3}, ADD(-S) {:.3}",
            report.ar,
            report.ar_label,
            report.ar_vsd,
            report.ar_mssd,
            report.ar_mspd,
            report.add_recall
        );
        assert_eq!(report.add_recall, 1.0, "{variant:?}");
        assert!(
            report.ar_mssd >= 0.99 && report.ar_mspd >= 0.99,
            "{variant:?}"
        );
        assert!(report.ar >= 0.95, "{variant:?}: AR {}", report.ar);
    }
    // The crop figures of perfect predictions: exact coordinates wherever the prediction and the
    // ground truth overlap (256 bins of a 136 mm object: under 0.3 mm of quantisation), masks
    // that differ only where another instance occludes the crop's, and a centre baseline far off.
    let n = quality.len() as f64;
    let mean_iou = quality.iter().map(|q| q.mask_iou).sum::<f64>() / n;
    let mean_box = quality.iter().map(|q| q.box_iou).sum::<f64>() / n;
    eprintln!("perfect predictions: mean mask IoU {mean_iou:.3} (the box as a mask {mean_box:.3})");
    for q in &quality {
        let (e, c) = (q.corr_err_mm.unwrap(), q.centre_err_mm.unwrap());
        assert!(
            e < 0.5,
            "correspondence error {e} mm of a perfect prediction"
        );
        assert!(c > 20.0, "the centre baseline's error {c} mm");
        let f = q.true_pose_inliers.unwrap();
        assert!(f > 0.9, "{f} of perfect correspondences fit the true pose");
    }
    assert!(
        mean_iou > 0.9 && mean_iou > mean_box,
        "mean mask IoU {mean_iou}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
