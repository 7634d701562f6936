//! Seeded synthetic PnP-RANSAC trials on LM-O model points (issue checks): 1 px noise,
//! 60 % outliers, 200 trials each for 1k and 20k correspondences; success = rotation
//! error < 2° and translation error < 2 % of the distance, required in ≥ 99 % of trials.
use crate::common::*;
use dpod_geometry::{
    pnp_ransac, rotation_error_deg, Camera, DVec2, DVec3, MinimalSolver, PnpRansacOptions, Pose,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub fn make_case(
    rng: &mut ChaCha8Rng,
    verts: &[DVec3],
    cam: &Camera,
    n: usize,
    outlier: f64,
    noise: f64,
) -> (Pose, Vec<DVec2>, Vec<DVec3>) {
    let gt = random_pose(rng, cam);
    let mut p2 = Vec::with_capacity(n);
    let mut p3 = Vec::with_capacity(n);
    for _ in 0..n {
        let x = verts[rng.random_range(0..verts.len())];
        let uv = cam.project(gt.transform_point(x)) + DVec2::new(gauss(rng), gauss(rng)) * noise;
        // Outlier: the pixel keeps its place but gets a wrong model coordinate.
        let x3 = if rng.random::<f64>() < outlier {
            verts[rng.random_range(0..verts.len())]
        } else {
            x
        };
        p2.push(uv);
        p3.push(x3);
    }
    (gt, p2, p3)
}

fn run_trials(n: usize, seed: u64, solver: MinimalSolver) {
    let Some(dir) = data_dir() else { return };
    let cam = Camera::lmo();
    let models: Vec<Vec<DVec3>> = LMO_OBJECTS
        .iter()
        .map(|&o| load_model(&dir, o).vertices)
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let trials = 200;
    let mut ok = 0;
    let mut iters = 0usize;
    for k in 0..trials {
        let verts = &models[k % models.len()];
        let (gt, p2, p3) = make_case(&mut rng, verts, &cam, n, 0.6, 1.0);
        let opts = PnpRansacOptions {
            seed: k as u64,
            solver,
            ..Default::default()
        };
        match pnp_ransac(&cam, &p2, &p3, &opts) {
            Ok(r) => {
                iters += r.iterations;
                let re = rotation_error_deg(&r.model.r, &gt.r);
                let te = (r.model.t - gt.t).length() / gt.t.length();
                if re < 2.0 && te < 0.02 {
                    ok += 1;
                } else {
                    eprintln!(
                        "trial {k}: re {re:.2} deg, te {:.2} %, inliers {}",
                        te * 100.0,
                        r.num_inliers
                    );
                }
            }
            Err(e) => eprintln!("trial {k}: {e}"),
        }
    }
    eprintln!(
        "PnP-RANSAC {solver:?} n={n}: {ok}/{trials} succeeded, mean iterations {}",
        iters / trials
    );
    assert!(ok * 100 >= 99 * trials, "only {ok}/{trials} succeeded");
}

#[test]
fn pnp_ransac_1k_60pct_outliers() {
    run_trials(1000, 1, MinimalSolver::default());
}

#[test]
fn pnp_ransac_20k_60pct_outliers() {
    run_trials(20_000, 2, MinimalSolver::default());
}

#[test]
fn pnp_ransac_epnp4_1k_60pct_outliers() {
    run_trials(1000, 3, MinimalSolver::Epnp(4));
}

#[test]
fn pnp_ransac_is_deterministic_and_reports_inliers() {
    let Some(dir) = data_dir() else { return };
    let cam = Camera::lmo();
    let verts = load_model(&dir, 8).vertices;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (gt, p2, p3) = make_case(&mut rng, &verts, &cam, 6000, 0.3, 0.5);
    let opts = PnpRansacOptions {
        seed: 4,
        ..Default::default()
    };
    let a = pnp_ransac(&cam, &p2, &p3, &opts).unwrap();
    let b = pnp_ransac(&cam, &p2, &p3, &opts).unwrap();
    assert_eq!(a.model, b.model);
    assert_eq!(a.inlier_mask, b.inlier_mask);
    assert_eq!(a.iterations, b.iterations);
    // Same result bit for bit with one worker thread (batches merge in order and
    // parallel sums are added in chunk order).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let c = pool.install(|| pnp_ransac(&cam, &p2, &p3, &opts)).unwrap();
    assert_eq!(a.model, c.model);
    assert_eq!(a.iterations, c.iterations);
    // A different seed samples differently but finds the same pose.
    let d = pnp_ransac(&cam, &p2, &p3, &PnpRansacOptions { seed: 5, ..opts }).unwrap();
    assert!(rotation_error_deg(&d.model.r, &a.model.r) < 0.1);
    assert_eq!(a.num_inliers, a.inlier_mask.iter().filter(|x| **x).count());
    // About 70 % inliers (plus outliers that happen to reproject within the threshold).
    assert!(
        a.num_inliers > 3900 && a.num_inliers < 5100,
        "{}",
        a.num_inliers
    );
    assert!(rotation_error_deg(&a.model.r, &gt.r) < 1.0);
}
