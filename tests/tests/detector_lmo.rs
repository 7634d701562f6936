//! The shipped LM-O detector (`assets/lmo/detector`, trained on synthetic scenes only) on the
//! real LM-O test images of `../shared/data/lmo`: recall at IoU 0.5 and mean IoU of each
//! object's best box against the ground truth's `bbox_visib`, per object and overall. The
//! floors sit below what the shipped weights measured (see `assets/lmo/detector/README.md`);
//! `--detections builtin` hands these boxes to the pipeline. Split by image for `dpod detect
//! --baseline`, the recall adds up to the same figures.
use std::path::PathBuf;

use dpod::detections::{detect_scene, recall_by_image, score_detections, write_bop_detections};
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
    // Split by image (`dpod detect --baseline`), the recall adds up to the report's, overall
    // and per object; against a copy without the ape's boxes the comparison loses exactly the
    // ape's recall, with an interval below zero, and nothing elsewhere.
    let split = recall_by_image(&refs, &objects).unwrap();
    let same = dpod_eval::compare::compare("recall@0.5", &split, &split, 500, 1).unwrap();
    assert!((same.overall.candidate - m.recall).abs() < 1e-12);
    for (id, o) in &r.per_object {
        assert!(
            (same.per_object[id].candidate - o.recall).abs() < 1e-12,
            "object {id}"
        );
    }
    let no_ape: Vec<Vec<_>> = scenes
        .iter()
        .map(|(_, d)| {
            d.iter()
                .map(|im| {
                    let mut im = im.clone();
                    im.detections.retain(|x| x.obj_id != 1);
                    im
                })
                .collect()
        })
        .collect();
    let worse: Vec<_> = scenes
        .iter()
        .zip(&no_ape)
        .map(|((s, _), d)| (s, d.as_slice()))
        .collect();
    let c = dpod_eval::compare::compare(
        "recall@0.5",
        &split,
        &recall_by_image(&worse, &objects).unwrap(),
        2000,
        1,
    )
    .unwrap();
    let ape = &c.per_object[&1];
    assert!(r.per_object[&1].recall > 0.2);
    assert!(
        (ape.delta + r.per_object[&1].recall).abs() < 1e-12,
        "{ape:?}"
    );
    assert!(ape.high < 0.0, "{ape:?}");
    assert!(c
        .per_object
        .iter()
        .all(|(id, d)| *id == 1 || d.delta == 0.0));
    // The detections file round-trips through the BOP reader of `dpod estimate`.
    let out = std::env::temp_dir().join(format!("dpod-lmo-dets-{}.json", std::process::id()));
    let all: Vec<_> = scenes.iter().flat_map(|(_, d)| d.iter().cloned()).collect();
    write_bop_detections(&out, &all).unwrap();
    let back = dpod::estimate::load_detections(&out).unwrap();
    let n: usize = back.values().map(Vec::len).sum();
    assert_eq!(n, all.iter().map(|i| i.detections.len()).sum::<usize>());
    let _ = std::fs::remove_file(&out);
}
