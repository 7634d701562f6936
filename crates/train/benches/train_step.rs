//! One CENet training step of the shipped LM-O stage-1 configuration
//! (`assets/lmo/cenet/obj_000001/train.json`: pretrained MobileNetV2, 64-px crops, 32 bins,
//! batch 8, background photos), from its seed, on the default adapter (issue 15, item 1).
//!
//! `cargo bench -p dpod-train --bench train_step [-- STEPS]` (default 10, after 2 warm-up
//! steps). `DPOD_BENCH_CONFIG=FILE` runs another training config; `DPOD_DATA` (default
//! `../shared/data`) replaces the config's paths into the shared data folder.
//!
//! It prints samples/s as `dpod train` counts them (data generation + step), then a second
//! series of the same number of steps with the step's time split: crop generation (the
//! rasterizer and the CPU-side augmentation), uploads, recording the forward pass, running it,
//! recording loss + backward + Adam, running them, reading the loss back; and the convolution
//! work of a step against this machine's fp32 bound (`DPOD_BENCH_PEAK_GFLOPS`, default 166 =
//! 2 cores × 2.6 GHz × 8 lanes × 2 FMA ports × 2 flops, lavapipe on the 2-core AVX-512 machine).
use std::path::{Path, PathBuf};
use std::time::Instant;

use dpod_cenet::StepProfile;
use dpod_gpu::GpuContext;
use dpod_nn::AdamConfig;
use dpod_train::{initial_weights, run_models, run_network, run_sampler, CropBatch, TrainConfig};

fn main() {
    let steps: u64 = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(10)
        .max(1);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let config = std::env::var_os("DPOD_BENCH_CONFIG")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("assets/lmo/cenet/obj_000001/train.json"));
    let data = std::env::var_os("DPOD_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("../shared/data"));
    let peak: f64 = std::env::var("DPOD_BENCH_PEAK_GFLOPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(166.0);
    let mut cfg =
        TrainConfig::load(&config).unwrap_or_else(|e| panic!("{}: {e}", config.display()));
    for p in [
        Some(&mut cfg.models),
        cfg.backgrounds.as_mut(),
        cfg.pretrained_encoder.as_mut(),
    ]
    .into_iter()
    .flatten()
    {
        *p = into_data(p, &data);
    }
    if !cfg.models.exists() {
        eprintln!(
            "SKIPPED (no data): {} not found; set DPOD_DATA",
            cfg.models.display()
        );
        return;
    }

    let ctx = GpuContext::shared().expect("a GPU adapter");
    let models = run_models(&cfg).expect("models");
    let mut sampler = run_sampler(ctx.clone(), &cfg, models).expect("sampler");
    let weights = initial_weights(&cfg).expect("weights");
    let mut net = run_network(ctx.clone(), &cfg, &weights).expect("network");
    let adam = AdamConfig {
        weight_decay: cfg.weight_decay as f32,
        ..Default::default()
    };
    let bs = cfg.batch_size;
    println!(
        "{}: object {}, {:?} ×{} / {} px, {} bins, batch {bs}, {} frozen prefixes; adapter {}",
        config.display(),
        cfg.object,
        cfg.network.encoder,
        cfg.network.width_mult,
        cfg.network.input_size,
        cfg.network.bins,
        cfg.frozen.len(),
        ctx.adapter.name
    );

    // One step as `dpod train` runs it; `profile` splits its time. Returns (data s, step s,
    // convolution flops).
    let mut step = 0u64;
    let mut run = |profile: bool, acc: &mut StepProfile| -> (f64, f64, f64) {
        step += 1;
        let t = Instant::now();
        let batch = CropBatch::new(
            &sampler
                .sample(cfg.seed, (step - 1) * bs as u64, bs)
                .expect("crops"),
        );
        let data_s = t.elapsed().as_secs_f64();
        let (input, targets) = (&batch.input, batch.targets());
        let (lr, alpha) = (cfg.lr_at(step) as f32, cfg.alpha as f32);
        let flops0 = net.conv_flops();
        let t = Instant::now();
        if profile {
            let (_, p) = net
                .train_step_profiled(input, bs, &targets, alpha, &adam, lr, step)
                .expect("step");
            add(acc, &p);
        } else {
            net.train_step(input, bs, &targets, alpha, &adam, lr, step)
                .expect("step");
        }
        let step_s = t.elapsed().as_secs_f64();
        (data_s, step_s, net.conv_flops() - flops0)
    };
    let mut scratch = StepProfile::default();
    for _ in 0..2 {
        run(false, &mut scratch);
    }

    let (mut data, mut train) = (0.0, 0.0);
    for _ in 0..steps {
        let (d, s, _) = run(false, &mut scratch);
        data += d;
        train += s;
    }
    let n = steps as f64;
    let per_step = (data + train) / n;
    println!(
        "{steps} steps: {:.2} samples/s, {:.0} ms per step (crops {:.0} ms, step {:.0} ms)",
        bs as f64 / per_step,
        per_step * 1e3,
        data / n * 1e3,
        train / n * 1e3
    );

    let mut acc = StepProfile::default();
    let (mut pdata, mut flops) = (0.0, 0.0);
    for _ in 0..steps {
        let (d, _, f) = run(true, &mut acc);
        pdata += d;
        flops += f;
    }
    let gflop = flops / n / 1e9;
    let ms = |s: f64| s / n * 1e3;
    println!("split of a step (mean of {steps}, forward and backward waited for apart):");
    for (name, s) in [
        ("crop generation", pdata),
        ("input and target upload", acc.upload_s),
        ("recording forward (CPU)", acc.record_forward_s),
        ("forward (device)", acc.forward_s),
        (
            "recording loss + backward + Adam (CPU)",
            acc.record_backward_s,
        ),
        ("loss + backward + Adam (device)", acc.backward_s),
        ("loss readback", acc.readback_s),
    ] {
        println!("  {name:<40} {:8.1} ms", ms(s));
    }
    let device = (acc.forward_s + acc.backward_s) / n;
    println!(
        "convolutions: {gflop:.2} GFLOP per step (forward, dX, dW); {:.1} GFLOP/s over the \
         device time = {:.1} % of the {peak:.0} GFLOP/s fp32 bound; {:.1} GFLOP/s over the \
         whole step",
        gflop / device,
        100.0 * gflop / device / peak,
        gflop / ((pdata + acc.total_s) / n)
    );
}

/// `p` with everything up to and including its `shared/data` component replaced by `data`
/// (unchanged when it has none).
fn into_data(p: &Path, data: &Path) -> PathBuf {
    let parts: Vec<_> = p.components().collect();
    let at = parts
        .windows(2)
        .position(|w| w[0].as_os_str() == "shared" && w[1].as_os_str() == "data");
    match at {
        Some(i) => parts[i + 2..]
            .iter()
            .fold(data.to_path_buf(), |acc, c| acc.join(c)),
        None => p.to_path_buf(),
    }
}

fn add(acc: &mut StepProfile, p: &StepProfile) {
    acc.upload_s += p.upload_s;
    acc.record_forward_s += p.record_forward_s;
    acc.forward_s += p.forward_s;
    acc.record_backward_s += p.record_backward_s;
    acc.backward_s += p.backward_s;
    acc.readback_s += p.readback_s;
    acc.total_s += p.total_s;
}
