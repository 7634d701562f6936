//! Targets and decoding are inverse: logits made from the targets of random boxes (offsets
//! through the inverse sigmoid, sizes as they are, objectness and class saturated) decode, after
//! NMS, to exactly those boxes; the letterbox maps boxes back to image pixels.
use dpod_detect::{
    build_targets, decode, nms_reference, DetectorConfig, GtBox, ImageTargets, Letterbox,
    ANCHORS_PER_SCALE,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(dpod_gpu::testing::test_seed())
}

fn config() -> DetectorConfig {
    DetectorConfig {
        input_width: 160,
        input_height: 96,
        backbone: Default::default(),
        widths: [8, 8, 8, 8, 8],
        objects: vec![3, 7, 9],
        anchors: vec![
            [10.0, 12.0],
            [20.0, 16.0],
            [24.0, 30.0],
            [40.0, 36.0],
            [60.0, 50.0],
            [80.0, 90.0],
        ],
    }
}

fn logit(p: f64) -> f32 {
    (p / (1.0 - p)).ln() as f32
}

#[test]
fn decoding_the_targets_gives_back_the_boxes() {
    let cfg = config();
    let mut r = rng();
    let n = 3;
    let mut images = Vec::new();
    for _ in 0..n {
        // Up to three boxes of distinct classes, far apart (one per class, no NMS overlap).
        let mut boxes: Vec<GtBox> = Vec::new();
        for class in 0..3 {
            let w = r.random_range(8.0..90.0f32);
            let h = r.random_range(8.0..90.0f32);
            let cx = r.random_range(0.0..cfg.input_width as f32);
            let cy = r.random_range(0.0..cfg.input_height as f32);
            let b = [
                (cx - w / 2.0).max(0.0),
                (cy - h / 2.0).max(0.0),
                (cx + w / 2.0).min(cfg.input_width as f32),
                (cy + h / 2.0).min(cfg.input_height as f32),
            ];
            if b[2] - b[0] > 4.0 && b[3] - b[1] > 4.0 {
                boxes.push(GtBox { class, bbox: b });
            }
        }
        images.push(ImageTargets {
            boxes,
            ignore: vec![],
        });
    }
    let targets = build_targets(&cfg, &images);
    let per = cfg.per_anchor();
    let heads: [Vec<f32>; 2] = [0, 1].map(|s| {
        let t = &targets[s];
        let slots = t.len() / 8;
        let (gh, gw) = cfg.grid(s);
        assert_eq!(slots, n * gh * gw * ANCHORS_PER_SCALE);
        let mut out = vec![0.0f32; slots * per];
        for k in 0..slots {
            let tt = &t[8 * k..8 * k + 8];
            let z = &mut out[k * per..(k + 1) * per];
            if tt[5] == 1.0 {
                z[0] = logit((tt[0] as f64).clamp(1e-6, 1.0 - 1e-6));
                z[1] = logit((tt[1] as f64).clamp(1e-6, 1.0 - 1e-6));
                z[2] = tt[2];
                z[3] = tt[3];
                z[4] = 20.0;
                for c in 0..cfg.classes() {
                    z[5 + c] = if c as f32 == tt[7] { 20.0 } else { -20.0 };
                }
            } else {
                z[4] = -20.0;
                for c in 0..cfg.classes() {
                    z[5 + c] = -20.0;
                }
            }
        }
        out
    });
    for (i, im) in images.iter().enumerate() {
        let cand = decode(&cfg, &heads, n, i, &[0.5; 3]);
        let kept = nms_reference(&cand, 0.45);
        let mut got: Vec<_> = kept.iter().map(|&k| cand[k]).collect();
        got.sort_by_key(|d| d.class);
        // Boxes that collide in one slot: the later one wins (see build_targets).
        assert!(got.len() <= im.boxes.len());
        for g in &got {
            let want = im
                .boxes
                .iter()
                .rfind(|b| b.class == g.class)
                .expect("a decoded class was labelled");
            for d in 0..4 {
                assert!(
                    (g.bbox[d] - want.bbox[d]).abs() < 1e-2,
                    "image {i} class {}: decoded {:?}, labelled {:?}",
                    g.class,
                    g.bbox,
                    want.bbox
                );
            }
        }
        // Every positive slot of the image decodes to one box (distinct classes never overlap
        // in NMS since NMS is per class).
        let positives: usize = (0..2)
            .map(|s| {
                let (gh, gw) = cfg.grid(s);
                let per_image = gh * gw * ANCHORS_PER_SCALE;
                (i * per_image..(i + 1) * per_image)
                    .filter(|&k| targets[s][8 * k + 5] == 1.0)
                    .count()
            })
            .sum();
        let classes: std::collections::BTreeSet<usize> = im.boxes.iter().map(|b| b.class).collect();
        assert!(
            positives >= classes.len().min(1),
            "image {i}: some positive"
        );
        assert!(
            got.len() <= positives && got.len() == classes.len().min(positives),
            "image {i}: {} decoded boxes, {positives} positives, {} classes",
            got.len(),
            classes.len()
        );
    }
    // Negatives everywhere else: nothing decodes from an all-negative head.
    let quiet: [Vec<f32>; 2] = [0, 1].map(|s| vec![-20.0; targets[s].len() / 8 * per]);
    assert!(decode(&cfg, &quiet, n, 0, &[0.01; 3]).is_empty());
}

#[test]
fn targets_mark_positives_negatives_and_ignored_slots() {
    let cfg = config();
    let b = GtBox {
        class: 2,
        bbox: [50.0, 20.0, 70.0, 36.0],
    };
    let t = build_targets(
        &cfg,
        &[ImageTargets {
            boxes: vec![b],
            ignore: vec![[100.0, 60.0, 140.0, 90.0]],
        }],
    );
    let t = &t;
    let slots: usize = t.iter().map(|v| v.len() / 8).sum();
    let positives: Vec<(usize, usize)> = (0..2)
        .flat_map(|s| {
            (0..t[s].len() / 8)
                .filter(move |&k| t[s][8 * k + 5] == 1.0)
                .map(move |k| (s, k))
        })
        .collect();
    assert_eq!(positives.len(), 1, "one positive per box");
    let (s, k) = positives[0];
    let tt = &t[s][8 * k..8 * k + 8];
    // 20 × 16 fits anchor 1 ([20, 16]) exactly: head 0, anchor 1, cell (3, 1) at stride 16.
    assert_eq!(s, 0);
    let (_, gw) = cfg.grid(0);
    assert_eq!(k, (gw + 3) * ANCHORS_PER_SCALE + 1);
    assert!(
        (tt[0] - 0.75).abs() < 1e-6 && (tt[1] - 0.75).abs() < 1e-6,
        "{tt:?}"
    );
    assert!(tt[2].abs() < 1e-6 && tt[3].abs() < 1e-6, "{tt:?}");
    assert_eq!(tt[7], 2.0);
    let ignored = (0..2)
        .map(|s| {
            (0..t[s].len() / 8)
                .filter(|&k| t[s][8 * k + 6] == 0.0)
                .count()
        })
        .sum::<usize>();
    // The ignore box's centre cell in both heads (3 anchors each); anchors of IoU > 0.5 with
    // the labelled box other than its own.
    assert!(ignored >= 2 * ANCHORS_PER_SCALE, "{ignored} ignored slots");
    let negatives = (0..2)
        .map(|s| {
            (0..t[s].len() / 8)
                .filter(|&k| t[s][8 * k + 5] == 0.0 && t[s][8 * k + 6] == 1.0)
                .count()
        })
        .sum::<usize>();
    assert_eq!(negatives + ignored + 1, slots);
}

#[test]
fn letterbox_maps_input_boxes_back_to_the_image() {
    let cfg = config();
    // 640 × 480 into 160 × 96: scale 0.2, 16 px margins left and right.
    let lb = Letterbox::new(&cfg, 640, 480);
    assert!((lb.scale - 0.2).abs() < 1e-12);
    assert!((lb.pad[0] - 16.0).abs() < 1e-9 && lb.pad[1].abs() < 1e-9);
    let b = lb.to_image([16.0, 0.0, 36.0, 10.0]);
    assert_eq!(b, [0.0, 0.0, 100.0, 50.0]);
    // The margin is the normalised 0 and the image keeps its content.
    let rgb: Vec<u8> = (0..640 * 480).flat_map(|_| [255u8, 0, 0]).collect();
    let (x, _) = dpod_detect::letterbox_input(&cfg, &rgb, 640, 480);
    let (w, h) = (cfg.input_width, cfg.input_height);
    assert_eq!(x[5], 0.0, "margin pixel");
    let red = (1.0 - dpod_detect::MEAN[0]) / dpod_detect::STD[0];
    assert!((x[40 * w + 80] - red).abs() < 1e-5);
    assert!((x[w * h + 40 * w + 80] + dpod_detect::MEAN[1] / dpod_detect::STD[1]).abs() < 1e-5);
}
