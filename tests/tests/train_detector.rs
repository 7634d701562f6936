//! `dpod train --task detect` end to end on lavapipe with a tiny detector on the bundled demo
//! object: the loss falls, and on a fixed synthetic validation set the detector finds the
//! object (recall at IoU 0.5 above a stated floor); a run killed after a checkpoint and
//! resumed ends with the same weights, bit for bit, as an unbroken run, and with the same
//! mean of its tail's weights (`average`), which is their mean; the interpolation back to
//! `init_weights` (`interpolate_start`) is, tensor by tensor, WiSE-FT's mix; a run on the
//! ImageNet-pretrained MobileNetV2 backbone starts from those weights and keeps its frozen
//! blocks as they were.
use std::path::{Path, PathBuf};

use dpod_detect::Backbone;
use dpod_tests::{data_dir, gpu};
use dpod_train::{
    train_detector, DetectNetwork, DetectTrainConfig, DetectorCheckpoint, SceneConfig,
    TrainOptions, WeightAverage,
};

/// Recall at IoU 0.5 the tiny run must reach on its synthetic validation set.
const RECALL_FLOOR: f64 = 0.5;
/// The mean loss of the last steps must be below the first steps' divided by this.
const LOSS_FACTOR: f64 = 2.0;

fn tiny(steps: u64) -> DetectTrainConfig {
    DetectTrainConfig {
        models: PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../assets/demo/models"
        )),
        objects: vec![1],
        network: DetectNetwork {
            input_width: 128,
            input_height: 96,
            backbone: Backbone::Plain,
            widths: [8, 16, 32, 32, 64],
        },
        backgrounds: None,
        batch_size: 8,
        steps,
        seed: 5,
        lr: 3e-3,
        lr_milestones: vec![],
        lr_gamma: 0.1,
        weight_decay: 0.0,
        validation_every: steps,
        validation_samples: 32,
        checkpoint_every: 1000,
        anchor_images: 64,
        scenes: SceneConfig {
            distance: [400.0, 800.0],
            max_objects: 1,
            supersample: 1,
            ..Default::default()
        },
        init_weights: None,
        pretrained_encoder: None,
        frozen: vec![],
        average: None,
        interpolate_start: None,
    }
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpod-detect-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn opts(out: &Path, resume: bool, stop_after: Option<u64>) -> TrainOptions {
    TrainOptions {
        out: out.to_path_buf(),
        resume,
        stop_after,
        progress: false,
    }
}

#[test]
fn tiny_detector_learns_to_find_the_demo_object() {
    let steps = std::env::var("DPOD_DETECT_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(250);
    let out = out_dir("tiny");
    let s = train_detector(gpu(), &tiny(steps), &opts(&out, false, None)).unwrap();
    let v = s.validation.expect("the last step validates");
    eprintln!(
        "{} steps, {:.1} samples/s, loss {:.4} -> {:.4}, validation {v:?}",
        s.step, s.samples_per_s, s.first_mean_loss, s.last_mean_loss
    );
    assert!(
        s.last_mean_loss * LOSS_FACTOR < s.first_mean_loss,
        "loss fell from {} to {} only",
        s.first_mean_loss,
        s.last_mean_loss
    );
    assert!(v.objects >= 16, "{} validation objects", v.objects);
    assert!(
        v.recall >= RECALL_FLOOR,
        "recall@0.5 {} below {RECALL_FLOOR} (mean IoU {})",
        v.recall,
        v.mean_iou
    );
    for f in [
        "detector.safetensors",
        "log.csv",
        "curves.png",
        "validation.json",
    ] {
        assert!(out.join(f).exists(), "{f} written");
    }
    // The shipped file loads as a detector.
    dpod_detect::DetectorWeights::load(&out.join("detector.safetensors")).unwrap();
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn killed_and_resumed_detector_run_ends_bit_identical() {
    let mut cfg = tiny(6);
    cfg.checkpoint_every = 3;
    cfg.validation_every = 3;
    cfg.validation_samples = 4;
    cfg.anchor_images = 16;
    let whole = out_dir("whole");
    train_detector(gpu(), &cfg, &opts(&whole, false, None)).unwrap();
    let broken = out_dir("broken");
    // Killed after step 4: the last checkpoint is step 3.
    let s = train_detector(gpu(), &cfg, &opts(&broken, false, Some(4))).unwrap();
    assert_eq!(s.step, 4);
    assert!(!broken.join("detector.safetensors").exists());
    let r = train_detector(gpu(), &cfg, &opts(&broken, true, None)).unwrap();
    assert_eq!(
        (r.step, r.steps_run),
        (6, 3),
        "resumed from the step-3 checkpoint"
    );
    let a = std::fs::read(whole.join("detector.safetensors")).unwrap();
    let b = std::fs::read(broken.join("detector.safetensors")).unwrap();
    assert!(a == b, "resumed weights differ from the unbroken run's");
    let la = std::fs::read_to_string(whole.join("log.csv")).unwrap();
    let lb = std::fs::read_to_string(broken.join("log.csv")).unwrap();
    let losses = |s: &str| -> Vec<String> {
        s.lines()
            .map(|l| l.split(',').nth(1).unwrap_or("").to_string())
            .collect()
    };
    assert_eq!(losses(&la), losses(&lb), "the logged losses agree");
    // A different config cannot resume this run.
    let mut other = cfg.clone();
    other.seed += 1;
    let e = train_detector(gpu(), &other, &opts(&broken, true, None)).unwrap_err();
    assert!(e.to_string().contains("different config"), "{e}");
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&broken);
}

#[test]
fn the_detector_average_is_the_mean_of_the_tail_and_survives_a_resume() {
    let mut cfg = tiny(6);
    cfg.checkpoint_every = 2;
    cfg.validation_every = 6;
    cfg.validation_samples = 4;
    cfg.anchor_images = 16;
    // The weights after steps 2, 4 and 6.
    cfg.average = Some(WeightAverage { from: 2, every: 2 });
    let ckpt = |d: &Path| DetectorCheckpoint::load(&d.join("checkpoint.safetensors")).unwrap();

    // Killed after step 3 (checkpoint of step 2, one averaged weight), then after step 5
    // (checkpoint of step 4, two), then resumed to the end.
    let broken = out_dir("avg-broken");
    train_detector(gpu(), &cfg, &opts(&broken, false, Some(3))).unwrap();
    let at2 = ckpt(&broken);
    assert_eq!(
        (at2.step, at2.average.as_ref().map(|a| a.count)),
        (2, Some(1))
    );
    train_detector(gpu(), &cfg, &opts(&broken, true, Some(5))).unwrap();
    let at4 = ckpt(&broken);
    assert_eq!(
        (at4.step, at4.average.as_ref().map(|a| a.count)),
        (4, Some(2))
    );
    let s = train_detector(gpu(), &cfg, &opts(&broken, true, None)).unwrap();
    let (path, count, v) = s.average.expect("the run's average");
    assert_eq!(count, 3);
    assert!(v.objects > 0, "the average is validated: {v:?}");
    assert!(broken.join("validation_average.json").exists());

    // The mean of the three weights, in f64, against the file.
    let at6 = dpod_detect::DetectorWeights::load(&broken.join("detector.safetensors")).unwrap();
    let mean = dpod_detect::DetectorWeights::load(&path).unwrap();
    let (mut worst, mut moved) = (0f64, 0usize);
    for (name, (_, m)) in &mean.tensors {
        let parts = [&at2.weights, &at4.weights, &at6].map(|w| &w.tensors[name].1);
        for (i, &mv) in m.iter().enumerate() {
            let want = parts.iter().map(|p| p[i] as f64).sum::<f64>() / 3.0;
            worst = worst.max((mv as f64 - want).abs() / want.abs().max(1e-3));
            moved += usize::from(parts[0][i] != parts[2][i]);
        }
    }
    assert!(
        worst < 1e-5,
        "the average is off the mean by {worst:e} (relative)"
    );
    assert!(
        moved > 1000,
        "only {moved} weights moved: the test would not tell"
    );

    // An unbroken run: the same average, bit for bit; a fresh run in the folder of an
    // averaged one leaves no stale average behind.
    let whole = out_dir("avg-whole");
    train_detector(gpu(), &cfg, &opts(&whole, false, None)).unwrap();
    let a = std::fs::read(whole.join("detector_average.safetensors")).unwrap();
    let b = std::fs::read(&path).unwrap();
    assert!(
        a == b,
        "the resumed run's average differs from the unbroken run's"
    );
    cfg.average = None;
    train_detector(gpu(), &cfg, &opts(&whole, false, Some(1))).unwrap();
    assert!(!whole.join("detector_average.safetensors").exists());
    let _ = std::fs::remove_dir_all(&broken);
    let _ = std::fs::remove_dir_all(&whole);
}

#[test]
fn a_run_from_init_weights_starts_from_that_detector() {
    let mut cfg = tiny(3);
    cfg.validation_samples = 4;
    cfg.anchor_images = 16;
    let first = out_dir("stage1");
    train_detector(gpu(), &cfg, &opts(&first, false, None)).unwrap();
    let init = first.join("detector.safetensors");
    let a = dpod_detect::DetectorWeights::load(&init).unwrap();
    // One step at a vanishing learning rate: the weights are the file's (anchors included); the
    // batch norms' running statistics move by their momentum (0.1) whatever the learning rate,
    // from the file's values, not from a fresh start's (`DetectorWeights::init`).
    let mut next = tiny(1);
    next.validation_samples = 4;
    next.seed = 77;
    next.lr = 1e-30;
    next.init_weights = Some(init.clone());
    let second = out_dir("stage2");
    train_detector(gpu(), &next, &opts(&second, false, None)).unwrap();
    let b = dpod_detect::DetectorWeights::load(&second.join("detector.safetensors")).unwrap();
    assert_eq!(a.config, b.config, "objects, network and anchors kept");
    let start = dpod_detect::DetectorWeights::init(&a.config, 0).unwrap();
    for (name, (_, t)) in &a.tensors {
        let u = &b.tensors[name].1;
        if name.contains(".running_") {
            let fresh = &start.tensors[name].1;
            let from_file: f32 = t.iter().zip(u).map(|(x, y)| (x - y).abs()).sum();
            let from_fresh: f32 = fresh.iter().zip(u).map(|(x, y)| (x - y).abs()).sum();
            assert!(
                2.0 * from_file < from_fresh,
                "{name}: {from_file} from the file's statistics, {from_fresh} from a fresh start's"
            );
            continue;
        }
        let worst = t
            .iter()
            .zip(u)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            worst <= 1e-6,
            "{name} moved by {worst} in a step of lr 1e-30"
        );
    }
    // A detector of another network is refused, naming the file.
    let mut wrong = next.clone();
    wrong.network.widths = [8, 16, 32, 32, 32];
    let e = train_detector(gpu(), &wrong, &opts(&out_dir("stage2b"), false, None))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("detector.safetensors") && e.contains("widths"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&first);
    let _ = std::fs::remove_dir_all(&second);
}

/// `interpolate_start` (WiSE-FT) for the detector: `detector_interpolated.safetensors` is,
/// tensor by tensor, (1 − a) · `init_weights` + a · the run's mean, computed in f64 from the
/// files, with the start's config (anchors included); it is validated, a later fresh run in
/// the same folder without it leaves no stale copy, and bad weights are refused.
#[test]
fn the_detector_interpolation_lies_between_the_start_and_the_mean() {
    let mut first = tiny(2);
    first.validation_samples = 4;
    first.anchor_images = 16;
    let stage1 = out_dir("interp-start");
    train_detector(gpu(), &first, &opts(&stage1, false, None)).unwrap();
    let start_path = stage1.join("detector.safetensors");

    let mut cfg = tiny(4);
    cfg.validation_samples = 4;
    cfg.anchor_images = 16;
    cfg.seed = 9;
    cfg.init_weights = Some(start_path.clone());
    cfg.average = Some(WeightAverage { from: 2, every: 1 });
    cfg.interpolate_start = Some(0.25);
    let out = out_dir("interp");
    let s = train_detector(gpu(), &cfg, &opts(&out, false, None)).unwrap();
    let (path, v) = s.interpolated.expect("the run's interpolation");
    assert!(v.objects > 0, "the interpolation is validated: {v:?}");
    assert!(out.join("validation_interpolated.json").exists());
    let start = dpod_detect::DetectorWeights::load(&start_path).unwrap();
    let mean =
        dpod_detect::DetectorWeights::load(&out.join("detector_average.safetensors")).unwrap();
    let mixed = dpod_detect::DetectorWeights::load(&path).unwrap();
    assert_eq!(mixed.config, start.config, "objects, network and anchors");
    assert_eq!(mixed.tensors.len(), start.tensors.len());
    let mut moved = 0usize;
    for (name, (shape, m)) in &mixed.tensors {
        let (s_shape, s) = &start.tensors[name];
        let (_, e) = &mean.tensors[name];
        assert_eq!(shape, s_shape, "{name}");
        for i in 0..m.len() {
            let want = (0.75 * s[i] as f64 + 0.25 * e[i] as f64) as f32;
            assert_eq!(m[i], want, "{name}[{i}]");
            moved += usize::from(s[i] != e[i]);
        }
    }
    assert!(
        moved > 1000,
        "only {moved} weights moved: the test would not tell"
    );

    // A fresh run in the same folder without interpolate_start leaves no stale copy.
    let mut plain = cfg.clone();
    plain.interpolate_start = None;
    let s = train_detector(gpu(), &plain, &opts(&out, false, Some(1))).unwrap();
    assert!(s.interpolated.is_none());
    assert!(!out.join("detector_interpolated.safetensors").exists());
    assert!(!out.join("validation_interpolated.json").exists());

    // Refused: a weight outside (0, 1], or no init_weights to start from.
    for bad in [0.0, -0.5, 1.5, f64::NAN] {
        let mut c = cfg.clone();
        c.interpolate_start = Some(bad);
        assert!(c.validate().unwrap_err().contains("interpolate_start"));
    }
    let mut c = cfg.clone();
    c.init_weights = None;
    assert!(c.validate().unwrap_err().contains("init_weights"));
    let _ = std::fs::remove_dir_all(&stage1);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn damaged_detector_files_are_errors_naming_the_file() {
    let dir = out_dir("damaged");
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("detector.safetensors");
    std::fs::write(&p, b"not a safetensors file").unwrap();
    let e = dpod_detect::DetectorWeights::load(&p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("detector.safetensors"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_mobilenet_run_starts_from_the_pretrained_backbone_and_keeps_frozen_blocks() {
    let Some(data) = data_dir() else { return };
    let pretrained = data.join("pretrained/mobilenetv2_features.safetensors");
    let mut cfg = tiny(2);
    cfg.network.backbone = Backbone::MobilenetV2;
    cfg.pretrained_encoder = Some(pretrained.clone());
    cfg.frozen = vec![
        "features.0.".into(),
        "features.1.".into(),
        "features.2.".into(),
    ];
    cfg.validation_samples = 4;
    cfg.anchor_images = 16;
    let out = out_dir("mobilenet");
    train_detector(gpu(), &cfg, &opts(&out, false, None)).unwrap();
    let w = dpod_detect::DetectorWeights::load(&out.join("detector.safetensors")).unwrap();
    assert_eq!(w.config.backbone, Backbone::MobilenetV2);
    // The frozen blocks' convolutions are the file's, bit for bit; a trained one moved.
    let mut file = w.clone();
    file.load_backbone(&pretrained).unwrap();
    let conv = |n: &str| n.ends_with(".weight") && w.tensors[n].0.len() == 4;
    let mut frozen_checked = 0;
    for (name, (_, t)) in &w.tensors {
        if conv(name) && cfg.frozen.iter().any(|p| name.starts_with(p.as_str())) {
            assert!(*t == file.tensors[name].1, "{name} changed although frozen");
            frozen_checked += 1;
        }
    }
    assert!(frozen_checked >= 5, "{frozen_checked} frozen convolutions");
    let trained = "features.16.conv.2.weight";
    assert!(
        w.tensors[trained].1 != file.tensors[trained].1,
        "{trained} did not train"
    );
    // Pretrained weights with the plain backbone are refused by the config check.
    let mut plain = cfg.clone();
    plain.network.backbone = Backbone::Plain;
    let e = train_detector(gpu(), &plain, &opts(&out_dir("plainpre"), false, None))
        .unwrap_err()
        .to_string();
    assert!(e.contains("pretrained_encoder"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}
