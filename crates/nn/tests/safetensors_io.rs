//! safetensors IO on the shared pretrained MobileNetV2, and its whole `features` network run as
//! one GPU submission (BN folded into the convs) against a CPU reference with explicit BN.
use std::path::PathBuf;

use dpod_gpu::GpuContext;
use dpod_nn::io::{save, TensorFile};
use dpod_nn::{
    fold_batch_norm, reference, Activation, Conv2d, ConvSpec, NnError, Recorder, Tensor,
};
use rand::{Rng, SeedableRng};

fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var("DPOD_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data"))
        });
    let file = dir.join("pretrained/mobilenetv2_features.safetensors");
    if file.exists() {
        return Some(file);
    }
    if std::env::var("DPOD_REQUIRE_DATA").is_ok_and(|v| v == "1") {
        panic!("{} is missing and DPOD_REQUIRE_DATA=1", file.display());
    }
    println!("SKIPPED (no data)");
    None
}

#[test]
fn reads_mobilenet_tensors_and_names_missing_ones() {
    let Some(path) = data_dir() else { return };
    let f = TensorFile::load(&path).unwrap();
    assert_eq!(f.shape("features.0.0.weight").unwrap(), &[32, 3, 3, 3]);
    assert_eq!(
        f.get_shaped("features.18.1.running_var", &[1280])
            .unwrap()
            .len(),
        1280
    );
    let params: usize = f
        .names()
        .filter(|n| !n.contains("running") && !n.contains("num_batches"))
        .map(|n| f.shape(n).unwrap().iter().product::<usize>())
        .sum();
    assert!(
        (2_200_000..2_300_000).contains(&params),
        "{params} parameters"
    );
    let e = f.get("features.99.weight").unwrap_err().to_string();
    assert!(
        e.contains("features.99.weight") && e.contains("mobilenetv2_features"),
        "{e}"
    );
    let e = f
        .get_shaped("features.0.0.weight", &[32, 3, 3])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("features.0.0.weight") && e.contains("[32, 3, 3, 3]"),
        "{e}"
    );
}

#[test]
fn save_and_load_round_trip() {
    let dir = std::env::temp_dir().join(format!("dpod-nn-st-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("t.safetensors");
    let a: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
    save(&path, &[("a.weight", &[2, 3, 4], &a), ("b", &[1], &[7.5])]).unwrap();
    let f = TensorFile::load(&path).unwrap();
    assert_eq!(f.get("a.weight").unwrap(), (&[2usize, 3, 4][..], &a[..]));
    assert_eq!(f.get_shaped("b", &[1]).unwrap(), &[7.5]);
    assert!(matches!(
        save(&path, &[("bad", &[5], &a)]),
        Err(NnError::Tensor { .. })
    ));
    assert!(matches!(
        TensorFile::load(dir.join("none.safetensors")),
        Err(NnError::Io { .. })
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// One conv + BN of the checkpoint: OIHW weight, shape and BN parameters.
struct ConvBn {
    w: Vec<f32>,
    shape: [usize; 4],
    bn: [Vec<f32>; 4],
}

fn conv_bn(f: &TensorFile, conv: &str, bn: &str) -> ConvBn {
    let (s, w) = f.get(&format!("{conv}.weight")).unwrap();
    let g = |n: &str| f.get(&format!("{bn}.{n}")).unwrap().1.to_vec();
    ConvBn {
        w: w.to_vec(),
        shape: [s[0], s[1], s[2], s[3]],
        bn: [g("weight"), g("bias"), g("running_mean"), g("running_var")],
    }
}

/// CPU: conv without bias, explicit batch norm (eps 1e-5), activation, residual.
fn cpu_layer(
    x: &[f32],
    shape: [usize; 4],
    l: &ConvBn,
    spec: &ConvSpec,
    act: Activation,
    res: Option<&[f32]>,
) -> (Vec<f32>, [usize; 4]) {
    let zero = vec![0.0; l.shape[0]];
    let (y, s) = reference::conv2d(x, shape, &l.w, &zero, l.shape, spec, Activation::None, None);
    let c = s[3];
    let [g, b, m, v] = &l.bn;
    let out = y
        .iter()
        .enumerate()
        .map(|(i, &z)| {
            let o = i % c;
            let bn =
                (z as f64 - m[o] as f64) / (v[o] as f64 + 1e-5).sqrt() * g[o] as f64 + b[o] as f64;
            let r = res.map_or(0.0, |r| r[i] as f64);
            act.apply(bn + r) as f32
        })
        .collect();
    (out, s)
}

#[test]
fn mobilenet_v2_features_in_one_submission_match_cpu() {
    let Some(path) = data_dir() else { return };
    let f = TensorFile::load(&path).unwrap();
    let ctx = GpuContext::shared().expect("a GPU adapter");
    // (block, stride) of torchvision's inverted residuals 1..=17.
    let strides = [1, 2, 1, 2, 1, 1, 2, 1, 1, 1, 1, 1, 1, 2, 1, 1, 1];
    // Layers: (ConvBn, spec, activation, residual source?) in order.
    let mut layers: Vec<(ConvBn, ConvSpec, Activation, bool, bool)> = Vec::new();
    // (conv, spec, act, saves block input, adds it)
    layers.push((
        conv_bn(&f, "features.0.0", "features.0.1"),
        ConvSpec::new(2, 1, 1, 1),
        Activation::Relu6,
        false,
        false,
    ));
    for (i, &s) in strides.iter().enumerate() {
        let b = i + 1;
        let p = format!("features.{b}.conv");
        let mut convs = Vec::new();
        if b == 1 {
            convs.push((
                conv_bn(&f, &format!("{p}.0.0"), &format!("{p}.0.1")),
                s,
                Activation::Relu6,
            ));
            convs.push((
                conv_bn(&f, &format!("{p}.1"), &format!("{p}.2")),
                1,
                Activation::None,
            ));
        } else {
            convs.push((
                conv_bn(&f, &format!("{p}.0.0"), &format!("{p}.0.1")),
                1,
                Activation::Relu6,
            ));
            convs.push((
                conv_bn(&f, &format!("{p}.1.0"), &format!("{p}.1.1")),
                s,
                Activation::Relu6,
            ));
            convs.push((
                conv_bn(&f, &format!("{p}.2"), &format!("{p}.3")),
                1,
                Activation::None,
            ));
        }
        let cin = convs[0].0.shape[1];
        let cout = convs.last().unwrap().0.shape[0];
        let residual = s == 1 && cin == cout;
        let last = convs.len() - 1;
        for (j, (l, stride, act)) in convs.into_iter().enumerate() {
            let groups = if l.shape[1] == 1 { l.shape[0] } else { 1 };
            let spec = ConvSpec::new(stride, l.shape[2] / 2, 1, groups);
            layers.push((l, spec, act, residual && j == 0, residual && j == last));
        }
    }
    layers.push((
        conv_bn(&f, "features.18.0", "features.18.1"),
        ConvSpec::new(1, 0, 1, 1),
        Activation::Relu6,
        false,
        false,
    ));

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(rand::rng().random());
    let shape = [2, 35, 29, 3];
    let x: Vec<f32> = (0..shape.iter().product::<usize>())
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();

    // GPU: BN folded, one batch.
    let gpu_layers: Vec<Conv2d> = layers
        .iter()
        .map(|(l, spec, ..)| {
            let [g, b, m, v] = &l.bn;
            let (w, bias) = fold_batch_norm(&l.w, None, g, b, m, v, 1e-5);
            Conv2d::with_spec(&ctx, &w, Some(&bias), l.shape, *spec).unwrap()
        })
        .collect();
    let mut rec = Recorder::new(ctx.clone()).unwrap();
    let mut outputs = Vec::new();
    for pass in 0..2 {
        // Pass 0: dense layers with uniform-window weights; pass 1: storage weights.
        rec.set_uniform_weights_min_pixels(if pass == 0 { 0 } else { usize::MAX });
        rec.begin();
        let mut b = ctx.batch("mobilenet");
        let mut t = Tensor::from_nhwc(&ctx, "input", &x, shape).unwrap();
        let mut saved: Option<Tensor> = None;
        for (layer, (_, _, act, save_in, add)) in gpu_layers.iter().zip(&layers) {
            let res = if *add { saved.take() } else { None };
            let y = rec.conv2d(&mut b, &t, layer, *act, res.as_ref()).unwrap();
            if let Some(r) = res {
                rec.release(r);
            }
            if *save_in {
                saved = Some(t);
            } else {
                // Exercises slot reuse within the pass (the input tensor is not pooled).
                rec.release(t);
            }
            t = y;
        }
        assert!(b.dispatch_count() >= layers.len(), "pass {pass}");
        b.submit();
        outputs.push((t.read_nhwc(&ctx).unwrap(), t.shape()));
    }
    // CPU reference.
    let (mut cx, mut cs) = (x.clone(), shape);
    let mut saved: Option<Vec<f32>> = None;
    for (l, spec, act, save_in, add) in &layers {
        let res = if *add { saved.take() } else { None };
        let (y, s) = cpu_layer(&cx, cs, l, spec, *act, res.as_deref());
        if *save_in {
            saved = Some(cx);
        }
        cx = y;
        cs = s;
    }
    assert_eq!(cs, [2, 2, 1, 1280]);
    for (got, s) in &outputs {
        assert_eq!(*s, cs);
        let scale = cx.iter().fold(0.0f32, |a, v| a.max(v.abs())).max(1.0);
        for (i, (g, w)) in got.iter().zip(&cx).enumerate() {
            assert!(
                (g - w).abs() <= 2e-3 * scale,
                "element {i}: gpu {g} vs cpu {w} (scale {scale})"
            );
        }
    }
}

#[test]
fn from_bytes_matches_load_and_names_the_file() {
    let dir = std::env::temp_dir().join(format!("dpod-nn-from-bytes-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("two.safetensors");
    save(
        &p,
        &[("a", &[2, 2], &[1.0, 2.0, 3.0, 4.0]), ("b", &[1], &[5.0])],
    )
    .unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let f = TensorFile::from_bytes(&bytes, "mem.safetensors").unwrap();
    assert_eq!(
        f.get("a").unwrap(),
        (&[2usize, 2][..], &[1.0f32, 2.0, 3.0, 4.0][..])
    );
    assert_eq!(
        f.names().collect::<Vec<_>>(),
        TensorFile::load(&p).unwrap().names().collect::<Vec<_>>()
    );
    for cut in [0, 7, 8, bytes.len() / 2, bytes.len() - 1] {
        let e = TensorFile::from_bytes(&bytes[..cut], "cut.safetensors")
            .err()
            .expect("truncated");
        assert!(e.to_string().contains("cut.safetensors"), "{e}");
    }
    let _ = std::fs::remove_dir_all(dir);
}
