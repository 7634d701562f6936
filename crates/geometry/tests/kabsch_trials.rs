//! Seeded synthetic Kabsch-RANSAC trials (issue checks): 2 mm noise, 60 % outliers,
//! 200 trials for 1k and 20k correspondences; ≥ 99 % within 2° and 2 % of the distance.
use crate::common::*;
use dpod_geometry::{kabsch_ransac, rotation_error_deg, Camera, DVec3, KabschRansacOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn run_trials(n: usize, seed: u64) {
    let Some(dir) = data_dir() else { return };
    let cam = Camera::lmo();
    let models: Vec<Vec<DVec3>> = LMO_OBJECTS
        .iter()
        .map(|&o| load_model(&dir, o).vertices)
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let trials = 200;
    let mut ok = 0;
    for k in 0..trials {
        let verts = &models[k % models.len()];
        let gt = random_pose(&mut rng, &cam);
        let mut pm = Vec::with_capacity(n);
        let mut pc = Vec::with_capacity(n);
        for _ in 0..n {
            let x = verts[rng.random_range(0..verts.len())];
            let noise = DVec3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 2.0;
            let xm = if rng.random::<f64>() < 0.6 {
                verts[rng.random_range(0..verts.len())]
            } else {
                x
            };
            pm.push(xm);
            pc.push(gt.transform_point(x) + noise);
        }
        let opts = KabschRansacOptions {
            threshold: 7.5,
            seed: k as u64,
            ..Default::default()
        };
        match kabsch_ransac(&pm, &pc, &opts) {
            Ok(r) => {
                let re = rotation_error_deg(&r.model.r, &gt.r);
                let te = (r.model.t - gt.t).length() / gt.t.length();
                if re < 2.0 && te < 0.02 {
                    ok += 1;
                } else {
                    eprintln!("trial {k}: re {re:.2} deg, te {:.2} %", te * 100.0);
                }
            }
            Err(e) => eprintln!("trial {k}: {e}"),
        }
    }
    eprintln!("Kabsch-RANSAC n={n}: {ok}/{trials} succeeded");
    assert!(ok * 100 >= 99 * trials, "only {ok}/{trials} succeeded");
}

#[test]
fn kabsch_ransac_1k_60pct_outliers() {
    run_trials(1000, 11);
}

#[test]
fn kabsch_ransac_20k_60pct_outliers() {
    run_trials(20_000, 12);
}
