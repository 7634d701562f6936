//! `dpod train` end to end on lavapipe with a tiny CENet on the bundled demo object: the loss
//! falls and synthetic validation (mask IoU, correspondence error) clears stated floors; a run
//! killed after a checkpoint and resumed ends with the same weights, bit for bit, as an
//! unbroken run.
use std::path::{Path, PathBuf};

use dpod_cenet::{CenetConfig, EncoderKind};
use dpod_tests::gpu;
use dpod_train::{train, SamplerConfig, TrainConfig, TrainOptions};

fn demo_models() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../assets/demo/models"
    ))
}

fn tiny(steps: u64) -> TrainConfig {
    TrainConfig {
        models: demo_models(),
        object: 1,
        occluders: None,
        network: CenetConfig {
            decoder_channels: [32, 32, 16, 16, 16],
            ..CenetConfig::small(EncoderKind::Resnet18, 0.25, 32, 16)
        },
        pretrained_encoder: None,
        init_weights: None,
        backgrounds: None,
        batch_size: 4,
        steps,
        seed: 3,
        lr: 2e-3,
        lr_milestones: vec![],
        lr_gamma: 0.1,
        weight_decay: 0.0,
        alpha: 5.0,
        frozen: vec![],
        validation_every: steps,
        validation_samples: 16,
        checkpoint_every: 1000,
        sampler: SamplerConfig {
            distance: [400.0, 800.0],
            occluder_probability: 0.2,
            ..Default::default()
        },
        average: None,
        interpolate_start: None,
    }
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpod-train-{name}-{}", std::process::id()));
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
fn a_tiny_cenet_learns_the_demo_object() {
    let steps = 300;
    let out = out_dir("tiny");
    let s = train(gpu(), &tiny(steps), &opts(&out, false, None)).unwrap();
    let v = s.validation.expect("validated at the last step");
    eprintln!(
        "tiny: loss {:.3} -> {:.3} (means), {:.1} samples/s, val {v:?}",
        s.first_mean_loss, s.last_mean_loss, s.samples_per_s
    );
    assert_eq!(s.step, steps);
    // Floors measured on the development machine (loss ×0.63, IoU 0.70, 0.31 diameter after
    // 300 steps) with a margin. ADD recall needs far more training than a CI test affords
    // (it is 0 here); the correspondence error is the test's measure of NOCS learning.
    assert!(
        s.last_mean_loss < 0.75 * s.first_mean_loss,
        "the loss fell from {} to only {}",
        s.first_mean_loss,
        s.last_mean_loss
    );
    assert!(v.mask_iou > 0.6, "validation mask IoU {}", v.mask_iou);
    let diameter = 135.6;
    assert!(
        v.median_corr_err_mm < 0.4 * diameter,
        "median correspondence error {} mm",
        v.median_corr_err_mm
    );
    for f in [
        "log.csv",
        "curves.png",
        "validation.json",
        "model.safetensors",
        "config.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // The saved model loads for inference.
    dpod_cenet::CenetWeights::load(out.join("model.safetensors")).unwrap();
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_killed_and_resumed_run_ends_with_the_same_weights() {
    let mut cfg = tiny(6);
    cfg.checkpoint_every = 3;
    cfg.validation_every = 100;
    cfg.validation_samples = 2;
    let whole = out_dir("whole");
    train(gpu(), &cfg, &opts(&whole, false, None)).unwrap();
    let broken = out_dir("broken");
    let first = train(gpu(), &cfg, &opts(&broken, false, Some(4))).unwrap();
    assert_eq!(first.step, 4);
    assert!(!broken.join("model.safetensors").exists());
    // "Killed" after step 4: the checkpoint holds step 3, so the resumed run redoes step 4.
    let resumed = train(gpu(), &cfg, &opts(&broken, true, None)).unwrap();
    assert_eq!(resumed.step, 6);
    let a = std::fs::read(whole.join("model.safetensors")).unwrap();
    let b = std::fs::read(broken.join("model.safetensors")).unwrap();
    assert!(a == b, "resumed weights differ from the unbroken run's");
    let _ = std::fs::remove_dir_all(&whole);
    let _ = std::fs::remove_dir_all(&broken);
}

/// ADD recall (PnP-RANSAC, 0.1 d) on a fixed synthetic validation set after fine-tuning the
/// shipped demo model for 20 steps: measured 0.146 (7 of 48; 0.104 on the shipped model's own
/// validation set, `assets/demo/cenet/README.md`). A tiny model trained from scratch in CI time
/// stays at 0, so this is where CI checks that training and validation keep a model that poses.
const FINETUNE_ADD_FLOOR: f64 = 0.04;

#[test]
fn fine_tuning_the_shipped_model_keeps_its_add_recall() {
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    let mut cfg =
        dpod_train::TrainConfig::load(&root.join("assets/demo/cenet/finetune.json")).unwrap();
    cfg.init_weights = Some(root.join("assets/demo/cenet/model.safetensors"));
    cfg.steps = 20;
    cfg.lr = 1e-4;
    cfg.lr_milestones = vec![];
    cfg.validation_every = 20;
    cfg.validation_samples = 48;
    cfg.seed = 9;
    let out = out_dir("finetune");
    let s = train(gpu(), &cfg, &opts(&out, false, None)).unwrap();
    let v = s.validation.expect("validated at the last step");
    eprintln!(
        "fine-tuned 20 steps: loss {:.3} -> {:.3}, val {v:?}",
        s.first_loss, s.last_loss
    );
    assert!(v.mask_iou > 0.8, "validation mask IoU {}", v.mask_iou);
    assert!(
        v.add_recall >= FINETUNE_ADD_FLOOR,
        "validation ADD recall {} below {FINETUNE_ADD_FLOOR}",
        v.add_recall
    );
    let _ = std::fs::remove_dir_all(&out);
}
