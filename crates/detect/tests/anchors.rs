//! k-means anchor fitting: recovery of known size clusters, determinism, input errors.
use dpod_detect::{fit_anchors, DetectError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn seed() -> u64 {
    // Fresh inputs every run; the seed is printed so a failure can be reproduced.
    let seed: u64 = std::env::var("DPOD_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| rand::rng().random());
    eprintln!("DPOD_TEST_SEED={seed}");
    seed
}

const CENTRES: [[f32; 2]; 3] = [[12.0, 16.0], [60.0, 40.0], [150.0, 220.0]];

/// `per` sizes around each centre, each dimension scaled by a factor in [0.9, 1.1], shuffled.
fn sizes(r: &mut ChaCha8Rng, per: usize) -> Vec<[f32; 2]> {
    let mut wh: Vec<[f32; 2]> = (0..per * CENTRES.len())
        .map(|i| {
            let c = CENTRES[i % CENTRES.len()];
            [
                c[0] * r.random_range(0.9..1.1),
                c[1] * r.random_range(0.9..1.1),
            ]
        })
        .collect();
    for i in (1..wh.len()).rev() {
        wh.swap(i, r.random_range(0..=i));
    }
    wh
}

#[test]
fn recovers_three_separated_clusters() {
    let s = seed();
    let mut r = ChaCha8Rng::seed_from_u64(s);
    for per in [5usize, 200] {
        let wh = sizes(&mut r, per);
        let anchors = fit_anchors(&wh, 3, r.random()).unwrap();
        assert_eq!(anchors.len(), 3);
        for (a, c) in anchors.iter().zip(&CENTRES) {
            for d in 0..2 {
                assert!(
                    (a[d] - c[d]).abs() <= 0.1 * c[d],
                    "{per} per cluster: anchors {anchors:?} vs centres {CENTRES:?}"
                );
            }
        }
    }
}

#[test]
fn same_seed_same_anchors() {
    let s = seed();
    let mut r = ChaCha8Rng::seed_from_u64(s);
    // Overlapping, unstructured sizes, where the seeding matters.
    let wh: Vec<[f32; 2]> = (0..500)
        .map(|_| [r.random_range(2.0..300.0), r.random_range(2.0..300.0)])
        .collect();
    for k in [1usize, 5, 9] {
        let a = fit_anchors(&wh, k, s).unwrap();
        assert_eq!(a, fit_anchors(&wh, k, s).unwrap(), "k {k}");
        assert_eq!(a.len(), k);
        assert!(a.windows(2).all(|w| w[0][0] * w[0][1] <= w[1][0] * w[1][1]));
        assert!(a.iter().flatten().all(|v| v.is_finite() && *v > 0.0));
    }
}

#[test]
fn bad_input_is_rejected() {
    let ok = vec![[1.0f32, 2.0], [3.0, 4.0], [5.0, 6.0]];
    assert!(matches!(
        fit_anchors(&ok, 0, 1),
        Err(DetectError::Config(_))
    ));
    // Four boxes but two distinct sizes.
    let dup = vec![[1.0f32, 2.0], [3.0, 4.0], [1.0, 2.0], [3.0, 4.0]];
    assert!(fit_anchors(&dup, 2, 1).is_ok());
    assert!(matches!(
        fit_anchors(&dup, 3, 1),
        Err(DetectError::Input(_))
    ));
    assert!(matches!(fit_anchors(&[], 1, 1), Err(DetectError::Input(_))));
    for bad in [
        [f32::NAN, 1.0],
        [1.0, f32::INFINITY],
        [0.0, 1.0],
        [1.0, -2.0],
    ] {
        let mut wh = ok.clone();
        wh.push(bad);
        match fit_anchors(&wh, 2, 1) {
            Err(DetectError::Input(m)) => assert!(m.contains("box size 3"), "{m}"),
            other => panic!("{bad:?}: expected an input error, got {other:?}"),
        }
    }
}
