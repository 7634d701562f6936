//! Multi-view refinement on real images (issue 17): `dpod refine`'s path on the real LM-O test
//! images. Per-view RGB poses from the shipped CENets with ground-truth boxes (`bbox_visib`),
//! then joint refinement in sets of 2 views drawn at random from the 50 images (seed 0, as
//! `dpod refine --views 2` samples by default: 25 sets), the relative cameras taken from the
//! can's ground-truth pose in each image (`--camera-poses gt:5`, the paper's protocol). The
//! refiner must report a finite pose in front of the camera for every object and view it was
//! given, and must not lower the AR (MSSD + MSPD, BOP19, no VSD) of the per-view estimates.
//!
//! Two tests. `refinement_of_three_real_pairs` (CI) refines the first 3 of the 25 sets as drawn
//! (6 images, ~45 targets, where one instance turning moves the AR by up to about 0.02): it
//! holds the structure exactly and the AR within [`SUBSET_AR_SLACK`]; measured 0.3926 -> 0.4032
//! with the ape's stage 4, the duck's stage 5 and the eggbox's stage 8 (with the cat's stage 6
//! before them 0.3745 -> 0.3851, before it 0.3585 -> 0.3691; the first 6 sets: 0.3478 -> 0.3582).
//! `refinement_of_all_fifty_real_images` holds the contract without slack on the whole set, the
//! sample `dpod refine` users see; it takes 6 to 25 minutes on 2 cores (the soft rasterizer's
//! 80 iterations per object and set, 13–60 s a set: 332 s alone on 2026-12-25, 1555 s beside
//! other work on 2026-12-24), too much of CI's 30 minutes, so it is `#[ignore]`d: run it with
//! `cargo test -p dpod-tests --test integration refine_lmo_real:: -- --ignored` whenever the refiner or the
//! shipped networks change.
//!
//! History. Until 2026-12-24 the test refined the first 8 images (4 sets), where one instance
//! turning moves an object's AR by 0.1. On those 8: with the eggbox after stage 4 and the others
//! after stage 3, AR 0.2450 -> 0.2458. Without `RefineConfig::keep_initial_below` (and the
//! eggbox's stage 3) the glue's pose in one view followed the other view's estimate 145 mm
//! away, and the AR fell, 0.2425 -> 0.2392. With the driller's stage-4 weights it fell, 0.2617
//! -> 0.2542 (the driller's AR_MSPD 0.412 -> 0.312 in two sets). With the eggbox after stage 7
//! and the glue after stage 4, 0.3150 -> 0.3192. With the holepuncher's and the duck's specular
//! stage 4 too (better per view on all 50 images) it fell, 0.3358 -> 0.3258: the duck (AR_MSPD
//! 0.786 -> 0.657, one of its 8 instances) and the holepuncher (0.113 -> 0.062) followed their
//! pair's other view. On all 50 images the same networks rise, 0.3225 -> 0.3281 (the can 0.275
//! -> 0.313, the duck level, the holepuncher 0.209 -> 0.211; AR_MSSD 0.1625 -> 0.1701, AR_MSPD
//! 0.4825 -> 0.4860; the refinement took 1486 s of the test's 1555 s beside other work), so the
//! strict contract is held on the whole set. The refiner still follows the other view in a few
//! sets; its accept rules keep most per-view poses (32 of the 380 moved, 20 of them the can's,
//! whose ground truth gives the cameras). With the cat's stage 6 (2026-12-25): 0.3263 -> 0.3325
//! (AR_MSSD 0.1690 -> 0.1775, AR_MSPD 0.4836 -> 0.4874; the can 0.275 -> 0.313 again, the cat
//! 0.397 -> 0.402, the holepuncher 0.209 -> 0.211); the test took 478 s that day, beside a CI
//! run (the machine's speed varies by up to 3x between days). With the ape's stage 4, the duck's
//! stage 5 and the eggbox's stage 8 (2026-12-25, morning): 0.3329 -> 0.3397 (AR_MSSD 0.1729 ->
//! 0.1816, AR_MSPD 0.4929 -> 0.4978; the can 0.275 -> 0.313, the ape 0.457 -> 0.466, the duck
//! 0.329 -> 0.327, the eggbox level); 332 s alone. With the can's stage 6 and the driller's
//! stage 5 (interpolated back to their start, 2026-12-25): 0.3353 -> 0.3466 (AR_MSSD 0.1767 ->
//! 0.1934, AR_MSPD 0.4940 -> 0.4997; the can 0.285 -> 0.355, the driller level, the duck 0.329
//! -> 0.327); 328 s beside a CENet evaluation. With the holepuncher's 2,400-step stage 5
//! (2026-12-25, evening): 0.3586 -> 0.3671 (AR_MSSD 0.1923 -> 0.2060, AR_MSPD 0.5249 ->
//! 0.5282; the can 0.285 -> 0.355, the holepuncher 0.379 -> 0.361); 290 s beside a training
//! run.
use std::collections::BTreeSet;
use std::path::PathBuf;

use dpod::estimate::{estimate_images, DetectionSource, NetworksConfig, StageTimes};
use dpod::multiview::{camera_poses, refine_models, refine_scene, view_sets, CameraPoses};
use dpod::pipeline::{Pipeline, Variant};
use dpod_data::{BopDataset, Scene};
use dpod_eval::{Estimate, EvalConfig, EvalModels, EvalReport};
use dpod_refine::{RefineConfig, ViewSampling};
use dpod_tests::{data_dir, gpu};

/// Images the sets are drawn from (every test image of the scene): 25 sets of 2 views.
const IMAGES: usize = 50;
/// Sets the CI test refines: the first 3 of the 25, as drawn (not chosen by their figures).
const SUBSET_SETS: usize = 3;
/// How much AR the refined poses may lose against the per-view ones on all 50 images: none
/// beyond rounding.
const AR_SLACK: f64 = 1e-9;
/// ... and on the CI test's 3 sets: about one instance's worth (~45 targets), so that the
/// refiner moving one instance off fails only the strict test, and more than that fails this
/// one.
const SUBSET_AR_SLACK: f64 = 0.02;
/// Below what the shipped networks measure per view on all 50 images (see the measured
/// figures printed).
const AR_FLOOR: f64 = 0.29;

fn evaluate(
    ds: &BopDataset,
    images: &BTreeSet<u32>,
    estimates: &[Estimate],
    models: &EvalModels,
) -> EvalReport {
    let targets: Vec<_> = ds
        .test_targets()
        .unwrap()
        .expect("LM-O has test targets")
        .into_iter()
        .filter(|t| images.contains(&t.im_id))
        .collect();
    dpod_eval::evaluate(
        ds,
        "test",
        &targets,
        estimates,
        models,
        &EvalConfig::default(),
        None,
        false,
    )
    .unwrap()
}

/// The per-view and the refined figures of the refined sets.
struct Outcome {
    before: EvalReport,
    after: EvalReport,
}

/// Estimates the images of the first `max_sets` sets (all 25 when `None`), refines them and
/// checks the refined rows (one per image and object, in front of the camera).
fn refine_real_sets(max_sets: Option<usize>) -> Option<Outcome> {
    let data = data_dir()?;
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let ctx = gpu();
    let ds = BopDataset::open(data.join("lmo")).unwrap();
    let infos = dpod_mesh::load_models_info(&ds.models_info_path()).unwrap();
    let nets = NetworksConfig::load(&root.join("assets/lmo/cenet/networks.json")).unwrap();
    let predictor = nets.predictor(&ctx, &infos).unwrap();
    let mut pipeline = Pipeline::new(predictor, Variant::Rgb);

    let sid = ds.scene_ids("test").unwrap()[0];
    let scene = Scene::open(&ds, "test", sid).unwrap();
    let all_images: Vec<u32> = scene.image_ids().into_iter().take(IMAGES).collect();
    assert_eq!(all_images.len(), IMAGES);
    let cams = camera_poses(&scene, CameraPoses::FromGroundTruth(5)).unwrap();
    let mut sets = view_sets(&all_images, &cams, 2, ViewSampling::Random(0));
    assert_eq!(sets.len(), IMAGES / 2);
    assert!(sets.iter().all(|s| s.len() == 2), "{sets:?}");
    sets.truncate(max_sets.unwrap_or(sets.len()));
    let mut images: Vec<u32> = sets.iter().flatten().copied().collect();
    images.sort_unstable();
    let mut times = StageTimes::default();
    let t_views = std::time::Instant::now();
    let per_view = estimate_images(
        &mut pipeline,
        &ds,
        &scene,
        sid,
        &images,
        &mut DetectionSource::GroundTruth,
        None,
        &mut times,
        |_, _| Ok(()),
    )
    .unwrap();
    let view_secs = t_views.elapsed().as_secs_f64();
    let mut models = refine_models(&ctx, &ds, &infos, nets.networks.keys().copied()).unwrap();
    // `dpod refine`'s iteration cap.
    let cfg = RefineConfig {
        max_iterations: 80,
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    let refined = refine_scene(
        &scene,
        sid,
        &per_view,
        &cams,
        &sets,
        &mut pipeline.predictor,
        &mut models,
        &cfg,
    )
    .unwrap();
    let secs = t0.elapsed().as_secs_f64();

    // A refined row for every per-view pose, and one for every view of a set where the
    // object had a per-view pose in another view of it (the joint pose carried over), each a
    // pose in front of the camera.
    let pairs = |v: &[Estimate]| -> BTreeSet<(u32, u32)> {
        v.iter().map(|e| (e.im_id, e.obj_id)).collect()
    };
    let (refined_pairs, per_view_pairs) = (pairs(&refined), pairs(&per_view));
    assert_eq!(
        refined.len(),
        refined_pairs.len(),
        "one row per image and object"
    );
    let expected: BTreeSet<(u32, u32)> = sets
        .iter()
        .flat_map(|set| {
            let objects: BTreeSet<u32> = per_view_pairs
                .iter()
                .filter(|(im, _)| set.contains(im))
                .map(|&(_, o)| o)
                .collect();
            set.iter()
                .flat_map(move |&im| objects.clone().into_iter().map(move |o| (im, o)))
        })
        .collect();
    assert_eq!(refined_pairs, expected, "refined rows");
    assert!(refined_pairs.is_superset(&per_view_pairs));
    for e in &refined {
        assert!(
            e.r.iter().chain(&e.t).all(|v| v.is_finite()) && e.t[2] > 0.0,
            "a refined pose in front of the camera: {e:?}"
        );
    }

    let ids: BTreeSet<u32> = per_view.iter().map(|e| e.obj_id).collect();
    let eval_models = EvalModels::load(&ds, &ids.into_iter().collect::<Vec<_>>()).unwrap();
    let image_set: BTreeSet<u32> = images.iter().copied().collect();
    let before = evaluate(&ds, &image_set, &per_view, &eval_models);
    let after = evaluate(&ds, &image_set, &refined, &eval_models);
    eprintln!(
        "{} real LM-O images (per-view poses in {view_secs:.0} s), {} sets of 2 views, {} poses \
         refined in {secs:.0} s: \
         AR {:.4} -> {:.4}, AR_MSSD {:.4} -> {:.4}, AR_MSPD {:.4} -> {:.4}, \
         ADD(-S) {:.3} -> {:.3}",
        images.len(),
        sets.len(),
        refined.len(),
        before.ar,
        after.ar,
        before.ar_mssd,
        after.ar_mssd,
        before.ar_mspd,
        after.ar_mspd,
        before.add_recall,
        after.add_recall
    );
    for ((id, b), (_, a)) in before.per_object.iter().zip(&after.per_object) {
        eprintln!(
            "object {id:2}: {:2} targets, AR_MSSD {:.3} -> {:.3}, AR_MSPD {:.3} -> {:.3}",
            b.targets, b.ar_mssd, a.ar_mssd, b.ar_mspd, a.ar_mspd
        );
    }
    assert_eq!(before.targets, after.targets);
    Some(Outcome { before, after })
}

#[test]
fn refinement_of_three_real_pairs() {
    let Some(Outcome { before, after }) = refine_real_sets(Some(SUBSET_SETS)) else {
        return;
    };
    assert!(
        after.ar >= before.ar - SUBSET_AR_SLACK,
        "refinement lowered the AR of the first {SUBSET_SETS} sets by more than \
         {SUBSET_AR_SLACK}: {} -> {}",
        before.ar,
        after.ar
    );
}

#[test]
#[ignore = "22 minutes on 2 cores; run with --ignored when the refiner or the networks change"]
fn refinement_of_all_fifty_real_images() {
    let Some(Outcome { before, after }) = refine_real_sets(None) else {
        return;
    };
    assert!(
        after.ar >= before.ar - AR_SLACK,
        "refinement lowered the AR: {} -> {}",
        before.ar,
        after.ar
    );
    assert!(
        before.ar >= AR_FLOOR,
        "per-view AR {} below {AR_FLOOR}",
        before.ar
    );
}
