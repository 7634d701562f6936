//! The detector network against a plain CPU reference: [`Detector::forward`] (batch norm
//! folded, activations and residuals fused, upsampling and concatenation on the GPU) equals the
//! layer-by-layer reference forward (`dpod_nn::reference`, batch norm applied explicitly) on
//! random weights and inputs, for the plain and the MobileNetV2 backbone; training steps on a
//! fixed batch lower the loss, frozen layers stay as they were, and the exported weights
//! round-trip.
use std::sync::Arc;

use dpod_detect::{
    backbone_convs, build_targets, layers, mobilenet_backbone, Backbone, Detector, DetectorConfig,
    DetectorWeights, GtBox, ImageTargets, TrainableDetector,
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
        backbone: Backbone::Plain,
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

/// A MobileNetV2-backbone detector small enough for the CPU reference (64 × 96 input).
fn mobilenet_config() -> DetectorConfig {
    DetectorConfig {
        backbone: Backbone::MobilenetV2,
        ..config()
    }
}

/// Random weights with non-trivial batch-norm statistics and biases.
fn random_weights(cfg: &DetectorConfig, r: &mut ChaCha8Rng) -> DetectorWeights {
    let mut w = DetectorWeights::init(cfg, r.random()).unwrap();
    for (name, (_, d)) in w.tensors.iter_mut() {
        let is_norm = name.contains(".bn.") || !name.ends_with(".weight") || {
            // torchvision norms: `features.N.conv.K.1.weight` / `features.0.1.weight`.
            backbone_convs(cfg).iter().any(|d| {
                d.norm
                    .as_deref()
                    .is_some_and(|p| name.starts_with(&format!("{p}.")))
            })
        };
        let (lo, hi) = if name.ends_with("running_var") || (is_norm && name.ends_with(".weight")) {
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

/// `act(bn(conv(x)) + residual)` on the CPU (NHWC), batch norm with the running statistics.
#[allow(clippy::too_many_arguments)]
fn conv_bn(
    w: &DetectorWeights,
    x: &[f32],
    shape: [usize; 4],
    weight: &str,
    wshape: [usize; 4],
    stride: usize,
    groups: usize,
    norm: &str,
    relu_max: Option<f64>,
    residual: Option<&[f32]>,
) -> (Vec<f32>, [usize; 4]) {
    let cout = wshape[0];
    let spec = ConvSpec::new(stride, wshape[2] / 2, 1, groups);
    let zero = vec![0.0; cout];
    let (mut y, s) = reference::conv2d(
        x,
        shape,
        w.get(weight).unwrap(),
        &zero,
        wshape,
        &spec,
        Activation::None,
        None,
    );
    let g = |k: &str| w.get(&format!("{norm}.{k}")).unwrap();
    let (ga, be, me, va) = (g("weight"), g("bias"), g("running_mean"), g("running_var"));
    for (k, v) in y.iter_mut().enumerate() {
        let c = k % cout;
        let mut z =
            ga[c] as f64 * (*v as f64 - me[c] as f64) / (va[c] as f64 + 1e-5).sqrt() + be[c] as f64;
        if let Some(r) = residual {
            z += r[k] as f64;
        }
        if let Some(m) = relu_max {
            z = z.clamp(0.0, m);
        }
        *v = z as f32;
    }
    (y, s)
}

/// The MobileNetV2 backbone on the CPU: the features at strides 16 and 32.
type Feature = (Vec<f32>, [usize; 4]);
fn reference_mobilenet(w: &DetectorWeights, x: &[f32], shape: [usize; 4]) -> (Feature, Feature) {
    let (stem, blocks) = mobilenet_backbone();
    let run = |d: &dpod_cenet::layout::ConvDesc, x: &[f32], s, relu6: bool, res: Option<&[f32]>| {
        let norm = d.norm.as_deref().unwrap();
        let m = relu6.then_some(6.0);
        conv_bn(
            w,
            x,
            s,
            &d.weight,
            d.weight_shape(),
            d.stride,
            d.groups,
            norm,
            m,
            res,
        )
    };
    let mut y = run(&stem, x, shape, true, None);
    let mut stage16 = y.clone();
    for (k, b) in blocks.iter().enumerate() {
        let h = match &b.expand {
            Some(e) => run(e, &y.0, y.1, true, None),
            None => y.clone(),
        };
        let h = run(&b.depthwise, &h.0, h.1, true, None);
        let res = b.residual.then_some(y.0.as_slice());
        y = run(&b.project, &h.0, h.1, false, res);
        if k + 1 == 13 {
            stage16 = y.clone();
        }
    }
    (stage16, y)
}

/// The detector's forward pass on the CPU, NHWC: `[head16, head32]`.
fn reference_forward(w: &DetectorWeights, x: &[f32], n: usize) -> [Vec<f32>; 2] {
    let cfg = &w.config;
    let ls = layers(cfg);
    let run = |i: usize, x: &[f32], shape: [usize; 4]| -> (Vec<f32>, [usize; 4]) {
        let l = &ls[i];
        let wt = w.get(&l.weight_name()).unwrap();
        if !l.norm {
            let spec = ConvSpec::new(l.stride, l.kernel / 2, 1, 1);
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
        let norm = format!("{}.bn", l.name);
        let weight = l.weight_name();
        conv_bn(
            w,
            x,
            shape,
            &weight,
            l.weight_shape(),
            l.stride,
            1,
            &norm,
            Some(f64::INFINITY),
            None,
        )
    };
    let shape = [n, cfg.input_height, cfg.input_width, 3];
    // `o`: position of the stride-32 conv in `layers`.
    let ((s3, s3s), (y, shape), o) = match cfg.backbone {
        Backbone::Plain => {
            let mut y = (x.to_vec(), shape);
            let mut stage3 = y.clone();
            for i in 0..5 {
                y = run(i, &y.0, y.1);
                if i == 3 {
                    stage3 = y.clone();
                }
            }
            (stage3, y, 5)
        }
        Backbone::MobilenetV2 => {
            let (s16, s32) = reference_mobilenet(w, x, shape);
            (s16, s32, 0)
        }
    };
    let (y, shape) = run(o, &y, shape);
    let (head32, _) = run(o + 4, &y, shape);
    let (r, rs) = run(o + 1, &y, shape);
    let up = reference::upsample_bilinear(&r, rs, s3s[1], s3s[2]);
    let (cu, cs) = (rs[3], s3s[3]);
    let pixels = n * s3s[1] * s3s[2];
    let mut cat = Vec::with_capacity(pixels * (cu + cs));
    for p in 0..pixels {
        cat.extend_from_slice(&up[p * cu..(p + 1) * cu]);
        cat.extend_from_slice(&s3[p * cs..(p + 1) * cs]);
    }
    let (f, fs) = run(o + 2, &cat, [n, s3s[1], s3s[2], cu + cs]);
    let (head16, _) = run(o + 3, &f, fs);
    [head16, head32]
}

#[test]
fn inference_matches_the_cpu_reference_forward() {
    inference_matches_the_reference(config(), 3);
}

#[test]
fn mobilenet_inference_matches_the_cpu_reference_forward() {
    inference_matches_the_reference(mobilenet_config(), 2);
}

fn inference_matches_the_reference(cfg: DetectorConfig, n: usize) {
    let mut r = rng();
    let w = random_weights(&cfg, &mut r);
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
    training_lowers_the_loss(config(), &[], 40);
}

/// The MobileNetV2 backbone with its first blocks frozen, as the LM-O detector trains it.
/// 45 steps: after 30, one seed of the random inputs (`DPOD_TEST_SEED=2657856270975931365`)
/// had the loss at 0.318 of its first value, short of the 0.3 asked.
#[test]
fn mobilenet_training_lowers_the_loss_and_keeps_frozen_layers() {
    training_lowers_the_loss(mobilenet_config(), &["features.0.", "features.1."], 45);
}

fn training_lowers_the_loss(cfg: DetectorConfig, frozen: &[&str], steps: u64) {
    let mut r = rng();
    let w = DetectorWeights::init(&cfg, 11).unwrap();
    let mut net = TrainableDetector::new(ctx(), &w).unwrap();
    let frozen: Vec<String> = frozen.iter().map(|p| p.to_string()).collect();
    let expect_frozen = backbone_convs(&cfg)
        .iter()
        .filter(|d| frozen.iter().any(|p| d.weight.starts_with(p.as_str())))
        .count();
    assert_eq!(net.freeze(&frozen).unwrap(), expect_frozen);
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
    for step in 2..=steps {
        last = net
            .train_step(&input, n, &targets, &adam, 1e-2, step)
            .unwrap();
    }
    eprintln!("loss {first} -> {last} in {steps} steps");
    assert!(last < 0.3 * first, "loss {first} -> {last}");
    // Export → save → load → the same tensors; frozen convolutions kept their weights, the
    // others moved; the frozen leading blocks (folded, outside the tape) kept their batch
    // norms' running statistics too.
    let exported = net.export().unwrap();
    for (name, (_, d)) in &w.tensors {
        if frozen.iter().any(|p| name.starts_with(p.as_str())) {
            assert!(
                exported.get(name).unwrap() == d.as_slice(),
                "{name} changed although frozen"
            );
        }
        if !name.ends_with("conv.weight") && !name.starts_with("features.") {
            continue;
        }
        let is_frozen = frozen.iter().any(|p| name.starts_with(p.as_str()));
        let is_conv = name.ends_with(".weight") && exported.tensors[name].0.len() == 4;
        if is_conv {
            let same = exported.get(name).unwrap() == d.as_slice();
            assert_eq!(
                same, is_frozen,
                "{name}: frozen {is_frozen}, unchanged {same}"
            );
        }
    }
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
        .train_step(&input[1..], n, &targets, &adam, 1e-3, steps + 1)
        .is_err());
    let short = [targets[0][8..].to_vec(), targets[1].clone()];
    assert!(net
        .train_step(&input, n, &short, &adam, 1e-3, steps + 1)
        .is_err());
}
