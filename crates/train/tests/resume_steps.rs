//! `--resume` with a new step count (lavapipe, a tiny CENet on the bundled demo object): a
//! finished run extended to more steps ends with the same weights, bit for bit, as one
//! unbroken run of that length; fewer steps than the checkpoint's, or any other change of the
//! config, are refused. With weight averaging (`average`), `model_average.safetensors` is the
//! mean of the weights after the averaged steps, and a killed and resumed run writes the same
//! mean, bit for bit, as an unbroken one. With `interpolate_start` the run also writes the
//! interpolation between its start and its mean; `init_weights` may come from another crop size.
use std::path::{Path, PathBuf};

use dpod_cenet::{CenetConfig, CenetWeights, EncoderKind};
use dpod_train::{
    checkpoint_step, initial_weights, train, Checkpoint, SamplerConfig, TrainConfig, TrainOptions,
    WeightAverage,
};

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
        average: None,
        interpolate_start: None,
    }
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpod-resume-steps-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn opts(out: &Path, resume: bool) -> TrainOptions {
    stop_opts(out, resume, None)
}

fn stop_opts(out: &Path, resume: bool, stop_after: Option<u64>) -> TrainOptions {
    TrainOptions {
        out: out.to_path_buf(),
        resume,
        stop_after,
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

#[test]
fn the_average_is_the_mean_of_the_tail_and_survives_a_resume() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI)");
    let mut cfg = tiny(6);
    cfg.checkpoint_every = 2;
    // The weights after steps 2, 4 and 6.
    cfg.average = Some(WeightAverage { from: 2, every: 2 });
    let ckpt = |d: &Path| Checkpoint::load(&d.join("checkpoint.safetensors")).unwrap();

    // Killed after step 3 (checkpoint of step 2, one averaged weight), then after step 5
    // (checkpoint of step 4, two), then resumed to the end.
    let broken = out_dir("avg-broken");
    train(ctx.clone(), &cfg, &stop_opts(&broken, false, Some(3))).unwrap();
    let at2 = ckpt(&broken);
    assert_eq!(at2.step, 2);
    let a = at2
        .average
        .as_ref()
        .expect("the mean of step 2 in the checkpoint");
    assert_eq!(a.count, 1);
    train(ctx.clone(), &cfg, &stop_opts(&broken, true, Some(5))).unwrap();
    let at4 = ckpt(&broken);
    assert_eq!(
        (at4.step, at4.average.as_ref().map(|a| a.count)),
        (4, Some(2))
    );
    let s = train(ctx.clone(), &cfg, &opts(&broken, true)).unwrap();
    let (path, count, v) = s.average.expect("the run's average");
    assert_eq!(count, 3);
    assert!(v.mask_iou.is_finite(), "the average is validated");
    assert!(broken.join("validation_average.json").exists());

    // The mean of the three weights, in f64, against the file.
    let at6 = CenetWeights::load(broken.join("model.safetensors")).unwrap();
    let mean = CenetWeights::load(&path).unwrap();
    let mut worst = 0f64;
    let mut moved = 0usize;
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

    // An unbroken run: the same average, bit for bit.
    let whole = out_dir("avg-whole");
    train(ctx, &cfg, &opts(&whole, false)).unwrap();
    let a = std::fs::read(whole.join("model_average.safetensors")).unwrap();
    let b = std::fs::read(&path).unwrap();
    assert!(
        a == b,
        "the resumed run's average differs from the unbroken run's"
    );
    let _ = std::fs::remove_dir_all(&broken);
    let _ = std::fs::remove_dir_all(&whole);
}

/// `interpolate_start` (WiSE-FT): `model_interpolated.safetensors` is, tensor by tensor,
/// (1 − a) · `init_weights` + a · the run's mean, computed in f64 from the files; it is
/// validated, and a later fresh run in the same folder without it leaves no stale copy.
#[test]
fn the_interpolation_lies_between_the_start_and_the_mean() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI)");
    let run = out_dir("interp");
    std::fs::create_dir_all(&run).unwrap();
    let mut cfg = tiny(4);
    let start_path = run.join("start.safetensors");
    CenetWeights::init(&cfg.network, 41, dpod_cenet::InitMode::Kaiming)
        .unwrap()
        .save(&start_path)
        .unwrap();
    cfg.init_weights = Some(start_path.clone());
    cfg.average = Some(WeightAverage { from: 2, every: 1 });
    cfg.interpolate_start = Some(0.25);
    let out = run.join("out");
    let s = train(ctx.clone(), &cfg, &opts(&out, false)).unwrap();
    let (path, v) = s.interpolated.expect("the run's interpolation");
    assert!(v.mask_iou.is_finite(), "the interpolation is validated");
    assert!(out.join("validation_interpolated.json").exists());
    let start = CenetWeights::load(&start_path).unwrap();
    let mean = CenetWeights::load(out.join("model_average.safetensors")).unwrap();
    let mixed = CenetWeights::load(&path).unwrap();
    assert_eq!(mixed.config, mean.config);
    let mut moved = 0usize;
    for (name, (shape, m)) in &mixed.tensors {
        let (s_shape, s) = &start.tensors[name];
        let (_, e) = &mean.tensors[name];
        assert_eq!(shape, s_shape);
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

    // Refused: a weight outside (0, 1], or no init_weights to start from.
    for bad in [0.0, -0.5, 1.5, f64::NAN] {
        let mut c = cfg.clone();
        c.interpolate_start = Some(bad);
        assert!(c.validate().unwrap_err().contains("interpolate_start"));
    }
    let mut c = cfg.clone();
    c.init_weights = None;
    assert!(c.validate().unwrap_err().contains("init_weights"));

    // A fresh run without it removes the earlier run's interpolation.
    let mut plain = cfg.clone();
    plain.interpolate_start = None;
    let s = train(ctx, &plain, &opts(&out, false)).unwrap();
    assert!(s.interpolated.is_none());
    assert!(!out.join("model_interpolated.safetensors").exists());
    assert!(!out.join("validation_interpolated.json").exists());
    let _ = std::fs::remove_dir_all(&run);
}

/// `init_weights` at another crop size: a stage may train a network on larger crops than the
/// stage before (the paper's 128 × 128 of its implementation details). The weights carry over
/// unchanged, the network takes the config's crop size, and a run trains from them; any other
/// difference of the network is still refused.
#[test]
fn a_stage_trains_on_larger_crops_from_the_weights_of_smaller_ones() {
    let dir = out_dir("crop-size");
    std::fs::create_dir_all(&dir).unwrap();
    let mut cfg = tiny(2);
    let w32 = CenetWeights::init(&cfg.network, 17, dpod_cenet::InitMode::Kaiming).unwrap();
    assert_eq!(w32.config.input_size, 32);
    let path = dir.join("w32.safetensors");
    w32.save(&path).unwrap();
    cfg.network.input_size = 64;
    cfg.init_weights = Some(path.clone());

    let w = initial_weights(&cfg).unwrap();
    assert_eq!(
        w.config, cfg.network,
        "the network takes the config's crop size"
    );
    assert_eq!(
        w.tensors, w32.tensors,
        "every tensor carried over unchanged"
    );

    // Any other change of the network is refused, naming the file.
    let mut other = cfg.clone();
    other.network.bins = 8;
    let err = initial_weights(&other).unwrap_err().to_string();
    assert!(err.contains("w32.safetensors"), "{err}");

    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI)");
    let out = dir.join("run");
    let s = train(ctx, &cfg, &opts(&out, false)).unwrap();
    assert_eq!(s.step, 2);
    let trained = CenetWeights::load(out.join("model.safetensors")).unwrap();
    assert_eq!(trained.config.input_size, 64);
    assert_ne!(
        trained.tensors, w32.tensors,
        "the run trained the carried weights"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
