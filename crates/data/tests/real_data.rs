//! Parses every BOP file of the data folder (skipped if it is missing).

use crate::common;

use dpod_data::{
    load_depth_mm, load_depth_mm_sized, load_rgb, load_rgb_sized, load_scene_gt_info, BopDataset,
    DataError, Scene,
};

#[test]
fn lmo_dataset() {
    let Some(data) = common::data_dir() else {
        return;
    };
    let ds = BopDataset::open(data.join("lmo")).expect("open");
    let cam = ds.camera().expect("camera").expect("camera.json exists");
    assert_eq!((cam.width, cam.height), (640, 480));
    assert!((cam.fx - 572.4114).abs() < 1e-9 && (cam.cy - 242.04899).abs() < 1e-9);
    assert_eq!(cam.depth_scale, 1.0);
    assert_eq!(ds.scene_ids("test").expect("scenes"), vec![2]);
    assert!(ds.model_path(5).is_file());
    assert!(ds.models_info_path().is_file());

    let scene = Scene::open(&ds, "test", 2).expect("scene");
    let ids = scene.image_ids();
    assert_eq!(ids.len(), 50);
    assert_eq!(ids[0], 3);
    assert_eq!(scene.gt.len(), 50);
    let info = scene.gt_info.as_ref().expect("gt_info");
    assert_eq!(info.len(), 50);
    // Image 3, first instance: obj 1 (ape).
    let g = &scene.gt[&3][0];
    assert_eq!(g.obj_id, 1);
    assert!((g.cam_t_m2c[2] - 1112.83112737).abs() < 1e-6);
    assert!((g.cam_r_m2c[0] - 0.87547542).abs() < 1e-9);
    let gi = &info[&3][0];
    assert_eq!(gi.bbox_obj, [388, 164, 34, 45]);
    assert_eq!(gi.bbox_visib, [401, 164, 20, 33]);
    assert_eq!(
        (gi.px_count_all, gi.px_count_valid, gi.px_count_visib),
        (1127, 1105, 225)
    );
    for (im, poses) in &scene.gt {
        for p in poses {
            assert!(
                [1, 5, 6, 8, 9, 10, 11, 12].contains(&p.obj_id),
                "image {im}"
            );
            // Rotation rows are (nearly) unit length: LM-O annotations deviate by up to ~1 %.
            for r in 0..3 {
                let n: f64 = (0..3).map(|c| p.cam_r_m2c[3 * r + c].powi(2)).sum();
                assert!((n - 1.0).abs() < 2e-2);
            }
        }
    }
    for c in scene.cameras.values() {
        assert_eq!(c.depth_scale, 1.0);
        assert_eq!(c.intrinsics(), (cam.fx, cam.fy, cam.cx, cam.cy));
    }

    let targets = ds.test_targets().expect("targets").expect("exists");
    assert!(!targets.is_empty());
    for t in &targets {
        assert_eq!(t.scene_id, 2);
        assert!(scene.gt.contains_key(&t.im_id));
        assert!(t.inst_count >= 1);
    }

    // Every RGB image loads at the camera size; depth only for image 3.
    for &im in &ids {
        let p = scene.rgb_path(im).expect("rgb");
        let img = load_rgb_sized(&p, cam.width, cam.height).expect("load");
        assert_eq!(img.data.len(), 640 * 480 * 3);
    }
    assert!(scene.depth_path(36).is_none());
    let dp = scene.depth_path(3).expect("depth for image 3");
    let d =
        load_depth_mm_sized(&dp, scene.depth_scale(3).expect("scale"), 640, 480).expect("depth");
    let valid: Vec<f32> = d.data.iter().copied().filter(|&v| v > 0.0).collect();
    assert!(valid.len() > 640 * 480 / 2);
    let mean = valid.iter().map(|&v| f64::from(v)).sum::<f64>() / valid.len() as f64;
    // The objects are about 1 m away.
    assert!(mean > 500.0 && mean < 2000.0, "mean depth {mean}");
    // Wrong expected size is an error naming the file.
    match load_rgb_sized(&scene.rgb_path(3).expect("rgb"), 320, 240) {
        Err(DataError::Size { path, .. }) => assert!(path.ends_with("000003.png")),
        other => panic!("expected size error, got {other:?}"),
    }
    // RGB is not 16-bit depth.
    assert!(matches!(
        load_depth_mm(&scene.rgb_path(3).expect("rgb"), 1.0),
        Err(DataError::Format { .. })
    ));
    let _ = load_scene_gt_info(&scene.dir.join("scene_gt_info.json")).expect("reparse");
}

#[test]
fn ycbv_dataset() {
    let Some(data) = common::data_dir() else {
        return;
    };
    let ds = BopDataset::open(data.join("ycbv")).expect("open");
    assert!(ds.camera().expect("camera").is_none());
    assert!(ds.test_targets().expect("targets").is_none());
    assert_eq!(ds.scene_ids("test").expect("scenes"), vec![49]);
    let scene = Scene::open(&ds, "test", 49).expect("scene");
    assert_eq!(scene.image_ids(), (1..=20).collect::<Vec<_>>());
    assert!(scene.gt_info.is_none());
    for (&im, c) in &scene.cameras {
        assert_eq!(c.depth_scale, 0.1, "image {im}");
        assert!((c.cam_k[0] - 1066.778).abs() < 1e-9);
    }
    for im in scene.image_ids() {
        assert!(!scene.gt[&im].is_empty());
        let rgb = load_rgb(&scene.rgb_path(im).expect("rgb")).expect("load");
        assert_eq!((rgb.width, rgb.height), (640, 480));
        let d = load_depth_mm(&scene.depth_path(im).expect("depth"), 0.1).expect("depth");
        let valid = d.data.iter().filter(|&&v| v > 0.0).count();
        assert!(valid > 1000);
        let max = d.data.iter().copied().fold(0.0f32, f32::max);
        assert!(max < 65535.0 * 0.1 + 1.0);
    }
    for id in 1..=21 {
        assert!(ds.model_path(id).is_file());
    }
}

#[test]
fn missing_dirs_are_errors() {
    let Some(data) = common::data_dir() else {
        return;
    };
    assert!(matches!(
        BopDataset::open(data.join("nope")),
        Err(DataError::NotFound { .. })
    ));
    let ds = BopDataset::open(data.join("lmo")).expect("open");
    assert!(matches!(
        Scene::open(&ds, "test", 7),
        Err(DataError::NotFound { .. })
    ));
    assert!(ds.scene_ids("train_pbr").is_err());
    let scene = Scene::open(&ds, "test", 2).expect("scene");
    assert!(matches!(
        scene.rgb_path(999_999),
        Err(DataError::NotFound { .. })
    ));
}
