//! The shipped LM-O detector (`assets/lmo/detector`, trained on synthetic scenes only) on the
//! real LM-O test images of `../shared/data/lmo`: recall at IoU 0.5 and mean IoU of each
//! object's best box against the ground truth's `bbox_visib`, per object and overall. The
//! floors sit below what the shipped weights measured (see `assets/lmo/detector/README.md`);
//! `--detections builtin` hands these boxes to the pipeline.
use std::path::PathBuf;

use dpod::detections::{detect_scene, score_detections, write_bop_detections};
use dpod::estimate::BuiltinDetector;
use dpod_tests::{data_dir, gpu};

/// Overall recall at IoU 0.5 on the LM-O images, and mean IoU: measured 0.504 and 0.371 after
/// stage 4 (textured clutter; 383 targets in 50 images; after stage 3 0.454 and 0.358, after
/// stage 2 0.431 and 0.325, after stage 1 alone 0.326 and 0.245; the earlier plain-backbone
/// detector: 0.144 and 0.114).
const RECALL_FLOOR: f64 = 0.47;
const MEAN_IOU_FLOOR: f64 = 0.34;

#[test]
fn the_shipped_lmo_detector_finds_objects_in_real_images() {
    let Some(data) = data_dir() else { return };
    let weights = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/lmo/detector/detector.safetensors"
    ));
    let ctx = gpu();
    let mut det = BuiltinDetector::load(&ctx, &weights).unwrap();
    let objects = det.detector.config().objects.clone();
    let ds = dpod_data::BopDataset::open(data.join("lmo")).unwrap();
    let mut scenes = Vec::new();
    for sid in ds.scene_ids("test").unwrap() {
        let scene = dpod_data::Scene::open(&ds, "test", sid).unwrap();
        let d = detect_scene(&mut det, &scene, |_| {}).unwrap();
        scenes.push((scene, d));
    }
    let refs: Vec<_> = scenes.iter().map(|(s, d)| (s, d.as_slice())).collect();
    let r = score_detections(&refs, &objects).unwrap();
    for (id, m) in &r.per_object {
        eprintln!(
            "object {id:2}: {:3} targets, recall@0.5 {:.3}, mean IoU {:.3}, precision {:.3}",
            m.objects, m.recall, m.mean_iou, m.precision
        );
    }
    let m = r.overall;
    eprintln!(
        "all: {} targets in {} images, recall@0.5 {:.3}, mean IoU {:.3}, precision {:.3}, \
         {:.0} ms per image",
        m.objects,
        r.images,
        m.recall,
        m.mean_iou,
        m.precision,
        1e3 * r.seconds_per_image
    );
    assert_eq!(r.images, 50, "the 50 LM-O test images");
    assert!(m.objects > 100, "{} targets", m.objects);
    assert!(
        m.recall >= RECALL_FLOOR,
        "recall@0.5 {} below {RECALL_FLOOR}",
        m.recall
    );
    assert!(
        m.mean_iou >= MEAN_IOU_FLOOR,
        "mean IoU {} below {MEAN_IOU_FLOOR}",
        m.mean_iou
    );
    // The detections file round-trips through the BOP reader of `dpod estimate`.
    let out = std::env::temp_dir().join(format!("dpod-lmo-dets-{}.json", std::process::id()));
    let all: Vec<_> = scenes.iter().flat_map(|(_, d)| d.iter().cloned()).collect();
    write_bop_detections(&out, &all).unwrap();
    let back = dpod::estimate::load_detections(&out).unwrap();
    let n: usize = back.values().map(Vec::len).sum();
    assert_eq!(n, all.iter().map(|i| i.detections.len()).sum::<usize>());
    let _ = std::fs::remove_file(&out);
}
