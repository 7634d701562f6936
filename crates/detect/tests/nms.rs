//! The GPU NMS kernel against the f64 reference on fresh random clustered boxes (sizes that are
//! not multiples of the word or workgroup size, several classes, score ties), and its edge cases.
use std::sync::Arc;

use dpod_detect::{iou, nms_mask_reference, nms_reference, DetectError, Detection, NmsKernel};
use dpod_gpu::GpuContext;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ctx() -> Arc<GpuContext> {
    dpod_gpu::testing::test_context()
}

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(dpod_gpu::testing::test_seed())
}

fn kernel() -> NmsKernel {
    let mut k = NmsKernel::new(ctx());
    k.set_poison(true);
    k
}

/// The kernel's IoU is f32: keep every pair's f64 IoU this far from the threshold.
const MARGIN: f64 = 1e-4;

/// `n` boxes in clusters of about six around random centres in a 640 x 480 image, jittered by
/// 2-35 % of the cluster's size, mostly of the cluster's class. Boxes whose IoU with an earlier
/// box lies within `MARGIN` of `threshold` are drawn again. With `ties`, scores are multiples
/// of 1/8.
fn clustered(
    r: &mut ChaCha8Rng,
    n: usize,
    classes: usize,
    threshold: f64,
    ties: bool,
) -> Vec<Detection> {
    let clusters: Vec<([f32; 2], [f32; 2], usize)> = (0..(n / 6).max(1))
        .map(|_| {
            (
                [r.random_range(0.0..640.0), r.random_range(0.0..480.0)],
                [r.random_range(8.0..200.0), r.random_range(8.0..200.0)],
                r.random_range(0..classes),
            )
        })
        .collect();
    let mut dets: Vec<Detection> = Vec::with_capacity(n);
    while dets.len() < n {
        let (c, s, cls) = clusters[r.random_range(0..clusters.len())];
        let j: f32 = r.random_range(0.02..0.35);
        let cx = c[0] + s[0] * r.random_range(-j..j);
        let cy = c[1] + s[1] * r.random_range(-j..j);
        let w = s[0] * r.random_range(1.0 - j..1.0 + j);
        let h = s[1] * r.random_range(1.0 - j..1.0 + j);
        let bbox = [cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h];
        if dets
            .iter()
            .any(|d| (iou(&d.bbox, &bbox) - threshold).abs() < MARGIN)
        {
            continue;
        }
        let class = if r.random_bool(0.8) {
            cls
        } else {
            r.random_range(0..classes)
        };
        let score = if ties {
            r.random_range(0..8) as f32 / 8.0
        } else {
            r.random::<f32>()
        };
        dets.push(Detection { class, score, bbox });
    }
    dets
}

#[test]
fn gpu_nms_matches_the_reference_on_clustered_boxes() {
    let mut r = rng();
    let k = kernel();
    let mut suppressed_total = 0;
    for threshold in [0.5f32, 0.3] {
        let t = threshold as f64;
        for n in [1usize, 33, 77, 301, 1025] {
            for ties in [false, true] {
                let dets = clustered(&mut r, n, 3, t, ties);
                let what = format!("n {n}, threshold {threshold}, ties {ties}");
                let want = nms_reference(&dets, t);
                let got = k.run(&dets, threshold).unwrap();
                assert_eq!(got, want, "{what}: kept");
                let mask = k.suppression_mask(&dets, threshold).unwrap();
                assert_eq!(mask, nms_mask_reference(&dets, t), "{what}: mask");
                assert!(!got.is_empty(), "{what}: nothing kept");
                if n >= 33 {
                    assert!(got.len() < n, "{what}: nothing suppressed");
                    assert!(got.len() > n / 20, "{what}: only {} kept", got.len());
                }
                // Descending scores, each index once.
                assert!(got.windows(2).all(|w| dets[w[0]].score >= dets[w[1]].score));
                let mut sorted = got.clone();
                sorted.sort_unstable();
                sorted.dedup();
                assert_eq!(sorted.len(), got.len(), "{what}: repeated index");
                suppressed_total += n - got.len();
            }
        }
    }
    assert!(suppressed_total > 0);
}

#[test]
fn single_class_and_many_classes() {
    let mut r = rng();
    let k = kernel();
    for classes in [1usize, 40] {
        let dets = clustered(&mut r, 150, classes, 0.5, false);
        assert_eq!(
            k.run(&dets, 0.5).unwrap(),
            nms_reference(&dets, 0.5),
            "{classes} classes"
        );
    }
}

#[test]
fn empty_input_gives_nothing() {
    let k = kernel();
    assert!(k.run(&[], 0.5).unwrap().is_empty());
    assert!(k.suppression_mask(&[], 0.5).unwrap().is_empty());
    assert!(nms_reference(&[], 0.5).is_empty());
}

#[test]
fn identical_boxes_keep_one_per_class() {
    let mut r = rng();
    let k = kernel();
    let bbox = [10.0, 20.0, 50.0, 90.0];
    // Equal scores: the lowest index of each class.
    let dets: Vec<Detection> = (0..77)
        .map(|i| Detection {
            class: i % 3,
            score: 0.5,
            bbox,
        })
        .collect();
    for threshold in [0.3f32, 0.5, 0.99] {
        assert_eq!(k.run(&dets, threshold).unwrap(), vec![0, 1, 2]);
        assert_eq!(nms_reference(&dets, threshold as f64), vec![0, 1, 2]);
    }
    // Random scores: the best of each class, by descending score.
    let dets: Vec<Detection> = (0..77)
        .map(|i| Detection {
            class: i % 3,
            score: r.random(),
            bbox,
        })
        .collect();
    let mut best: Vec<usize> = (0..3)
        .map(|c| {
            (c..77)
                .step_by(3)
                .max_by(|&a, &b| dets[a].score.total_cmp(&dets[b].score))
                .unwrap()
        })
        .collect();
    best.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score));
    assert_eq!(k.run(&dets, 0.5).unwrap(), best);
    assert_eq!(nms_reference(&dets, 0.5), best);
}

#[test]
fn non_finite_input_is_rejected_with_its_index() {
    let k = kernel();
    let good = Detection {
        class: 0,
        score: 0.5,
        bbox: [0.0, 0.0, 1.0, 1.0],
    };
    let mut dets = vec![good; 40];
    dets[37].bbox[2] = f32::NAN;
    match k.run(&dets, 0.5) {
        Err(DetectError::Input(m)) => assert!(m.contains("detection 37"), "{m}"),
        other => panic!("expected an input error, got {other:?}"),
    }
    let mut dets = vec![good; 5];
    dets[3].bbox[0] = f32::NEG_INFINITY;
    match k.run(&dets, 0.5) {
        Err(DetectError::Input(m)) => assert!(m.contains("detection 3"), "{m}"),
        other => panic!("expected an input error, got {other:?}"),
    }
    let mut dets = vec![good; 5];
    dets[4].score = f32::NAN;
    match k.run(&dets, 0.5) {
        Err(DetectError::Input(m)) => assert!(m.contains("detection 4"), "{m}"),
        other => panic!("expected an input error, got {other:?}"),
    }
    assert!(matches!(
        k.run(&[good], f32::NAN),
        Err(DetectError::Input(_))
    ));
}
