//! `--resume` with a new step count (lavapipe, a tiny CENet on the bundled demo object): a
//! finished run extended to more steps ends with the same weights, bit for bit, as one
//! unbroken run of that length; fewer steps than the checkpoint's, or any other change of the
//! config, are refused.
use std::path::{Path, PathBuf};

use dpod_cenet::{CenetConfig, EncoderKind};
use dpod_train::{checkpoint_step, train, SamplerConfig, TrainConfig, TrainOptions};

fn tiny(steps: u64) -> TrainConfig {
    TrainConfig {
        models: PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../assets/demo/models"
        )),
        object: 1,
        occluders: None,
        network: CenetConfig {
            decoder_channels: [32, 32, 16, 16, 16],
            ..CenetConfig::small(EncoderKind::Resnet18, 0.25, 32, 16)
        },
        pretrained_encoder: None,
        init_weights: None,
        backgrounds: None,
        batch_size: 2,
        steps,
        seed: 3,
        lr: 2e-3,
        // A milestone between the first run's end and the extension's: the schedule is the
        // config's, whatever the step count.
        lr_milestones: vec![3],
        lr_gamma: 0.1,
        weight_decay: 0.0,
        alpha: 5.0,
        frozen: vec![],
        validation_every: 100,
        validation_samples: 2,
        checkpoint_every: 1000,
        sampler: SamplerConfig {
            distance: [400.0, 800.0],
            occluder_probability: 0.2,
            ..Default::default()
        },
    }
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpod-resume-steps-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn opts(out: &Path, resume: bool) -> TrainOptions {
    TrainOptions {
        out: out.to_path_buf(),
        resume,
        stop_after: None,
        progress: false,
    }
}

#[test]
fn a_finished_run_extends_to_more_steps_and_refuses_fewer() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI)");
    let run = out_dir("run");
    let first = train(ctx.clone(), &tiny(3), &opts(&run, false)).unwrap();
    assert_eq!(first.step, 3);
    let ckpt = run.join("checkpoint.safetensors");
    assert_eq!(checkpoint_step(&ckpt).unwrap(), 3);

    // Extended to 5 steps: continues from step 3.
    let longer = tiny(5);
    let r = train(ctx.clone(), &longer, &opts(&run, true)).unwrap();
    assert_eq!((r.step, r.steps_run), (5, 2), "resumed from step 3");
    assert_eq!(checkpoint_step(&ckpt).unwrap(), 5);
    let log = std::fs::read_to_string(run.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 1 + 5, "one log row per step:\n{log}");

    let whole = out_dir("whole");
    train(ctx.clone(), &longer, &opts(&whole, false)).unwrap();
    let a = std::fs::read(whole.join("model.safetensors")).unwrap();
    let b = std::fs::read(run.join("model.safetensors")).unwrap();
    assert!(
        a == b,
        "the extended run's weights differ from an unbroken 5-step run's"
    );

    // Fewer steps than the checkpoint's 5: a clear error, nothing changed.
    let e = train(ctx.clone(), &tiny(4), &opts(&run, true))
        .unwrap_err()
        .to_string();
    assert!(e.contains("steps 4 is below step 5"), "{e}");
    assert_eq!(checkpoint_step(&ckpt).unwrap(), 5);
    // Anything else changed still needs a fresh run.
    let mut other = tiny(6);
    other.lr_milestones = vec![4];
    let e = train(ctx, &other, &opts(&run, true))
        .unwrap_err()
        .to_string();
    assert!(e.contains("different config"), "{e}");
    let _ = std::fs::remove_dir_all(&run);
    let _ = std::fs::remove_dir_all(&whole);
}
