//! The losses (softmax cross-entropy, Dice, YOLO-style detection) and Adam: the f64 references against central finite
//! differences, and the kernels against the references on fresh random data (odd pixel counts,
//! batch > 1, zero weights, NaN-poisoned outputs).
use std::sync::Arc;

use dpod_gpu::{GpuBuffer, GpuContext};
use dpod_nn::grad_reference::{loss as rl, optim as ro};
use dpod_nn::{AdamConfig, AdamState, NnError, Recorder, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ctx() -> Arc<GpuContext> {
    dpod_gpu::testing::test_context()
}

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(dpod_gpu::testing::test_seed())
}

fn rand_vec(r: &mut ChaCha8Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| r.random_range(-scale..scale)).collect()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn recorder(ctx: &Arc<GpuContext>) -> Recorder {
    let mut rec = Recorder::new(ctx.clone()).unwrap();
    rec.set_poison(Some(f32::NAN));
    rec
}

/// `|got - want| <= atol + rtol * |want|` element by element.
#[track_caller]
fn assert_close(got: &[f32], want: &[f64], atol: f64, rtol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= atol + rtol * w.abs(),
            "{what}: element {i} of {}: gpu {g} vs reference {w}",
            got.len()
        );
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |a, b| a.max(b.abs()))
}

/// Central differences of `f` at `x`, one coordinate at a time.
fn finite_diff(x: &[f64], h: f64, f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut xp = x.to_vec();
    (0..x.len())
        .map(|i| {
            xp[i] = x[i] + h;
            let fp = f(&xp);
            xp[i] = x[i] - h;
            let fm = f(&xp);
            xp[i] = x[i];
            (fp - fm) / (2.0 * h)
        })
        .collect()
}

#[track_caller]
fn assert_fd(grad: &[f64], fd: &[f64], what: &str) {
    assert_eq!(grad.len(), fd.len());
    for (i, (g, d)) in grad.iter().zip(fd).enumerate() {
        assert!(
            (g - d).abs() <= 1e-7 + 1e-6 * d.abs(),
            "{what}: element {i}: analytic {g} vs finite difference {d}"
        );
    }
}

#[test]
fn cross_entropy_reference_matches_finite_differences() {
    let mut r = rng();
    for k in [1, 2, 5] {
        let m = 7;
        let z = f64s(&rand_vec(&mut r, m * k, 3.0));
        // One target out of range (clamped), one weight 0.
        let mut target: Vec<u32> = (0..m).map(|_| r.random_range(0..k as u32)).collect();
        target[3] = k as u32 + 4;
        let mut weight = f64s(&rand_vec(&mut r, m, 2.0));
        weight[1] = 0.0;
        let (loss, grad) = rl::cross_entropy(&z, k, &target, &weight);
        assert_eq!(loss[1], 0.0);
        assert!(grad[k..2 * k].iter().all(|&g| g == 0.0));
        let fd = finite_diff(&z, 1e-5, |zz| {
            rl::cross_entropy(zz, k, &target, &weight).0.iter().sum()
        });
        assert_fd(&grad, &fd, &format!("cross-entropy k {k}"));
    }
    // Stable for large logits, equal to the direct formula for small ones.
    let (l, _) = rl::cross_entropy(&[1000.0, 0.0], 2, &[1], &[1.0]);
    assert!((l[0] - 1000.0).abs() < 1e-9, "{l:?}");
    let (l, _) = rl::cross_entropy(&[0.3, -0.2, 0.5], 3, &[0], &[2.0]);
    let direct = -2.0 * (0.3f64.exp() / (0.3f64.exp() + (-0.2f64).exp() + 0.5f64.exp())).ln();
    assert!((l[0] - direct).abs() < 1e-12);
}

#[test]
fn dice_reference_matches_finite_differences() {
    let mut r = rng();
    for (n, hw, scale, smooth) in [(1, 5, 1.0, 1.0), (3, 7, 2.5, 0.5), (2, 4, 0.7, 1e-3)] {
        let z = f64s(&rand_vec(&mut r, n * hw * 2, 3.0));
        let mut g: Vec<f64> = (0..n * hw).map(|_| r.random_range(0.0..1.0)).collect();
        g[0] = 0.0;
        g[n * hw - 1] = 1.0;
        let grad = rl::dice_backward(&z, n, &g, scale, smooth);
        let fd = finite_diff(&z, 1e-5, |zz| {
            rl::dice_forward(zz, n, &g, scale, smooth)
                .iter()
                .sum::<f64>()
                / n as f64
        });
        assert_fd(&grad, &fd, &format!("dice n {n} hw {hw}"));
    }
    // A perfect, confident prediction has (almost) zero loss; the opposite almost `scale`.
    let z = [-20.0, 20.0, 20.0, -20.0];
    let l = rl::dice_forward(&z, 1, &[1.0, 0.0], 3.0, 1e-6);
    assert!(l[0].abs() < 1e-6, "{l:?}");
    let l = rl::dice_forward(&z, 1, &[0.0, 1.0], 3.0, 1e-6);
    assert!((l[0] - 3.0).abs() < 1e-5, "{l:?}");
}

#[test]
fn cross_entropy_kernel_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    for (k, n, h, w) in [
        (2, 3, 5, 7),
        (7, 2, 9, 5),
        (64, 3, 7, 5),
        (256, 2, 3, 11),
        (4, 1, 1, 1),
    ] {
        let m = n * h * w;
        let mut z = rand_vec(&mut r, m * k, 4.0);
        // A pixel with huge logits: the max shift keeps it finite.
        let big = m / 2;
        for v in &mut z[big * k..(big + 1) * k] {
            *v += 80.0;
        }
        let mut target: Vec<u32> = (0..m).map(|_| r.random_range(0..k as u32)).collect();
        target[m - 1] = k as u32 + 7; // clamped to k - 1
        let weight: Vec<f32> = (0..m)
            .map(|i| {
                if i % 3 == 0 && i != m - 1 {
                    0.0
                } else {
                    r.random_range(0.1..2.0)
                }
            })
            .collect();
        let (want_loss, want_grad) = rl::cross_entropy(&f64s(&z), k, &target, &f64s(&weight));
        let mut rec = recorder(&ctx);
        let zt = Tensor::from_nhwc(&ctx, "z", &z, [n, h, w, k]).unwrap();
        let tb = GpuBuffer::from_vec(&ctx, "t", &target).unwrap();
        let wb = GpuBuffer::from_vec(&ctx, "w", &weight).unwrap();
        let mut b = ctx.batch("ce test");
        let (dz, loss) = rec.softmax_cross_entropy(&mut b, &zt, &tb, &wb).unwrap();
        b.submit();
        assert_eq!(dz.shape(), [n, h, w, k]);
        let got_grad = dz.read_nhwc(&ctx).unwrap();
        let got_loss = loss.read(&ctx).unwrap();
        let what = format!("ce k {k} [{n}, {h}, {w}]");
        assert_close(&got_loss, &want_loss, 2e-5, 2e-5, &format!("{what} loss"));
        assert_close(&got_grad, &want_grad, 2e-6, 2e-5, &format!("{what} grad"));
        for (i, &wt) in weight.iter().enumerate() {
            if wt == 0.0 {
                assert_eq!(got_loss[i], 0.0, "{what}: loss of weight-0 pixel {i}");
                assert!(
                    got_grad[i * k..(i + 1) * k].iter().all(|&g| g == 0.0),
                    "{what}: gradient of weight-0 pixel {i}"
                );
            }
        }
    }
}

fn run_dice(
    ctx: &Arc<GpuContext>,
    rec: &mut Recorder,
    z: &[f32],
    g: &[f32],
    shape: [usize; 4],
    scale: f32,
    smooth: f32,
) -> (Vec<f32>, Vec<f32>) {
    let zt = Tensor::from_nhwc(ctx, "z", z, shape).unwrap();
    let gb = GpuBuffer::from_vec(ctx, "g", g).unwrap();
    let mut b = ctx.batch("dice test");
    let (dz, loss) = rec.dice_loss(&mut b, &zt, &gb, scale, smooth).unwrap();
    b.submit();
    assert_eq!(dz.shape(), shape);
    assert_eq!(loss.len(), shape[0]);
    (dz.read_nhwc(ctx).unwrap(), loss.read(ctx).unwrap())
}

#[test]
fn dice_kernel_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    // 1, 2 and 12 chunks of 128 pixels per image; binary and soft targets.
    for (n, h, w, scale, smooth, soft) in [
        (1, 1, 1, 1.0, 1.0, false),
        (3, 13, 17, 2.0, 1.0, false),
        (2, 37, 41, 0.5, 0.1, true),
        (4, 5, 9, 1.0, 1.0, true),
    ] {
        let hw = h * w;
        let z = rand_vec(&mut r, n * hw * 2, 4.0);
        let g: Vec<f32> = (0..n * hw)
            .map(|_| {
                if soft {
                    r.random_range(0.0..1.0)
                } else {
                    (r.random_range(0.0..1.0f32) < 0.4) as u32 as f32
                }
            })
            .collect();
        let (zd, gd) = (f64s(&z), f64s(&g));
        let (s64, sm64) = (scale as f64, smooth as f64);
        let want_loss = rl::dice_forward(&zd, n, &gd, s64, sm64);
        let want_grad = rl::dice_backward(&zd, n, &gd, s64, sm64);
        let mut rec = recorder(&ctx);
        let (got_grad, got_loss) = run_dice(&ctx, &mut rec, &z, &g, [n, h, w, 2], scale, smooth);
        let what = format!("dice [{n}, {h}, {w}] scale {scale} smooth {smooth}");
        assert_close(&got_loss, &want_loss, 1e-5, 1e-5, &format!("{what} loss"));
        let atol = 1e-4 * max_abs(&want_grad);
        assert_close(&got_grad, &want_grad, atol, 1e-4, &format!("{what} grad"));
        // Deterministic: a second run is bit for bit the same.
        let (g2, l2) = run_dice(&ctx, &mut rec, &z, &g, [n, h, w, 2], scale, smooth);
        assert_eq!(
            got_grad.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            g2.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "{what}: not deterministic"
        );
        assert_eq!(got_loss, l2, "{what}: loss not deterministic");
    }
}

#[test]
fn losses_reject_bad_shapes() {
    let ctx = ctx();
    let mut rec = recorder(&ctx);
    let z3 = Tensor::filled(&ctx, "z", [1, 2, 3, 3], 0.0).unwrap();
    let t5 = GpuBuffer::<u32>::zeros(&ctx, "t", &[5]).unwrap();
    let t6 = GpuBuffer::<u32>::zeros(&ctx, "t", &[6]).unwrap();
    let w5 = GpuBuffer::<f32>::zeros(&ctx, "w", &[5]).unwrap();
    let w6 = GpuBuffer::<f32>::zeros(&ctx, "w", &[6]).unwrap();
    let mut b = ctx.batch("bad shapes");
    let e = rec.softmax_cross_entropy(&mut b, &z3, &t5, &w6);
    assert!(matches!(e, Err(NnError::Shape(_))));
    let e = rec.softmax_cross_entropy(&mut b, &z3, &t6, &w5);
    assert!(matches!(e, Err(NnError::Shape(_))));
    let e = rec.dice_loss(&mut b, &z3, &w6, 1.0, 1.0);
    assert!(matches!(e, Err(NnError::Shape(_))), "3 channels");
    let z2 = Tensor::filled(&ctx, "z", [1, 2, 3, 2], 0.0).unwrap();
    let e = rec.dice_loss(&mut b, &z2, &w5, 1.0, 1.0);
    assert!(
        matches!(e, Err(NnError::Shape(_))),
        "5 targets for 6 pixels"
    );
    assert!(rec.dice_loss(&mut b, &z2, &w6, 1.0, 1.0).is_ok());
}

#[test]
fn adam_kernel_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    let wd = AdamConfig {
        weight_decay: 0.05,
        ..AdamConfig::default()
    };
    let odd = AdamConfig {
        beta1: 0.8,
        beta2: 0.95,
        eps: 1e-6,
        weight_decay: 0.0,
    };
    // Lengths below 4, a multiple of 4 (vec4 only) and with a scalar tail.
    for (len, cfg, warm) in [
        (1, AdamConfig::default(), false),
        (3, wd, true),
        (4, odd, false),
        (1024, wd, false),
        (1023, AdamConfig::default(), true),
        (517, odd, true),
    ] {
        let p0 = rand_vec(&mut r, len, 1.0);
        let (m0, v0) = if warm {
            let m = rand_vec(&mut r, len, 0.1);
            let v: Vec<f32> = (0..len).map(|_| r.random_range(0.0..0.01)).collect();
            (m, v)
        } else {
            (vec![0.0; len], vec![0.0; len])
        };
        let state = if warm {
            AdamState::from_vecs(&ctx, &m0, &v0).unwrap()
        } else {
            AdamState::zeros(&ctx, len).unwrap()
        };
        let param = GpuBuffer::from_vec(&ctx, "p", &p0).unwrap();
        let (mut p, mut m, mut v) = (f64s(&p0), f64s(&m0), f64s(&v0));
        let mut rec = recorder(&ctx);
        let first = if warm { 11 } else { 1 };
        for step in first..first + 6 {
            let g = rand_vec(&mut r, len, 1.0);
            let lr = 1e-3 * step as f32;
            let gb = GpuBuffer::from_vec(&ctx, "g", &g).unwrap();
            let mut b = ctx.batch("adam test");
            rec.adam_step(&mut b, &param, &gb, &state, &cfg, lr, step)
                .unwrap();
            b.submit();
            ro::adam_step(&mut p, &f64s(&g), &mut m, &mut v, &cfg, lr as f64, step);
        }
        let what = format!("adam len {len} {cfg:?} warm {warm}");
        let (gm, gv) = state.read(&ctx).unwrap();
        assert_close(&gm, &m, 1e-6, 1e-5, &format!("{what} m"));
        assert_close(&gv, &v, 1e-7, 1e-5, &format!("{what} v"));
        assert_close(
            &param.read(&ctx).unwrap(),
            &p,
            1e-5,
            1e-5,
            &format!("{what} p"),
        );
    }
}

#[test]
fn adam_first_step_moves_each_parameter_by_lr_against_its_gradient() {
    // With zero moments, step 1 is p -= lr * g / (|g| + eps) (torch.optim.Adam).
    let ctx = ctx();
    let g = [0.5f32, -2.0, 1e-3, 3.0, -0.25];
    let param = GpuBuffer::from_vec(&ctx, "p", &[0.0f32; 5]).unwrap();
    let gb = GpuBuffer::from_vec(&ctx, "g", &g).unwrap();
    let state = AdamState::zeros(&ctx, 5).unwrap();
    let mut rec = recorder(&ctx);
    let mut b = ctx.batch("adam step 1");
    rec.adam_step(&mut b, &param, &gb, &state, &AdamConfig::default(), 0.1, 1)
        .unwrap();
    b.submit();
    let got = param.read(&ctx).unwrap();
    for (p, g) in got.iter().zip(g) {
        assert!((p + 0.1 * g.signum()).abs() < 1e-5, "{got:?}");
    }
}

#[test]
fn adam_minimises_a_quadratic() {
    let ctx = ctx();
    let mut r = rng();
    let len = 37;
    let a: Vec<f32> = (0..len).map(|_| r.random_range(0.5..5.0)).collect();
    let c = rand_vec(&mut r, len, 2.0);
    let f = |p: &[f32]| -> f64 {
        p.iter()
            .zip(&a)
            .zip(&c)
            .map(|((p, a), c)| (a * (p - c) * (p - c)) as f64)
            .sum()
    };
    let p0 = rand_vec(&mut r, len, 2.0);
    let param = GpuBuffer::from_vec(&ctx, "p", &p0).unwrap();
    let grad = GpuBuffer::<f32>::zeros(&ctx, "g", &[len]).unwrap();
    let state = AdamState::zeros(&ctx, len).unwrap();
    let mut rec = recorder(&ctx);
    let cfg = AdamConfig::default();
    let f0 = f(&p0);
    let mut prev = f0;
    for step in 1..=300u64 {
        let p = param.read(&ctx).unwrap();
        let fp = f(&p);
        if step % 50 == 0 {
            assert!(
                fp < prev,
                "step {step}: f {fp} did not decrease from {prev}"
            );
            prev = fp;
        }
        let g: Vec<f32> = (0..len).map(|i| 2.0 * a[i] * (p[i] - c[i])).collect();
        grad.write(&ctx, &g).unwrap();
        let mut b = ctx.batch("adam quadratic");
        rec.adam_step(&mut b, &param, &grad, &state, &cfg, 0.05, step)
            .unwrap();
        b.submit();
    }
    let f_end = f(&param.read(&ctx).unwrap());
    assert!(f_end < 1e-3 * f0.max(1e-3), "f went from {f0} to {f_end}");
}

#[test]
fn adam_rejects_mismatched_lengths() {
    let ctx = ctx();
    let mut rec = recorder(&ctx);
    let p = GpuBuffer::<f32>::zeros(&ctx, "p", &[8]).unwrap();
    let g7 = GpuBuffer::<f32>::zeros(&ctx, "g", &[7]).unwrap();
    let g8 = GpuBuffer::<f32>::zeros(&ctx, "g", &[8]).unwrap();
    let s8 = AdamState::zeros(&ctx, 8).unwrap();
    let s9 = AdamState::zeros(&ctx, 9).unwrap();
    let cfg = AdamConfig::default();
    let mut b = ctx.batch("adam shapes");
    let e = rec.adam_step(&mut b, &p, &g7, &s8, &cfg, 1e-3, 1);
    assert!(matches!(e, Err(NnError::Shape(_))));
    let e = rec.adam_step(&mut b, &p, &g8, &s9, &cfg, 1e-3, 1);
    assert!(matches!(e, Err(NnError::Shape(_))));
    let e = rec.adam_step(&mut b, &p, &g8, &s8, &cfg, 1e-3, 0);
    assert!(matches!(e, Err(NnError::Shape(_))), "step 0");
    assert!(AdamState::from_vecs(&ctx, &[0.0; 3], &[0.0; 4]).is_err());
    let s = AdamState::from_vecs(&ctx, &[1.0, 2.0], &[3.0, 4.0]).unwrap();
    assert_eq!(s.read(&ctx).unwrap(), (vec![1.0, 2.0], vec![3.0, 4.0]));
}

#[test]
fn loss_and_adam_shaders_validate_with_naga() {
    let mut n = 0;
    for (path, source) in dpod_gpu::shaders::SHADERS
        .iter()
        .filter(|(p, _)| p.starts_with("nn/grad/loss_") || p.starts_with("nn/grad/adam"))
    {
        let module = naga::front::wgsl::parse_str(source)
            .unwrap_or_else(|e| panic!("{path}: {}", e.emit_to_string(source)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default() | naga::valid::Capabilities::SUBGROUP,
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{path}: {}", e.emit_to_string(source)));
        n += 1;
    }
    assert_eq!(n, 8, "loss / adam shaders embedded");
}

/// Random detection targets (8 floats per slot), slot kinds cycling at random between positive
/// (box, objectness 1, a valid class), negative (objectness 0 only) and ignored (all weights 0).
fn detection_targets(r: &mut ChaCha8Rng, slots: usize, classes: usize) -> Vec<f32> {
    let mut t = Vec::with_capacity(8 * slots);
    for _ in 0..slots {
        match r.random_range(0..3) {
            0 => t.extend([
                r.random_range(0.01..0.99),
                r.random_range(0.01..0.99),
                r.random_range(-1.0..1.0),
                r.random_range(-1.0..1.0),
                r.random_range(0.5..2.0),
                1.0,
                1.0,
                r.random_range(0..classes.max(1)) as f32,
            ]),
            1 => t.extend([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0]),
            _ => t.extend([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]),
        }
    }
    t
}

/// Runs [`Recorder::detection_loss`] on fresh (NaN-poisoned) outputs: (dlogits, loss).
fn run_detection(
    ctx: &Arc<GpuContext>,
    z: &[f32],
    shape: [usize; 4],
    anchors: usize,
    classes: usize,
    targets: &[f32],
    scale: f32,
) -> (Vec<f32>, Vec<f32>) {
    let mut rec = recorder(ctx);
    let zt = Tensor::from_nhwc(ctx, "z", z, shape).unwrap();
    let tb = GpuBuffer::from_vec(ctx, "targets", targets).unwrap();
    let mut b = ctx.batch("detection test");
    let (dz, loss) = rec
        .detection_loss(&mut b, &zt, anchors, classes, &tb, scale)
        .unwrap();
    b.submit();
    assert_eq!(dz.shape(), shape);
    assert_eq!(loss.len(), shape[0] * shape[1] * shape[2] * anchors);
    (dz.read_nhwc(ctx).unwrap(), loss.read(ctx).unwrap())
}

#[test]
fn detection_reference_matches_finite_differences() {
    let mut r = rng();
    for (slots, anchors, classes, scale) in [(36, 3, 3, 1.0), (14, 2, 1, 0.7), (12, 2, 4, 2.5)] {
        let k = 5 + classes;
        let z = f64s(&rand_vec(&mut r, slots * k, 3.0));
        let mut t = f64s(&detection_targets(&mut r, slots, classes));
        // Make sure every kind occurs, plus a clamped class index.
        t[..8].copy_from_slice(&[0.3, 0.8, -0.4, 0.6, 1.5, 1.0, 1.0, classes as f64 + 3.0]);
        t[8..16].copy_from_slice(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0]);
        t[16..24].copy_from_slice(&[0.0; 8]);
        t[23] = -1.0;
        let (loss, grad) = rl::detection(&z, anchors, classes, &t, scale);
        assert_eq!(loss[2], 0.0);
        assert!(grad[2 * k..3 * k].iter().all(|&g| g == 0.0));
        assert!(grad[k..k + 4]
            .iter()
            .chain(&grad[k + 5..2 * k])
            .all(|&g| g == 0.0));
        let fd = finite_diff(&z, 1e-5, |zz| {
            rl::detection(zz, anchors, classes, &t, scale)
                .0
                .iter()
                .sum()
        });
        assert_fd(
            &grad,
            &fd,
            &format!("detection slots {slots} classes {classes}"),
        );
    }
    // Equal to the direct formula for small logits.
    let z = [0.2, -0.5, 0.3, -0.1, 1.2, 0.4, -0.7];
    let t = [0.6, 0.25, 0.1, 0.2, 1.5, 1.0, 2.0, 1.0];
    let (l, _) = rl::detection(&z, 1, 2, &t, 0.5);
    let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
    let bce = |v: f64, t: f64| -(t * sig(v).ln() + (1.0 - t) * (1.0 - sig(v)).ln());
    let direct = 0.5
        * (1.5 * (bce(0.2, 0.6) + bce(-0.5, 0.25) + 0.5 * 0.2f64.powi(2) + 0.5 * 0.3f64.powi(2))
            + 2.0 * bce(1.2, 1.0)
            + bce(0.4, 0.0)
            + bce(-0.7, 1.0));
    assert!((l[0] - direct).abs() < 1e-12, "{} vs {direct}", l[0]);
}

#[test]
fn detection_kernel_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    // 315, 80, 1 and 63 slots (none a multiple of 64).
    for (n, h, w, anchors, classes, scale) in [
        (3, 5, 7, 3, 3, 1.0),
        (2, 4, 5, 2, 1, 0.7),
        (1, 1, 1, 1, 2, 2.0),
        (1, 3, 7, 3, 0, 1.5),
    ] {
        let k = 5 + classes;
        let slots = n * h * w * anchors;
        let z = rand_vec(&mut r, slots * k, 4.0);
        let mut t = detection_targets(&mut r, slots, classes);
        if classes > 0 {
            t[slots * 8 - 1] = classes as f32 + 2.0; // clamped to classes - 1
        }
        let (want_loss, want_grad) =
            rl::detection(&f64s(&z), anchors, classes, &f64s(&t), scale as f64);
        let (got_grad, got_loss) = run_detection(
            &ctx,
            &z,
            [n, h, w, anchors * k],
            anchors,
            classes,
            &t,
            scale,
        );
        let what = format!("detection [{n}, {h}, {w}] anchors {anchors} classes {classes}");
        assert_close(&got_loss, &want_loss, 1e-5, 1e-4, &format!("{what} loss"));
        assert_close(&got_grad, &want_grad, 1e-5, 1e-4, &format!("{what} grad"));
        for s in 0..slots {
            if t[8 * s + 4] == 0.0 && t[8 * s + 6] == 0.0 && t[8 * s + 7] < 0.0 {
                assert_eq!(got_loss[s], 0.0, "{what}: loss of ignored slot {s}");
                assert!(
                    got_grad[s * k..(s + 1) * k].iter().all(|&g| g == 0.0),
                    "{what}: gradient of ignored slot {s}"
                );
            }
        }
    }
}

#[test]
fn detection_kernel_is_stable_for_huge_logits() {
    let ctx = ctx();
    let mut r = rng();
    let (n, h, w, anchors, classes) = (2, 3, 5, 3, 3);
    let k = 5 + classes;
    let slots = n * h * w * anchors;
    let z: Vec<f32> = (0..slots * k)
        .map(|_| if r.random_bool(0.5) { 1e4 } else { -1e4 })
        .collect();
    let t = detection_targets(&mut r, slots, classes);
    let (want_loss, want_grad) = rl::detection(&f64s(&z), anchors, classes, &f64s(&t), 1.0);
    let (got_grad, got_loss) =
        run_detection(&ctx, &z, [n, h, w, anchors * k], anchors, classes, &t, 1.0);
    assert!(want_loss.iter().chain(&want_grad).all(|v| v.is_finite()));
    assert!(got_loss.iter().chain(&got_grad).all(|v| v.is_finite()));
    assert_close(&got_loss, &want_loss, 1e-3, 1e-4, "huge logits loss");
    assert_close(&got_grad, &want_grad, 1e-5, 1e-4, "huge logits grad");
    let mut ignored = 0;
    for s in 0..slots {
        if t[8 * s + 4] == 0.0 && t[8 * s + 6] == 0.0 && t[8 * s + 7] < 0.0 {
            ignored += 1;
            assert_eq!(want_loss[s], 0.0);
            assert_eq!(got_loss[s], 0.0, "loss of ignored slot {s}");
            let (gg, wg) = (
                &got_grad[s * k..(s + 1) * k],
                &want_grad[s * k..(s + 1) * k],
            );
            assert!(
                gg.iter().all(|&g| g == 0.0),
                "gpu gradient of ignored slot {s}"
            );
            assert!(wg.iter().all(|&g| g == 0.0), "gradient of ignored slot {s}");
        }
    }
    assert!(
        ignored > 0 && ignored < slots,
        "{ignored} of {slots} slots ignored"
    );
}

#[test]
fn detection_loss_rejects_bad_shapes() {
    let ctx = ctx();
    let mut rec = recorder(&ctx);
    // 2 anchors, 3 classes: 16 channels, 2 * 3 * 2 = 12 slots.
    let z16 = Tensor::filled(&ctx, "z", [1, 2, 3, 16], 0.0).unwrap();
    let z15 = Tensor::filled(&ctx, "z", [1, 2, 3, 15], 0.0).unwrap();
    let t96 = GpuBuffer::<f32>::zeros(&ctx, "t", &[96]).unwrap();
    let t95 = GpuBuffer::<f32>::zeros(&ctx, "t", &[95]).unwrap();
    let t48 = GpuBuffer::<f32>::zeros(&ctx, "t", &[48]).unwrap();
    let mut b = ctx.batch("detection shapes");
    let e = rec.detection_loss(&mut b, &z15, 2, 3, &t96, 1.0);
    assert!(matches!(e, Err(NnError::Shape(_))), "15 channels");
    let e = rec.detection_loss(&mut b, &z16, 2, 4, &t96, 1.0);
    assert!(matches!(e, Err(NnError::Shape(_))), "4 classes");
    let e = rec.detection_loss(&mut b, &z16, 2, 3, &t95, 1.0);
    assert!(matches!(e, Err(NnError::Shape(_))), "95 target floats");
    let e = rec.detection_loss(&mut b, &z16, 2, 3, &t48, 1.0);
    assert!(matches!(e, Err(NnError::Shape(_))), "targets of 1 anchor");
    let e = rec.detection_loss(&mut b, &z16, 0, 3, &t96, 1.0);
    assert!(matches!(e, Err(NnError::Shape(_))), "0 anchors");
    assert!(rec.detection_loss(&mut b, &z16, 2, 3, &t96, 1.0).is_ok());
    // 1 anchor of 11 classes has the same channel count.
    assert!(rec.detection_loss(&mut b, &z16, 1, 11, &t48, 1.0).is_ok());
    // No images: empty outputs, nothing dispatched.
    let z0 = Tensor::filled(&ctx, "z", [0, 2, 3, 16], 0.0).unwrap();
    let t0 = GpuBuffer::<f32>::zeros(&ctx, "t", &[0]).unwrap();
    let (dz, loss) = rec.detection_loss(&mut b, &z0, 2, 3, &t0, 1.0).unwrap();
    assert_eq!(dz.shape(), [0, 2, 3, 16]);
    assert_eq!(loss.len(), 0);
    b.submit();
}
