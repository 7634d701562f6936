//! The detector network against a plain CPU reference: [`Detector::forward`] (batch norm
//! folded, ReLU fused, upsampling and concatenation on the GPU) equals the layer-by-layer
//! reference forward (`dpod_nn::reference`, batch norm applied explicitly) on random weights and
//! inputs; training steps on a fixed batch lower the loss, and the exported weights round-trip.
use std::sync::Arc;

use dpod_detect::{
    build_targets, layers, Detector, DetectorConfig, DetectorWeights, GtBox, ImageTargets,
    TrainableDetector,
};
use dpod_gpu::GpuContext;
use dpod_nn::{reference, Activation, AdamConfig, ConvSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ctx() -> Arc<GpuContext> {
    dpod_gpu::testing::test_context()
}

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(dpod_gpu::testing::test_seed())
}

fn config() -> DetectorConfig {
    DetectorConfig {
        input_width: 96,
        input_height: 64,
        widths: [4, 8, 8, 12, 16],
        objects: vec![4, 2],
        anchors: vec![
            [6.0, 8.0],
            [10.0, 9.0],
            [14.0, 16.0],
            [20.0, 22.0],
            [30.0, 26.0],
            [44.0, 40.0],
        ],
    }
}

/// Random weights with non-trivial batch-norm statistics and biases.
fn random_weights(cfg: &DetectorConfig, r: &mut ChaCha8Rng) -> DetectorWeights {
    let mut w = DetectorWeights::init(cfg, r.random()).unwrap();
    for (name, (_, d)) in w.tensors.iter_mut() {
        let (lo, hi) = if name.ends_with("running_var") || name.ends_with("bn.weight") {
            (0.5, 1.5)
        } else if name.ends_with(".weight") {
            continue;
        } else {
            (-0.3, 0.3)
        };
        d.iter_mut().for_each(|v| *v = r.random_range(lo..hi));
    }
    w
}

/// The detector's forward pass on the CPU, NHWC: `[head16, head32]`.
fn reference_forward(w: &DetectorWeights, x: &[f32], n: usize) -> [Vec<f32>; 2] {
    let cfg = &w.config;
    let ls = layers(cfg);
    let run = |i: usize, x: &[f32], shape: [usize; 4]| -> (Vec<f32>, [usize; 4]) {
        let l = &ls[i];
        let wt = w.get(&l.weight_name()).unwrap();
        let spec = ConvSpec::new(l.stride, l.kernel / 2, 1, 1);
        if !l.norm {
            let b = w.get(&format!("{}.bias", l.name)).unwrap();
            return reference::conv2d(
                x,
                shape,
                wt,
                b,
                l.weight_shape(),
                &spec,
                Activation::None,
                None,
            );
        }
        let zero = vec![0.0; l.cout];
        let (mut y, s) = reference::conv2d(
            x,
            shape,
            wt,
            &zero,
            l.weight_shape(),
            &spec,
            Activation::None,
            None,
        );
        let g = |k: &str| w.get(&format!("{}.bn.{k}", l.name)).unwrap();
        let (ga, be, me, va) = (g("weight"), g("bias"), g("running_mean"), g("running_var"));
        for (k, v) in y.iter_mut().enumerate() {
            let c = k % l.cout;
            let z = ga[c] as f64 * (*v as f64 - me[c] as f64) / (va[c] as f64 + 1e-5).sqrt()
                + be[c] as f64;
            *v = z.max(0.0) as f32;
        }
        (y, s)
    };
    let mut shape = [n, cfg.input_height, cfg.input_width, 3];
    let mut y = x.to_vec();
    let mut stage3 = (Vec::new(), shape);
    for i in 0..6 {
        let (ny, ns) = run(i, &y, shape);
        y = ny;
        shape = ns;
        if i == 3 {
            stage3 = (y.clone(), shape);
        }
    }
    let (head32, _) = run(9, &y, shape);
    let (r, rs) = run(6, &y, shape);
    let (s3, s3s) = stage3;
    let up = reference::upsample_bilinear(&r, rs, s3s[1], s3s[2]);
    let (cu, cs) = (rs[3], s3s[3]);
    let pixels = n * s3s[1] * s3s[2];
    let mut cat = Vec::with_capacity(pixels * (cu + cs));
    for p in 0..pixels {
        cat.extend_from_slice(&up[p * cu..(p + 1) * cu]);
        cat.extend_from_slice(&s3[p * cs..(p + 1) * cs]);
    }
    let (f, fs) = run(7, &cat, [n, s3s[1], s3s[2], cu + cs]);
    let (head16, _) = run(8, &f, fs);
    [head16, head32]
}

#[test]
fn inference_matches_the_cpu_reference_forward() {
    let cfg = config();
    let mut r = rng();
    let w = random_weights(&cfg, &mut r);
    let n = 3;
    let nchw: Vec<f32> = (0..n * 3 * cfg.input_height * cfg.input_width)
        .map(|_| r.random_range(-2.0..2.0))
        .collect();
    let nhwc = dpod_nn::nchw_to_nhwc(&nchw, [n, 3, cfg.input_height, cfg.input_width]);
    let mut det = Detector::new(ctx(), &w).unwrap();
    let got = det.forward(&nchw, n).unwrap();
    let want = reference_forward(&w, &nhwc, n);
    for s in 0..2 {
        let (gh, gw) = cfg.grid(s);
        assert_eq!(
            got[s].len(),
            n * gh * gw * cfg.head_channels(),
            "head {s} size"
        );
        assert_eq!(got[s].len(), want[s].len());
        let scale = want[s].iter().fold(0.0f32, |a, v| a.max(v.abs()));
        for (k, (g, e)) in got[s].iter().zip(&want[s]).enumerate() {
            assert!(
                (g - e).abs() <= 1e-4 * scale.max(1.0) + 1e-4 * e.abs(),
                "head {s} element {k}: gpu {g} vs reference {e}"
            );
        }
    }
}

#[test]
fn training_steps_lower_the_loss_and_the_weights_round_trip() {
    let cfg = config();
    let mut r = rng();
    let w = DetectorWeights::init(&cfg, 11).unwrap();
    let mut net = TrainableDetector::new(ctx(), &w).unwrap();
    let n = 2;
    let input: Vec<f32> = (0..n * 3 * cfg.input_height * cfg.input_width)
        .map(|_| r.random_range(-1.0..1.0))
        .collect();
    let images = vec![
        ImageTargets {
            boxes: vec![GtBox {
                class: 0,
                bbox: [10.0, 8.0, 30.0, 30.0],
            }],
            ignore: vec![],
        },
        ImageTargets {
            boxes: vec![GtBox {
                class: 1,
                bbox: [40.0, 20.0, 90.0, 60.0],
            }],
            ignore: vec![],
        },
    ];
    let targets = build_targets(&cfg, &images);
    let adam = AdamConfig::default();
    let first = net.train_step(&input, n, &targets, &adam, 1e-2, 1).unwrap();
    let mut last = first;
    for step in 2..=40 {
        last = net
            .train_step(&input, n, &targets, &adam, 1e-2, step)
            .unwrap();
    }
    assert!(last < 0.3 * first, "loss {first} -> {last}");
    // Export → save → load → the same tensors.
    let exported = net.export().unwrap();
    let p = std::env::temp_dir().join(format!(
        "dpod-detector-rt-{}.safetensors",
        std::process::id()
    ));
    exported.save(&p).unwrap();
    let back = DetectorWeights::load(&p).unwrap();
    assert!(back == exported, "weights change through a file");
    let _ = std::fs::remove_file(&p);
    // Wrong input or targets are errors, not panics.
    assert!(net
        .train_step(&input[1..], n, &targets, &adam, 1e-3, 41)
        .is_err());
    let short = [targets[0][8..].to_vec(), targets[1].clone()];
    assert!(net.train_step(&input, n, &short, &adam, 1e-3, 41).is_err());
}
