//! The shipped LM-O CENets (`assets/lmo/cenet`, trained on synthetic crops only) on the 50 real
//! LM-O test images of `../shared/data/lmo`, variant RGB (PnP-RANSAC), evaluated with the BOP19
//! protocol: AR_MSSD, AR_MSPD and ADD(-S) recall with ground-truth boxes (`bbox_visib`) and with
//! the built-in LM-O detector's boxes (the paper's "GT" and "YOLO" rows), and per crop the mask
//! IoU and correspondence error against the ground truth rendered through the crop
//! (`dpod::crop_quality`). The floors sit below what the shipped models measured (see
//! `assets/lmo/cenet/README.md`); VSD is left out (LM-O here has one depth frame, see
//! `dpod eval`).
use std::path::PathBuf;

use dpod::crop_quality::{crop_quality, CropQuality, GroundTruthModels};
use dpod::estimate::{estimate_scene, DetectionSource, NetworksConfig, StageTimes};
use dpod::pipeline::{Pipeline, Variant};
use dpod_data::{BopDataset, Scene};
use dpod_eval::{EvalConfig, EvalModels};
use dpod_geometry::PnpRansacOptions;
use dpod_tests::{data_dir, gpu};

/// Measured with ground-truth boxes (383 crops, 382 poses, 365 targets; the eggbox after
/// stage 8, the cat and the can after stage 6, the duck, the driller and the holepuncher after
/// stage 5, the others after stage 4, the shipped bf16 weights): AR_MSSD 0.192, AR_MSPD 0.525,
/// AR (MSSD + MSPD) 0.359, ADD(-S) 0.118; mean mask IoU 0.703 against 0.592 for the box as the
/// mask; median correspondence error 26.5 mm against 49.2 mm for the model centre as every
/// prediction (0.54 of it). After stage 3 everywhere: AR 0.233, 0.71 of the centre's error.
const GT_FLOORS: Floors = Floors {
    ar: 0.345,
    ar_mspd: 0.51,
    corr_over_centre: 0.56,
};
/// With the built-in detector's boxes (the MobileNetV2-backbone detector after its second
/// textured-clutter stage, stage 4; 282 poses, 207 crops on an instance of their object):
/// AR_MSSD 0.088, AR_MSPD 0.276, AR 0.182 (0.156 after its stage 3, 0.139 after its stage 2,
/// 0.104 after its stage 1, 0.038 with the earlier plain detector), ADD(-S) 0.068, mean mask
/// IoU 0.775 against 0.533 for the box, median correspondence error 25.2 mm against the
/// centre's 45.7 mm over those crops (0.55 of it).
const BUILTIN_FLOORS: Floors = Floors {
    ar: 0.17,
    ar_mspd: 0.26,
    corr_over_centre: 0.58,
};
/// How far CENet's real-image masks must beat the box taken as the mask (mean IoU).
const MASK_OVER_BOX: f64 = 0.05;

/// Runs the RGB pipeline on every LM-O test image with ground-truth (`builtin = false`) or
/// built-in detector boxes and evaluates the poses (no VSD).
fn estimate_and_evaluate(builtin: bool) -> Option<(dpod_eval::EvalReport, CropFigures)> {
    let data = data_dir()?;
    let lmo = data.join("lmo");
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let ctx = gpu();
    let ds = BopDataset::open(&lmo).unwrap();
    let infos = dpod_mesh::load_models_info(&ds.models_info_path()).unwrap();
    let nets = NetworksConfig::load(&root.join("assets/lmo/cenet/networks.json")).unwrap();
    assert_eq!(nets.networks.len(), 8, "a CENet per LM-O object");
    let predictor = nets.predictor(&ctx, &infos).unwrap();
    let mut pipeline = Pipeline::new(predictor, Variant::Rgb);
    pipeline.keep_correspondences = true;
    let mut truth =
        GroundTruthModels::load(&ctx, &ds, &infos.keys().copied().collect::<Vec<_>>()).unwrap();
    let mut quality: Vec<CropQuality> = Vec::new();
    let mut source = if builtin {
        DetectionSource::Builtin(Box::new(nets.builtin_detector(&ctx).unwrap()))
    } else {
        DetectionSource::GroundTruth
    };
    let mut times = StageTimes::default();
    let mut all = Vec::new();
    for sid in ds.scene_ids("test").unwrap() {
        let scene = Scene::open(&ds, "test", sid).unwrap();
        let est = estimate_scene(
            &mut pipeline,
            &ds,
            &scene,
            sid,
            &mut source,
            None,
            &mut times,
            |res, image| {
                let gts = scene
                    .gt
                    .get(&res.im_id)
                    .map(Vec::as_slice)
                    .unwrap_or_default();
                let q = crop_quality(
                    &mut truth,
                    &image.camera,
                    gts,
                    &res.crops,
                    PnpRansacOptions::default().threshold,
                )?;
                quality.extend(q.into_iter().flatten());
                Ok(())
            },
        )
        .unwrap();
        all.extend(est);
    }
    assert_eq!(times.images, 50, "the 50 LM-O test images");
    // Poor correspondences once made PnP-RANSAC return poses with the object behind the camera
    // (fitted to the few points landing just in front); the solver now rejects them.
    for e in &all {
        assert!(
            e.r.iter().chain(&e.t).all(|v| v.is_finite()) && e.t[2] > 0.0,
            "a pose in front of the camera: {e:?}"
        );
    }
    let targets = ds.test_targets().unwrap().expect("LM-O has test targets");
    let mut ids: Vec<u32> = targets.iter().map(|t| t.obj_id).collect();
    ids.sort_unstable();
    ids.dedup();
    let models = EvalModels::load(&ds, &ids).unwrap();
    let rep = dpod_eval::evaluate(
        &ds,
        "test",
        &targets,
        &all,
        &models,
        &EvalConfig::default(),
        None,
        false,
    )
    .unwrap();
    let label = if builtin { "built-in" } else { "ground-truth" };
    for (id, o) in &rep.per_object {
        eprintln!(
            "{label} boxes, object {id:2}: {:3} targets, AR_MSSD {:.3}, AR_MSPD {:.3}, \
             ADD(-S) {:.3}",
            o.targets, o.ar_mssd, o.ar_mspd, o.add_recall
        );
    }
    eprintln!(
        "{label} boxes: {} poses for {} targets, AR_MSSD {:.3}, AR_MSPD {:.3}, \
         ADD(-S) recall {:.3}, {:.0} ms per image (detector {:.0} ms)",
        all.len(),
        rep.targets,
        rep.ar_mssd,
        rep.ar_mspd,
        rep.add_recall,
        1e3 * (times.load + times.detect + times.pipeline) / times.images as f64,
        1e3 * times.detect / times.images as f64,
    );
    assert_eq!(rep.estimates_read, all.len());
    assert!(!all.is_empty(), "{label} boxes gave no pose");
    let crops = CropFigures::of(&quality);
    eprintln!(
        "{label} boxes, {} crops with ground truth: mean mask IoU {:.3} (the box as a mask \
         {:.3}), median correspondence error {:.1} mm (the model centre {:.1} mm)",
        quality.len(),
        crops.mask_iou,
        crops.box_iou,
        crops.corr_err_mm,
        crops.centre_err_mm
    );
    Some((rep, crops))
}

/// Means of the crop IoUs and medians of the per-crop correspondence errors.
struct CropFigures {
    mask_iou: f64,
    box_iou: f64,
    corr_err_mm: f64,
    centre_err_mm: f64,
}

impl CropFigures {
    fn of(q: &[CropQuality]) -> Self {
        assert!(!q.is_empty(), "no crop overlaps its ground truth");
        let mean = |f: &dyn Fn(&CropQuality) -> f64| q.iter().map(f).sum::<f64>() / q.len() as f64;
        let median = |f: &dyn Fn(&CropQuality) -> Option<f64>| {
            let mut v: Vec<f64> = q.iter().filter_map(f).collect();
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
        };
        Self {
            mask_iou: mean(&|c| c.mask_iou),
            box_iou: mean(&|c| c.box_iou),
            corr_err_mm: median(&|c| c.corr_err_mm),
            centre_err_mm: median(&|c| c.centre_err_mm),
        }
    }
}

/// What one kind of boxes must reach.
struct Floors {
    /// AR (MSSD + MSPD): the mean of the two.
    ar: f64,
    ar_mspd: f64,
    /// The largest allowed ratio of CENet's median correspondence error to the model centre's:
    /// the coordinates must carry more than the object's extent.
    corr_over_centre: f64,
}

/// The floors of one kind of boxes.
fn check((rep, crops): (dpod_eval::EvalReport, CropFigures), floors: &Floors) {
    assert!(
        crops.corr_err_mm <= floors.corr_over_centre * crops.centre_err_mm,
        "median correspondence error {} mm, not below {} × the model centre's {} mm",
        crops.corr_err_mm,
        floors.corr_over_centre,
        crops.centre_err_mm
    );
    // Without VSD the report's AR is (AR_MSSD + AR_MSPD) / 2.
    let ar = format!("AR ({})", rep.ar_label);
    for (name, value, floor) in [
        (ar.as_str(), rep.ar, floors.ar),
        ("AR_MSPD", rep.ar_mspd, floors.ar_mspd),
    ] {
        assert!(value >= floor, "{name} {value} below {floor}");
    }
    assert!(
        crops.mask_iou >= crops.box_iou + MASK_OVER_BOX,
        "mean mask IoU {} against {} for the box",
        crops.mask_iou,
        crops.box_iou
    );
}

#[test]
fn ground_truth_boxes() {
    if let Some(r) = estimate_and_evaluate(false) {
        check(r, &GT_FLOORS);
    }
}

#[test]
fn builtin_detector_boxes() {
    if let Some(r) = estimate_and_evaluate(true) {
        check(r, &BUILTIN_FLOORS);
    }
}
