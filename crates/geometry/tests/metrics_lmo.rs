//! Metrics and symmetry handling on LM-O models (issue checks).
use crate::common::*;
use dpod_geometry::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn ground_truth_as_estimate_gives_zero_error() {
    let Some(dir) = data_dir() else { return };
    let info = models_info(&dir);
    let cam = Camera::lmo();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for &obj in &LMO_OBJECTS {
        let pts = load_model(&dir, obj).vertices;
        let set = PointSet::new(pts.clone()).unwrap();
        let syms = symmetries(&info, obj).bop_transformations();
        let gt = random_pose(&mut rng, &cam);
        assert!(rotation_error_deg(&gt.r, &gt.r) < 1e-5);
        assert_eq!(translation_error(gt.t, gt.t), 0.0);
        assert!(add(&gt, &gt, &pts).unwrap() < 1e-9);
        assert!(adds(&gt, &gt, &set).unwrap() < 1e-9);
        assert!(mssd(&gt, &gt, &pts, &syms).unwrap() < 1e-9);
        assert!(mspd(&gt, &gt, &pts, &syms, &cam).unwrap() < 1e-9);
        // A perturbed estimate gives positive errors, and ADD-S ≤ ADD.
        let est = perturb(&mut rng, &gt, 3.0, 5.0);
        let (a, s) = (
            add(&est, &gt, &pts).unwrap(),
            adds(&est, &gt, &set).unwrap(),
        );
        assert!(
            a > 1.0 && s > 0.1 && s <= a + 1e-9,
            "obj {obj}: ADD {a}, ADD-S {s}"
        );
        assert!(mssd(&est, &gt, &pts, &syms).unwrap() >= s);
    }
}

#[test]
fn listed_discrete_symmetry_gives_zero_mssd_on_objects_10_and_11() {
    let Some(dir) = data_dir() else { return };
    let info = models_info(&dir);
    let cam = Camera::lmo();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for obj in [10u32, 11] {
        let pts = load_model(&dir, obj).vertices;
        let sym = symmetries(&info, obj);
        assert_eq!(
            sym.discrete.len(),
            1,
            "obj {obj} has one listed discrete symmetry"
        );
        let syms = sym.bop_transformations();
        let set = PointSet::new(pts.clone()).unwrap();
        let none = Symmetries::none().bop_transformations();
        for _ in 0..5 {
            let gt = random_pose(&mut rng, &cam);
            let est = syms[1].apply_to_pose(&gt);
            // Far apart as a pose, identical up to symmetry.
            assert!(rotation_error_deg(&est.r, &gt.r) > 170.0);
            let d = diameter(&info, obj);
            assert!(add(&est, &gt, &pts).unwrap() > 0.1 * d);
            assert!(mssd(&est, &gt, &pts, &none).unwrap() > 0.3 * d);
            assert!(mssd(&est, &gt, &pts, &syms).unwrap() < 1e-6);
            assert!(mspd(&est, &gt, &pts, &syms, &cam).unwrap() < 1e-6);
            // The model really is symmetric: ADD-S of the flipped pose is small
            // (a few mm: the symmetry is approximate and the mesh is not resampled alike).
            assert!(adds(&est, &gt, &set).unwrap() < 0.03 * d);
        }
    }
}

#[test]
fn symmetric_equivalents_share_the_canonical_pose_on_objects_10_and_11() {
    let Some(dir) = data_dir() else { return };
    let info = models_info(&dir);
    let cam = Camera::lmo();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for obj in [10u32, 11] {
        let sym = symmetries(&info, obj);
        let s = sym.bop_transformations()[1];
        let snapped = sym.snapped_discrete()[0];
        // The snapped symmetry is an exact half-turn close to BOP's.
        assert!((snapped.r * snapped.r - DMat3::IDENTITY)
            .abs()
            .to_cols_array()
            .iter()
            .all(|v| *v < 1e-12));
        assert!(rotation_error_deg(&snapped.r, &s.r) < 2.0);
        let mut flips = 0;
        for _ in 0..50 {
            let p = random_pose(&mut rng, &cam);
            let c1 = sym.canonical_pose(&p);
            let c2 = sym.canonical_pose(&snapped.apply_to_pose(&p));
            assert!(rotation_error_deg(&c1.r, &c2.r) < 1e-4, "obj {obj}");
            assert!((c1.t - c2.t).length() < 1e-6);
            // (With BOP's unsnapped values, 0.2° / 1.5° from a half-turn, the equality would
            // only hold up to that rounding, and not at all near the decision boundary.)
            if rotation_error_deg(&c1.r, &p.r) > 90.0 {
                flips += 1;
            }
        }
        assert!(
            flips > 5 && flips < 45,
            "obj {obj}: both halves should occur ({flips} flips)"
        );
    }
}

#[test]
fn correspondence_error_on_symmetric_object() {
    let Some(dir) = data_dir() else { return };
    let info = models_info(&dir);
    let pts = load_model(&dir, 11).vertices;
    let syms = symmetries(&info, 11).bop_transformations();
    // Predicted coordinates come from the flipped (equivalent) pose: true coords S⁻¹(q).
    let inv = syms[1].as_pose().inverse();
    let pred: Vec<DVec3> = pts
        .iter()
        .map(|q| inv.transform_point(*q) + DVec3::new(0.5, 0.0, 0.0))
        .collect();
    let e_sym = correspondence_error(&pred, &pts, &syms).unwrap();
    let e_none = correspondence_error(&pred, &pts, &[]).unwrap();
    assert!((e_sym - 0.5).abs() < 1e-6, "{e_sym}");
    assert!(e_none > 10.0);
}
