//! Config and weight-file handling: torchvision layouts, deterministic init, safetensors round
//! trip with the config in the metadata, errors naming the offending tensor, CENet outputs.
use std::path::PathBuf;
use std::sync::Arc;

use dpod_cenet::{
    from_bf16, to_bf16, Cenet, CenetConfig, CenetWeights, EncoderKind, InitMode, NetError,
    NormKind, Storage, CONFIG_METADATA_KEY,
};
use dpod_gpu::GpuContext;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpod-cenet-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn ctx() -> Arc<GpuContext> {
    GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required for this test")
}

/// Learnable encoder parameters (no running stats, no decoder / heads).
fn encoder_params(w: &CenetWeights) -> usize {
    w.tensors
        .iter()
        .filter(|(n, _)| {
            !(n.starts_with("decoder.") || n.starts_with("head.") || n.contains("running_"))
        })
        .map(|(_, (_, d))| d.len())
        .sum()
}

#[test]
fn torchvision_layouts() {
    // torchvision resnet18 / resnet34 have 11,689,512 / 21,797,672 parameters with the
    // 513,000 of `fc`; mobilenet_v2 has 3,504,872 with the 1,281,000 of its classifier.
    let r18 = CenetWeights::init(
        &CenetConfig::rgb(EncoderKind::Resnet18),
        0,
        InitMode::Kaiming,
    )
    .unwrap();
    assert_eq!(encoder_params(&r18), 11_689_512 - 513_000);
    let r34 = CenetWeights::init(
        &CenetConfig::rgb(EncoderKind::Resnet34),
        0,
        InitMode::Kaiming,
    )
    .unwrap();
    assert_eq!(encoder_params(&r34), 21_797_672 - 513_000);
    let mb = CenetWeights::init(
        &CenetConfig::rgb(EncoderKind::MobilenetV2),
        0,
        InitMode::Kaiming,
    )
    .unwrap();
    assert_eq!(encoder_params(&mb), 3_504_872 - 1_281_000);
    for name in [
        "conv1.weight",
        "bn1.running_var",
        "layer2.0.downsample.0.weight",
        "layer4.1.bn2.bias",
    ] {
        assert!(r18.tensors.contains_key(name), "{name}");
    }
    assert_eq!(
        r34.get("layer3.5.conv2.weight").unwrap().0,
        &[256, 256, 3, 3]
    );
    assert_eq!(
        mb.get("features.3.conv.1.0.weight").unwrap().0,
        &[144, 1, 3, 3]
    );
    assert_eq!(
        mb.get("features.1.conv.1.weight").unwrap().0,
        &[16, 32, 1, 1]
    );
    assert_eq!(
        mb.get("features.18.0.weight").unwrap().0,
        &[1280, 320, 1, 1]
    );
    assert_eq!(
        mb.get("decoder.u.0.conv.weight").unwrap().0,
        &[256, 1280 + 96, 3, 3]
    );
    assert_eq!(mb.get("head.w.weight").unwrap().0, &[256, 32, 1, 1]);
    // Instance norm: affine parameters only; depth input: one channel.
    let d = CenetWeights::init(
        &CenetConfig::depth(EncoderKind::Resnet18),
        0,
        InitMode::Kaiming,
    )
    .unwrap();
    assert_eq!(d.get("conv1.weight").unwrap().0, &[64, 1, 7, 7]);
    assert!(d.get("bn1.weight").is_ok() && d.get("bn1.running_mean").is_err());
}

#[test]
fn init_is_deterministic_and_kaiming() {
    let cfg = CenetConfig::small(EncoderKind::Resnet18, 0.25, 64, 16);
    let a = CenetWeights::init(&cfg, 7, InitMode::Kaiming).unwrap();
    let b = CenetWeights::init(&cfg, 7, InitMode::Kaiming).unwrap();
    let c = CenetWeights::init(&cfg, 8, InitMode::Kaiming).unwrap();
    assert_eq!(a.tensors, b.tensors);
    assert_ne!(a.tensors, c.tensors);
    let (shape, w) = a.get("layer1.0.conv1.weight").unwrap();
    let fan_in = (shape[1] * 9) as f64;
    let var = w.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / w.len() as f64;
    assert!(
        (var * fan_in / 2.0 - 1.0).abs() < 0.15,
        "Kaiming variance {var}"
    );
    assert!(a.get("bn1.weight").unwrap().1.iter().all(|&v| v == 1.0));
    assert!(a.get("head.u.bias").unwrap().1.iter().all(|&v| v == 0.0));
}

#[test]
fn safetensors_round_trip_with_config() {
    let mut cfg = CenetConfig::small(EncoderKind::MobilenetV2, 0.5, 64, 16);
    cfg.norm = NormKind::Instance;
    cfg.in_channels = 1;
    let w = CenetWeights::init(&cfg, 3, InitMode::Random).unwrap();
    let p = tmp("round_trip.safetensors");
    w.save(&p).unwrap();
    let back = CenetWeights::load(&p).unwrap();
    assert_eq!(back.config, cfg);
    assert_eq!(back.tensors, w.tensors);
    // The config is plain JSON in __metadata__.
    let bytes = std::fs::read(&p).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let json = header["__metadata__"][CONFIG_METADATA_KEY]
        .as_str()
        .unwrap();
    assert_eq!(CenetConfig::from_json(json).unwrap(), cfg);
}

#[test]
fn mismatched_files_name_the_tensor() {
    let cfg = CenetConfig::small(EncoderKind::Resnet18, 0.25, 64, 16);
    let w = CenetWeights::init(&cfg, 3, InitMode::Kaiming).unwrap();
    let p = tmp("mismatch.safetensors");
    w.save(&p).unwrap();
    let err = |e: NetError| e.to_string();
    // Other bins: the heads' shapes differ.
    let mut other = cfg.clone();
    other.bins = 32;
    let e = err(CenetWeights::load_with_config(&p, &other).unwrap_err());
    assert!(e.contains("head.u.weight") && e.contains("shape"), "{e}");
    // Other encoder: its first tensor is missing.
    other = cfg.clone();
    other.encoder = EncoderKind::Resnet34;
    let e = err(CenetWeights::load_with_config(&p, &other).unwrap_err());
    assert!(
        e.contains("layer1.2.conv1.weight") && e.contains("missing"),
        "{e}"
    );
    // Extra tensor.
    let mut extra = w.clone();
    extra
        .tensors
        .insert("decoder.extra.weight".into(), (vec![1], vec![0.0]));
    extra.save(&p).unwrap();
    let e = err(CenetWeights::load(&p).unwrap_err());
    assert!(e.contains("decoder.extra.weight"), "{e}");
    // A pretrained MobileNetV2 file into a ResNet config names what is missing.
    let e = err(CenetWeights::init(&cfg, 0, InitMode::Kaiming)
        .unwrap()
        .load_encoder(&p)
        .map(|_| ())
        .unwrap_err());
    assert!(e.contains("decoder.extra.weight"), "{e}");
}

#[test]
fn forward_outputs_are_consistent() {
    let cfg = CenetConfig::small(EncoderKind::Resnet18, 0.25, 64, 16);
    let w = CenetWeights::init(&cfg, 5, InitMode::Random).unwrap();
    let mut net = Cenet::new(ctx(), &w).unwrap();
    net.set_poison(Some(f32::NAN));
    let n = 3;
    let s = cfg.input_size;
    let x: Vec<f32> = (0..n * 3 * s * s)
        .map(|i| ((i as f32) * 0.013).sin())
        .collect();
    let out = net.forward(&x, n).unwrap();
    let logits = net.forward_logits(&x, n).unwrap();
    assert_eq!(out.mask_prob.len(), n * s * s);
    for i in 0..n {
        let nocs = out.nocs(i, true);
        let plain = out.nocs(i, false);
        let conf = out.confidence(i);
        let crop = out.crop(i);
        assert_eq!(crop.mask_prob.len(), s * s);
        for p in 0..s * s {
            let q = i * s * s + p;
            for d in 0..3 {
                assert!((0.0..=1.0).contains(&nocs[p][d]));
                let b = out.bin[d][q] as f32;
                assert!((plain[p][d] - (b + 0.5) / 16.0).abs() < 1e-6);
                assert!((nocs[p][d] - plain[p][d]).abs() <= 0.5 / 16.0 + 1e-6);
                // The fused head's argmax is the logits' argmax (up to near ties).
                let lg = |c: usize| logits.uvw[d][((i * 16 + c) * s + p / s) * s + p % s];
                let best = (0..16).map(lg).fold(f32::MIN, f32::max);
                assert!(lg(out.bin[d][q] as usize) >= best - 1e-4);
            }
            assert!((0.0..=1.0).contains(&conf[p]) && (0.0..=1.0).contains(&out.mask_prob[q]));
        }
    }
    // Each crop of a batch equals the crop run alone.
    let one = net.forward(&x[s * s * 3..2 * s * s * 3], 1).unwrap();
    for p in 0..s * s {
        assert!((one.mask_prob[p] - out.mask_prob[s * s + p]).abs() < 1e-5);
    }
}

#[test]
fn forward_in_chunks_equals_one_submission() {
    let cfg = CenetConfig::small(EncoderKind::Resnet18, 0.25, 64, 16);
    let w = CenetWeights::init(&cfg, 8, InitMode::Random).unwrap();
    let mut net = Cenet::new(ctx(), &w).unwrap();
    let (n, s) = (5, cfg.input_size);
    let x: Vec<f32> = (0..n * 3 * s * s)
        .map(|i| ((i as f32) * 0.007).cos())
        .collect();
    // The default learns the chunk size from a first one-crop pass; 64x64 crops of this small
    // network all fit one binding, so the rest go in one submission.
    let whole = net.forward(&x, n).unwrap();
    net.set_max_chunk(Some(2));
    let chunked = net.forward(&x, n).unwrap();
    assert_eq!(chunked.n, n);
    assert_eq!(chunked.mask_prob.len(), whole.mask_prob.len());
    for (a, b) in chunked.mask_prob.iter().zip(&whole.mask_prob) {
        assert!((a - b).abs() < 1e-5);
    }
    for d in 0..3 {
        assert_eq!(chunked.bin[d].len(), n * s * s);
        let same = chunked.bin[d]
            .iter()
            .zip(&whole.bin[d])
            .filter(|(a, b)| a == b)
            .count();
        // Argmax agrees except at near-ties between bins.
        assert!(
            same as f64 >= 0.999 * (n * s * s) as f64,
            "axis {d}: {same}"
        );
    }
}

/// Several networks in one submission ([`Cenet::forward_together`], as `dpod estimate` runs an
/// image's objects) give each network's own [`Cenet::forward`] outputs, bit for bit: a
/// MobileNetV2 and a ResNet of different sizes, one crop and three crops, poisoned outputs.
#[test]
fn networks_together_equal_each_alone() {
    let cfgs = [
        CenetConfig::small(EncoderKind::MobilenetV2, 0.5, 64, 32),
        CenetConfig::small(EncoderKind::Resnet18, 0.25, 64, 16),
        CenetConfig::small(EncoderKind::MobilenetV2, 0.5, 64, 32),
    ];
    let crops = [1usize, 3, 1];
    let mut nets: Vec<Cenet> = cfgs
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let w = CenetWeights::init(c, 20 + i as u64, InitMode::Random).unwrap();
            let mut net = Cenet::new(ctx(), &w).unwrap();
            net.set_poison(Some(f32::NAN));
            net
        })
        .collect();
    let inputs: Vec<Vec<f32>> = cfgs
        .iter()
        .zip(crops)
        .enumerate()
        .map(|(k, (c, n))| {
            (0..n * 3 * c.input_size * c.input_size)
                .map(|i| ((i as f32) * 0.011 + k as f32).sin())
                .collect()
        })
        .collect();
    let alone: Vec<_> = nets
        .iter_mut()
        .zip(&inputs)
        .zip(crops)
        .map(|((net, x), n)| net.forward(x, n).unwrap())
        .collect();
    // Twice: the second time from the recorders' reused buffers.
    for _ in 0..2 {
        let mut jobs: Vec<(&mut Cenet, &[f32], usize)> = nets
            .iter_mut()
            .zip(&inputs)
            .zip(crops)
            .map(|((net, x), n)| (net, x.as_slice(), n))
            .collect();
        let together = Cenet::forward_together(&mut jobs).unwrap();
        assert_eq!(together.len(), alone.len());
        for (t, a) in together.iter().zip(&alone) {
            assert_eq!(t.n, a.n);
            assert_eq!(t.mask_prob, a.mask_prob);
            assert_eq!(t.bin, a.bin);
            assert_eq!(t.bin_prob, a.bin_prob);
            assert_eq!(t.neighbours, a.neighbours);
            assert!(t.mask_prob.iter().all(|v| v.is_finite()));
        }
    }
}

#[test]
fn bf16_rounds_to_nearest_even_and_keeps_nan() {
    assert_eq!(to_bf16(1.0), 0x3F80);
    assert_eq!(from_bf16(0x3F80), 1.0);
    // 1 + 2⁻⁸ lies halfway between 1 and 1 + 2⁻⁷: to the even neighbour, 1.
    assert_eq!(to_bf16(1.0 + 2f32.powi(-8)), 0x3F80);
    // 1 + 3·2⁻⁸ lies halfway between 1 + 2⁻⁷ (odd) and 1 + 2⁻⁶ (even).
    assert_eq!(to_bf16(1.0 + 3.0 * 2f32.powi(-8)), 0x3F82);
    // Just above halfway rounds up.
    assert_eq!(to_bf16(1.0 + 2f32.powi(-8) + 2f32.powi(-20)), 0x3F81);
    assert_eq!(to_bf16(-2.5), 0xC020);
    assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
    assert_eq!(from_bf16(to_bf16(f32::INFINITY)), f32::INFINITY);
}

#[test]
fn bf16_files_load_within_half_a_unit_of_the_f32_weights() {
    let cfg = CenetConfig::small(EncoderKind::MobilenetV2, 0.5, 64, 16);
    let w = CenetWeights::init(&cfg, 5, InitMode::Random).unwrap();
    let (p32, p16) = (tmp("f32.safetensors"), tmp("bf16.safetensors"));
    w.save(&p32).unwrap();
    w.save_as(&p16, Storage::Bf16).unwrap();
    let (n32, n16) = (
        std::fs::metadata(&p32).unwrap().len(),
        std::fs::metadata(&p16).unwrap().len(),
    );
    assert!(n16 * 10 < n32 * 6, "bf16 file {n16} bytes, f32 {n32}");
    let back = CenetWeights::load(&p16).unwrap();
    assert_eq!(back.config, cfg);
    assert_eq!(back.tensors.len(), w.tensors.len());
    for (name, (shape, data)) in &w.tensors {
        let (s, d) = back.get(name).unwrap();
        assert_eq!(s, shape.as_slice(), "{name}");
        for (a, b) in data.iter().zip(d) {
            // Half a unit in the last of bf16's 8 significand bits.
            assert!(
                (a - b).abs() <= a.abs() * 2f32.powi(-8) + f32::MIN_POSITIVE,
                "{name}: {a} stored as {b}"
            );
        }
    }
    // Converting back to f32 storage gives the bf16 values exactly.
    back.save(&p32).unwrap();
    assert_eq!(CenetWeights::load(&p32).unwrap().tensors, back.tensors);
}

#[test]
fn non_finite_weights_are_refused_naming_file_and_tensor() {
    // NaN weights made every prediction empty: 0 poses with exit 0.
    let cfg = CenetConfig::small(EncoderKind::MobilenetV2, 0.25, 64, 16);
    let mut w = CenetWeights::init(&cfg, 3, InitMode::Kaiming).unwrap();
    let name = w.tensors.keys().next().unwrap().clone();
    w.tensors.get_mut(&name).unwrap().1[2] = f32::NAN;
    let p = tmp("nan.safetensors");
    w.save(&p).unwrap();
    let e = CenetWeights::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("nan.safetensors")
            && e.contains(&format!("{name:?}"))
            && e.contains("non-finite value NaN at index 2"),
        "{e}"
    );
    w.tensors.get_mut(&name).unwrap().1[2] = f32::INFINITY;
    let p = tmp("inf.safetensors");
    w.save_as(&p, Storage::Bf16).unwrap();
    let e = CenetWeights::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("inf.safetensors") && e.contains("inf at index 2"),
        "{e}"
    );
    let e = CenetWeights::load_with_config(&p, &cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains(&format!("{name:?}")), "{e}");
}
