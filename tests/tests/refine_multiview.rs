//! The multi-view refiner on synthetic multi-view scenes of LM-O models (the decimated
//! `models_eval` meshes), with the hard rasterizer's canonical NOCS and masks as the "CENet
//! predictions": from per-view initial errors of 10° and 20 mm the refined pose must reach
//! < 1° and < 2 mm in ≥ 95 % of seeded trials (2 and 4 views); with corrupted predictions
//! (30 % of the foreground replaced by wrong coordinates, noise on the rest, masks
//! eroded/dilated) refinement must lower ADD in ≥ 95 % of trials, symmetric objects included.
//! CI runs a few trials per case (each costs tens of seconds on lavapipe);
//! `DPOD_REFINE_TRIALS=20` runs the full measurement.
use dpod::render::{MeshStore, Renderer};
use dpod_refine::RefineConfig;
use dpod_tests::multiview_scene::{add_error, errors, load, scene};
use dpod_tests::{data_dir, gpu};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Trials per case (`DPOD_REFINE_TRIALS` overrides, e.g. for a longer local run).
fn trials(default: usize) -> usize {
    std::env::var("DPOD_REFINE_TRIALS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

#[test]
fn perfect_predictions_refine_to_a_degree_and_two_millimetres() {
    let Some(data) = data_dir() else { return };
    let o = load(&data, "models_eval", 1);
    let ctx = gpu();
    let mut renderer = Renderer::new(ctx.clone());
    let store = MeshStore::new(&ctx, &[&o.mesh]).unwrap();
    let mut refiner = o.refiner(&ctx);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (views, default_trials) in [(2, 3), (4, 1)] {
        let trials = trials(default_trials);
        let mut good = 0;
        for trial in 0..trials {
            let s = scene(&mut renderer, &store, &o, views, &mut rng, false);
            let r = refiner.refine(&s.views, &RefineConfig::default()).unwrap();
            let (re, te) = errors(&o, &r.poses[0], &s.gt[0]);
            let (re0, te0) = errors(&o, s.views[0].initial.as_ref().unwrap(), &s.gt[0]);
            eprintln!(
                "{views} views, trial {trial}: {re0:.2}° {te0:.1} mm -> {re:.2}° {te:.2} mm \
                 ({} iterations, reference {})",
                r.iterations, r.reference
            );
            good += (re < 1.0 && te < 2.0) as usize;
        }
        assert!(
            good * 100 >= 95 * trials,
            "{views} views: {good}/{trials} trials reached < 1° and < 2 mm"
        );
    }
}

#[test]
fn corrupted_predictions_still_lower_add_symmetric_objects_included() {
    let Some(data) = data_dir() else { return };
    let ctx = gpu();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for id in [1u32, 10, 11] {
        let o = load(&data, "models_eval", id);
        let mut renderer = Renderer::new(ctx.clone());
        let store = MeshStore::new(&ctx, &[&o.mesh]).unwrap();
        let mut refiner = o.refiner(&ctx);
        let trials = trials(1);
        let mut better = 0;
        for trial in 0..trials {
            let s = scene(&mut renderer, &store, &o, 2, &mut rng, true);
            let r = refiner.refine(&s.views, &RefineConfig::default()).unwrap();
            let before = add_error(
                &o,
                s.views[r.reference].initial.as_ref().unwrap(),
                &s.gt[r.reference],
            );
            let after = add_error(&o, &r.poses[r.reference], &s.gt[r.reference]);
            eprintln!("object {id} trial {trial}: ADD {before:.1} -> {after:.1} mm");
            better += (after < before) as usize;
        }
        assert!(
            better * 100 >= 95 * trials,
            "object {id}: refinement lowered ADD in only {better}/{trials} trials"
        );
    }
}

/// `RefineConfig::min_own_estimates`: in a 2-view set where only view 0 has an estimate,
/// that estimate is reported unchanged while view 1 receives the refined pose (perfect
/// predictions: close to the truth); with the rule off, view 0's estimate is refined too, by
/// the same optimisation.
#[test]
fn one_estimate_in_a_pair_is_kept_and_the_other_view_is_refined() {
    let Some(data) = data_dir() else { return };
    let o = load(&data, "models_eval", 1);
    let ctx = gpu();
    let mut renderer = Renderer::new(ctx.clone());
    let store = MeshStore::new(&ctx, &[&o.mesh]).unwrap();
    let mut refiner = o.refiner(&ctx);
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let mut s = scene(&mut renderer, &store, &o, 2, &mut rng, false);
    s.views[1].initial = None;
    let initial = s.views[0].initial.unwrap();
    let kept = refiner.refine(&s.views, &RefineConfig::default()).unwrap();
    let off = RefineConfig {
        min_own_estimates: 1,
        ..Default::default()
    };
    let refined = refiner.refine(&s.views, &off).unwrap();
    assert!(kept.accepted && refined.accepted);
    assert_eq!(kept.poses[0], initial, "view 0's own estimate must be kept");
    assert_eq!(
        kept.poses[1], refined.poses[1],
        "view 1 gets the same refined pose with the rule on and off"
    );
    let (re1, te1) = errors(&o, &kept.poses[1], &s.gt[1]);
    let (re0, te0) = errors(&o, &initial, &s.gt[0]);
    let (rr0, tr0) = errors(&o, &refined.poses[0], &s.gt[0]);
    eprintln!(
        "view 0: {re0:.2}° {te0:.1} mm kept, {rr0:.2}° {tr0:.2} mm with the rule off; \
         view 1: {re1:.2}° {te1:.2} mm"
    );
    assert!(re1 < 1.0 && te1 < 2.0, "view 1: {re1:.2}° {te1:.2} mm");
    assert!(rr0 < re0 && tr0 < te0, "the rule off refines view 0");
}
