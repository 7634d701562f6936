//! Training-mode normalisation: the f64 references (`dpod_nn::grad_reference::norm`) against
//! central finite differences of their forward, and the GPU kernels (batch norm with running
//! statistics, instance norm, both backward passes) against the references on fresh random
//! inputs (seed printed), with odd sizes, batch > 1, NaN-poisoned outputs and gradient buffers
//! pre-filled with random values (the kernels add into them).
use std::sync::Arc;

use dpod_gpu::{GpuBuffer, GpuContext};
use dpod_nn::grad_reference::norm as gr;
use dpod_nn::{reference, Activation, BatchNorm, InstanceNorm, NormStats, Recorder, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ctx() -> Arc<GpuContext> {
    dpod_gpu::testing::test_context()
}

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(dpod_gpu::testing::test_seed())
}

fn rand_range(r: &mut ChaCha8Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| r.random_range(lo..hi)).collect()
}

fn rand_vec(r: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    rand_range(r, n, -1.0, 1.0)
}

fn rand_f64(r: &mut ChaCha8Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| r.random_range(-1.0..1.0)).collect()
}

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

fn recorder(ctx: &Arc<GpuContext>) -> Recorder {
    let mut rec = Recorder::new(ctx.clone()).unwrap();
    rec.set_poison(Some(f32::NAN));
    rec
}

#[track_caller]
fn assert_close(got: &[f32], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= tol * (1.0 + w.abs()),
            "{what}: element {i} of {}: gpu {g} vs cpu {w}",
            got.len()
        );
    }
}

/// Checks `grad` against central differences of `loss(v) = sum r . f(v)`.
#[track_caller]
fn check_fd(f: impl Fn(&[f64]) -> Vec<f64>, v: &[f64], r: &[f64], grad: &[f64], what: &str) {
    assert_eq!(grad.len(), v.len(), "{what}: gradient length");
    let loss = |v: &[f64]| -> f64 { f(v).iter().zip(r).map(|(a, b)| a * b).sum() };
    let h = 1e-6;
    let mut vp = v.to_vec();
    for i in 0..v.len() {
        vp[i] = v[i] + h;
        let lp = loss(&vp);
        vp[i] = v[i] - h;
        let lm = loss(&vp);
        vp[i] = v[i];
        let fd = (lp - lm) / (2.0 * h);
        assert!(
            (fd - grad[i]).abs() <= 1e-6 * (1.0 + fd.abs()),
            "{what}: d/dv[{i}]: finite difference {fd} vs analytic {}",
            grad[i]
        );
    }
}

type Forward = fn(&[f64], [usize; 4], &[f64], &[f64], f64) -> gr::NormForward;
type Backward = fn(&[f64], [usize; 4], &[f64], &[f64], f64) -> gr::NormBackward;

fn fd_norm(fwd: Forward, bwd: Backward, shape: [usize; 4], what: &str) {
    let mut r = rng();
    let c = shape[3];
    let len: usize = shape.iter().product();
    let eps = 1e-5;
    let x: Vec<f64> = (0..len)
        .map(|i| r.random_range(-1.0..1.0) * (1.0 + (i % c) as f64) + (i % c) as f64)
        .collect();
    let gamma: Vec<f64> = (0..c).map(|_| r.random_range(0.5..1.5)).collect();
    let beta = rand_f64(&mut r, c);
    let rr = rand_f64(&mut r, len);
    let g = bwd(&x, shape, &rr, &gamma, eps);
    check_fd(
        |x| fwd(x, shape, &gamma, &beta, eps).y,
        &x,
        &rr,
        &g.dx,
        &format!("{what} dx"),
    );
    check_fd(
        |gm| fwd(&x, shape, gm, &beta, eps).y,
        &gamma,
        &rr,
        &g.dgamma,
        &format!("{what} dgamma"),
    );
    check_fd(
        |bt| fwd(&x, shape, &gamma, bt, eps).y,
        &beta,
        &rr,
        &g.dbeta,
        &format!("{what} dbeta"),
    );
}

#[test]
fn batch_norm_reference_backward_matches_finite_differences() {
    fd_norm(
        gr::batch_norm_train,
        gr::batch_norm_backward,
        [3, 4, 5, 3],
        "batch norm",
    );
    fd_norm(
        gr::batch_norm_train,
        gr::batch_norm_backward,
        [1, 2, 1, 2],
        "batch norm of two values",
    );
}

#[test]
fn instance_norm_reference_backward_matches_finite_differences() {
    fd_norm(
        gr::instance_norm_train,
        gr::instance_norm_backward,
        [3, 4, 5, 3],
        "instance norm",
    );
}

#[test]
fn references_agree_with_inference_and_torch_definitions() {
    let mut r = rng();
    let shape = [2, 5, 3, 4];
    let x = rand_vec(&mut r, shape.iter().product());
    let gamma = rand_vec(&mut r, 4);
    let beta = rand_vec(&mut r, 4);
    let f = gr::instance_norm_train(&f64s(&x), shape, &f64s(&gamma), &f64s(&beta), 1e-5);
    let inf = reference::instance_norm(&x, shape, &gamma, &beta, 1e-5, Activation::None);
    assert_close(&inf, &f.y, 1e-6, "instance norm vs inference reference");
    // Batch norm of [n, h, w, c] is instance norm of [1, n h w, 1, c].
    let b = gr::batch_norm_train(&f64s(&x), shape, &f64s(&gamma), &f64s(&beta), 1e-5);
    let i = gr::instance_norm_train(&f64s(&x), [1, 30, 1, 4], &f64s(&gamma), &f64s(&beta), 1e-5);
    assert_eq!(b.y, i.y);
    // Running update: unbiased variance (torch.var(unbiased=True)).
    let (rm, rv) = gr::batch_norm_running_update(&[1.0; 4], &[2.0; 4], &b, 30, 0.1);
    for c in 0..4 {
        let vals: Vec<f64> = (0..30).map(|p| x[p * 4 + c] as f64).collect();
        let mean = vals.iter().sum::<f64>() / 30.0;
        let var = vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 29.0;
        assert!((rm[c] - (0.9 + 0.1 * mean)).abs() < 1e-12);
        assert!((rv[c] - (1.8 + 0.1 * var)).abs() < 1e-12);
    }
}

fn buffer(ctx: &GpuContext, data: &[f32]) -> GpuBuffer<f32> {
    GpuBuffer::from_vec(ctx, "grad", data).unwrap()
}

fn run_batch_norm(ctx: &Arc<GpuContext>, r: &mut ChaCha8Rng, shape: [usize; 4], offset: f32) {
    let c = shape[3];
    let len: usize = shape.iter().product();
    let m = len / c;
    // Channel c has mean about offset * c and scale 1 + c / 2: a large mean tests the
    // variance's numerical safety.
    let x: Vec<f32> = (0..len)
        .map(|i| {
            let ci = (i % c) as f32;
            r.random_range(-1.0f32..1.0) * (1.0 + ci / 2.0) + offset * ci
        })
        .collect();
    let gamma = rand_range(r, c, 0.5, 1.5);
    let beta = rand_vec(r, c);
    let rmean = rand_vec(r, c);
    let rvar = rand_range(r, c, 0.5, 2.0);
    let (eps, momentum) = (1e-5f32, r.random_range(0.05f32..0.5));
    let bn = BatchNorm::new(ctx, &gamma, &beta, &rmean, &rvar, eps, momentum).unwrap();
    let dy = rand_vec(r, len);
    let g0 = rand_vec(r, c);
    let b0 = rand_vec(r, c);
    let (gg, gb) = (buffer(ctx, &g0), buffer(ctx, &b0));

    let xd = f64s(&x);
    let want = gr::batch_norm_train(&xd, shape, &f64s(&gamma), &f64s(&beta), eps as f64);
    let (want_rm, want_rv) =
        gr::batch_norm_running_update(&f64s(&rmean), &f64s(&rvar), &want, m, momentum as f64);
    let wb = gr::batch_norm_backward(&xd, shape, &f64s(&dy), &f64s(&gamma), eps as f64);

    let mut rec = recorder(ctx);
    let xt = Tensor::from_nhwc(ctx, "x", &x, shape).unwrap();
    let dyt = Tensor::from_nhwc(ctx, "dy", &dy, shape).unwrap();
    let mut b = ctx.batch("batch norm test");
    let (y, stats) = rec.batch_norm_train(&mut b, &xt, &bn).unwrap();
    let dx = rec
        .batch_norm_backward(&mut b, &xt, &dyt, &stats, &bn, &gg, &gb)
        .unwrap();
    b.submit();
    let what = format!("batch norm {shape:?} offset {offset}");
    assert_close(
        &y.read_nhwc(ctx).unwrap(),
        &want.y,
        1e-4,
        &format!("{what}: y"),
    );
    let (mean, rstd) = stats.read(ctx).unwrap();
    assert_close(&mean, &want.mean, 1e-5, &format!("{what}: mean"));
    let rel: Vec<f32> = rstd
        .iter()
        .zip(&want.rstd)
        .map(|(&g, &w)| (g as f64 / w) as f32)
        .collect();
    assert_close(
        &rel,
        &vec![1.0; c],
        1e-4,
        &format!("{what}: rstd / cpu rstd"),
    );
    let [g_now, b_now, rm, rv] = bn.read(ctx).unwrap();
    assert_eq!(
        (g_now, b_now),
        (gamma.clone(), beta),
        "{what}: params unchanged"
    );
    assert_close(&rm, &want_rm, 1e-5, &format!("{what}: running mean"));
    assert_close(&rv, &want_rv, 1e-4, &format!("{what}: running var"));
    // dx = γ rstd (dy − mean(dy) − x̂ mean(dy x̂)): an f32 mean a few ulps of |mean| off
    // shifts every x̂ of its channel by s = that times rstd, which moves dx by up to
    // γ rstd s (|mean(dy x̂)| + |x̂| |mean(dy)|). With two values per channel whose spread is
    // near √eps (the [2, 1, 1, 7] case at some seeds) rstd is in the hundreds and this
    // exceeds 1e-4; it is allowed for, at 4 ulps, from the f64 statistics.
    let xhat = |i: usize| (xd[i] - want.mean[i % c]) * want.rstd[i % c];
    // Per channel: mean(dy), mean(dy x̂).
    let (mut mean_dy, mut mean_dy_xhat) = (vec![0f64; c], vec![0f64; c]);
    for (i, &d) in dy.iter().enumerate() {
        mean_dy[i % c] += d as f64 / m as f64;
        mean_dy_xhat[i % c] += d as f64 * xhat(i) / m as f64;
    }
    let got_dx = dx.read_nhwc(ctx).unwrap();
    for (i, (&g, &want_dx)) in got_dx.iter().zip(&wb.dx).enumerate() {
        let ch = i % c;
        let rstd = want.rstd[ch];
        let shift = 4.0 * f32::EPSILON as f64 * want.mean[ch].abs() * rstd;
        let allowed = 1e-4 * (1.0 + want_dx.abs())
            + gamma[ch] as f64
                * rstd
                * shift
                * (mean_dy_xhat[ch].abs() + xhat(i).abs() * mean_dy[ch].abs());
        assert!(
            (g as f64 - want_dx).abs() <= allowed,
            "{what}: dx: element {i} of {}: gpu {g} vs cpu {want_dx} (allowed {allowed})",
            got_dx.len()
        );
    }
    let want_gg: Vec<f64> = g0
        .iter()
        .zip(&wb.dgamma)
        .map(|(&a, b)| a as f64 + b)
        .collect();
    let want_gb: Vec<f64> = b0
        .iter()
        .zip(&wb.dbeta)
        .map(|(&a, b)| a as f64 + b)
        .collect();
    let tol = 1e-5 * (m as f64).sqrt();
    assert_close(
        &gg.read(ctx).unwrap(),
        &want_gg,
        tol,
        &format!("{what}: dgamma"),
    );
    assert_close(
        &gb.read(ctx).unwrap(),
        &want_gb,
        tol,
        &format!("{what}: dbeta"),
    );
    assert_eq!(x, xt.read_nhwc(ctx).unwrap(), "{what}: x unchanged");
}

#[test]
fn batch_norm_train_and_backward_match_reference() {
    let ctx = ctx();
    let mut r = rng();
    // One chunk; several with a partial last one; one channel; many chunks with a large mean.
    run_batch_norm(&ctx, &mut r, [3, 7, 9, 5], 0.5);
    run_batch_norm(&ctx, &mut r, [2, 37, 41, 3], 1.0);
    run_batch_norm(&ctx, &mut r, [4, 13, 11, 1], 0.0);
    run_batch_norm(&ctx, &mut r, [2, 1, 1, 7], 0.0);
    run_batch_norm(&ctx, &mut r, [8, 48, 50, 2], 100.0);
    // C % 4 == 0: the four-channel apply kernel.
    run_batch_norm(&ctx, &mut r, [3, 9, 7, 8], 0.5);
    run_batch_norm(&ctx, &mut r, [2, 5, 3, 12], 10.0);
}

/// The norms with the activation in their pass (`*_act_train`, as training runs conv units)
/// give the same values as the norm followed by the activation kernel, bit for bit, and the
/// f64 reference's `act(y)`: both activations, the four-channel kernel (C % 4 == 0) and the
/// per-element one, outputs poisoned first.
#[test]
fn norms_with_activation_equal_norm_then_activation() {
    let ctx = ctx();
    let mut r = rng();
    for shape in [[3usize, 9, 7, 8], [2, 5, 3, 6], [1, 2, 2, 36]] {
        let c = shape[3];
        let len: usize = shape.iter().product();
        let x: Vec<f32> = (0..len).map(|_| r.random_range(-3.0f32..3.0)).collect();
        let gamma = rand_range(&mut r, c, 0.5, 3.0);
        let beta = rand_vec(&mut r, c);
        let ones = vec![1.0f32; c];
        let zeros = vec![0.0f32; c];
        let bn = BatchNorm::new(&ctx, &gamma, &beta, &zeros, &ones, 1e-5, 0.1).unwrap();
        let inorm = InstanceNorm::new(&ctx, c, Some(&gamma), Some(&beta), 1e-5).unwrap();
        let xd = f64s(&x);
        let want_bn = gr::batch_norm_train(&xd, shape, &f64s(&gamma), &f64s(&beta), 1e-5).y;
        for act in [Activation::Relu, Activation::Relu6] {
            let a = |v: f64| match act {
                Activation::Relu => v.max(0.0),
                Activation::Relu6 => v.clamp(0.0, 6.0),
                Activation::None => v,
            };
            let mut rec = recorder(&ctx);
            rec.set_poison(Some(f32::NAN));
            let xt = Tensor::from_nhwc(&ctx, "x", &x, shape).unwrap();
            let mut b = ctx.batch("norm + act test");
            let (fused_bn, _) = rec.batch_norm_act_train(&mut b, &xt, &bn, act).unwrap();
            let (plain_bn, _) = rec.batch_norm_train(&mut b, &xt, &bn).unwrap();
            let then_bn = rec.activation(&mut b, &plain_bn, act).unwrap();
            let (fused_in, _) = rec
                .instance_norm_act_train(&mut b, &xt, &inorm, act)
                .unwrap();
            let (plain_in, _) = rec.instance_norm_train(&mut b, &xt, &inorm).unwrap();
            let then_in = rec.activation(&mut b, &plain_in, act).unwrap();
            b.submit();
            let what = format!("{shape:?} {act:?}");
            let fb = fused_bn.read_nhwc(&ctx).unwrap();
            assert_eq!(fb, then_bn.read_nhwc(&ctx).unwrap(), "{what}: batch norm");
            assert_eq!(
                fused_in.read_nhwc(&ctx).unwrap(),
                then_in.read_nhwc(&ctx).unwrap(),
                "{what}: instance norm"
            );
            let want: Vec<f64> = want_bn.iter().map(|&v| a(v)).collect();
            assert_close(&fb, &want, 1e-4, &format!("{what}: batch norm vs f64"));
        }
    }
}

fn run_instance_norm(ctx: &Arc<GpuContext>, r: &mut ChaCha8Rng, shape: [usize; 4], offset: f32) {
    let [n, h, w, c] = shape;
    let len: usize = shape.iter().product();
    let x: Vec<f32> = (0..len)
        .map(|i| {
            let img = (i / (h * w * c)) as f32;
            r.random_range(-1.0f32..1.0) * (1.0 + img) + offset * ((i % c) as f32 - img)
        })
        .collect();
    let gamma = rand_range(r, c, 0.5, 1.5);
    let beta = rand_vec(r, c);
    let eps = 1e-5f32;
    let norm = InstanceNorm::new(ctx, c, Some(&gamma), Some(&beta), eps).unwrap();
    let dy = rand_vec(r, len);
    let g0 = rand_vec(r, c);
    let b0 = rand_vec(r, c);
    let (gg, gb) = (buffer(ctx, &g0), buffer(ctx, &b0));

    let xd = f64s(&x);
    let want = gr::instance_norm_train(&xd, shape, &f64s(&gamma), &f64s(&beta), eps as f64);
    let wb = gr::instance_norm_backward(&xd, shape, &f64s(&dy), &f64s(&gamma), eps as f64);

    let mut rec = recorder(ctx);
    let xt = Tensor::from_nhwc(ctx, "x", &x, shape).unwrap();
    let dyt = Tensor::from_nhwc(ctx, "dy", &dy, shape).unwrap();
    let mut b = ctx.batch("instance norm test");
    let inference = rec
        .instance_norm(&mut b, &xt, &norm, Activation::None)
        .unwrap();
    let (y, stats) = rec.instance_norm_train(&mut b, &xt, &norm).unwrap();
    let dx = rec
        .instance_norm_backward(&mut b, &xt, &dyt, &stats, &norm, &gg, &gb)
        .unwrap();
    b.submit();
    let what = format!("instance norm {shape:?} offset {offset}");
    let yv = y.read_nhwc(ctx).unwrap();
    assert_close(&yv, &want.y, 1e-4, &format!("{what}: y"));
    if offset <= 2.0 {
        // The inference kernel sums each (image, channel) in one sequential f32 loop, which
        // loses accuracy on large means; compare with it where that does not dominate.
        let inf = f64s(&inference.read_nhwc(ctx).unwrap());
        assert_close(
            &yv,
            &inf,
            1e-4,
            &format!("{what}: y vs the inference kernel"),
        );
    }
    let (mean, rstd) = stats.read(ctx).unwrap();
    assert_eq!(mean.len(), n * c);
    assert_close(&mean, &want.mean, 1e-5, &format!("{what}: mean"));
    let rel: Vec<f32> = rstd
        .iter()
        .zip(&want.rstd)
        .map(|(&g, &w)| (g as f64 / w) as f32)
        .collect();
    assert_close(
        &rel,
        &vec![1.0; n * c],
        1e-4,
        &format!("{what}: rstd / cpu rstd"),
    );
    assert_close(
        &dx.read_nhwc(ctx).unwrap(),
        &wb.dx,
        1e-4,
        &format!("{what}: dx"),
    );
    let want_gg: Vec<f64> = g0
        .iter()
        .zip(&wb.dgamma)
        .map(|(&a, b)| a as f64 + b)
        .collect();
    let want_gb: Vec<f64> = b0
        .iter()
        .zip(&wb.dbeta)
        .map(|(&a, b)| a as f64 + b)
        .collect();
    let tol = 1e-5 * ((n * h * w) as f64).sqrt();
    // dgamma = Σ dy · x̂: an f32 mean that is off by a few ulps of |mean| shifts every x̂ of
    // its (image, channel) by that times rstd, which adds that shift times Σ dy. With a large
    // offset (means near 100 and a spread near 1) this term exceeds `tol`; it is allowed for,
    // at 4 ulps, from the f64 reference's statistics.
    let mut mean_shift = 0f64;
    for ch in 0..c {
        let mut per_channel = 0f64;
        for img in 0..n {
            let sdy: f64 = (0..h * w)
                .map(|p| dy[(img * h * w + p) * c + ch] as f64)
                .sum();
            let (m, rstd) = (want.mean[img * c + ch], want.rstd[img * c + ch]);
            per_channel += 4.0 * f32::EPSILON as f64 * m.abs() * rstd * sdy.abs();
        }
        mean_shift = mean_shift.max(per_channel);
    }
    assert_close(
        &gg.read(ctx).unwrap(),
        &want_gg,
        tol + mean_shift,
        &format!("{what}: dgamma"),
    );
    assert_close(
        &gb.read(ctx).unwrap(),
        &want_gb,
        tol,
        &format!("{what}: dbeta"),
    );
    let [g_now, b_now] = norm.read(ctx).unwrap();
    assert_eq!((g_now, b_now), (gamma, beta), "{what}: params unchanged");
}

#[test]
fn instance_norm_train_and_backward_match_reference() {
    let ctx = ctx();
    let mut r = rng();
    run_instance_norm(&ctx, &mut r, [3, 9, 11, 5], 0.5);
    run_instance_norm(&ctx, &mut r, [2, 23, 19, 6], 2.0);
    run_instance_norm(&ctx, &mut r, [2, 40, 33, 3], 50.0);
    run_instance_norm(&ctx, &mut r, [3, 1, 1, 2], 0.0);
    // C % 4 == 0: the four-channel apply kernel, groups = images.
    run_instance_norm(&ctx, &mut r, [3, 7, 5, 8], 0.5);
}

#[test]
fn norm_backward_is_deterministic() {
    let ctx = ctx();
    let mut r = rng();
    let shape = [3, 29, 31, 4];
    let len: usize = shape.iter().product();
    let x = rand_vec(&mut r, len);
    let dy = rand_vec(&mut r, len);
    let bn = BatchNorm::new(&ctx, &[1.0; 4], &[0.0; 4], &[0.0; 4], &[1.0; 4], 1e-5, 0.1).unwrap();
    let mut rec = recorder(&ctx);
    let xt = Tensor::from_nhwc(&ctx, "x", &x, shape).unwrap();
    let dyt = Tensor::from_nhwc(&ctx, "dy", &dy, shape).unwrap();
    let mut runs = Vec::new();
    for _ in 0..2 {
        let (gg, gb) = (buffer(&ctx, &[0.0; 4]), buffer(&ctx, &[0.0; 4]));
        rec.begin();
        let mut b = ctx.batch("determinism");
        let (y, stats) = rec.batch_norm_train(&mut b, &xt, &bn).unwrap();
        let dx = rec
            .batch_norm_backward(&mut b, &xt, &dyt, &stats, &bn, &gg, &gb)
            .unwrap();
        b.submit();
        runs.push((
            y.read_nhwc(&ctx).unwrap(),
            dx.read_nhwc(&ctx).unwrap(),
            gg.read(&ctx).unwrap(),
            gb.read(&ctx).unwrap(),
        ));
    }
    assert!(runs[0] == runs[1], "two identical passes differ");
}

#[test]
fn batch_norm_parameters_round_trip() {
    let ctx = ctx();
    let bn = BatchNorm::new(
        &ctx,
        &[1.0, 2.0, 3.0],
        &[4.0, 5.0, 6.0],
        &[7.0, 8.0, 9.0],
        &[1.5, 2.5, 3.5],
        1e-5,
        0.1,
    )
    .unwrap();
    assert_eq!(bn.c, 3);
    let [g, b] = bn.params();
    assert_eq!((g.len(), b.len()), (3, 3));
    bn.write_running(&ctx, &[0.5, 0.25, 0.125], &[2.0, 3.0, 4.0])
        .unwrap();
    let [g, b, m, v] = bn.read(&ctx).unwrap();
    assert_eq!(g, vec![1.0, 2.0, 3.0]);
    assert_eq!(b, vec![4.0, 5.0, 6.0]);
    assert_eq!(m, vec![0.5, 0.25, 0.125]);
    assert_eq!(v, vec![2.0, 3.0, 4.0]);
    assert!(bn.write_running(&ctx, &[0.0; 2], &[0.0; 3]).is_err());
    let norm = InstanceNorm::new(&ctx, 2, None, Some(&[0.5, -0.5]), 1e-5).unwrap();
    assert_eq!(norm.params()[0].len(), 2);
    assert_eq!(norm.read(&ctx).unwrap(), [vec![1.0, 1.0], vec![0.5, -0.5]]);
}

#[test]
fn norm_shape_mismatches_are_errors() {
    let ctx = ctx();
    let mut rec = recorder(&ctx);
    assert!(BatchNorm::new(&ctx, &[1.0; 3], &[0.0; 2], &[0.0; 3], &[1.0; 3], 1e-5, 0.1).is_err());
    assert!(BatchNorm::new(&ctx, &[], &[], &[], &[], 1e-5, 0.1).is_err());
    let bn = BatchNorm::new(&ctx, &[1.0; 3], &[0.0; 3], &[0.0; 3], &[1.0; 3], 1e-5, 0.1).unwrap();
    let norm = InstanceNorm::new(&ctx, 3, None, None, 1e-5).unwrap();
    let t = |shape: [usize; 4]| Tensor::filled(&ctx, "t", shape, 1.0).unwrap();
    let x = t([2, 3, 4, 3]);
    let g3 = buffer(&ctx, &[0.0; 3]);
    let g2 = buffer(&ctx, &[0.0; 2]);
    let mut b = ctx.batch("errors");
    assert!(rec.batch_norm_train(&mut b, &t([2, 3, 4, 2]), &bn).is_err());
    assert!(rec.batch_norm_train(&mut b, &t([1, 1, 1, 3]), &bn).is_err());
    assert!(rec
        .instance_norm_train(&mut b, &t([2, 3, 4, 2]), &norm)
        .is_err());
    let (_, bstats) = rec.batch_norm_train(&mut b, &x, &bn).unwrap();
    let (_, istats) = rec.instance_norm_train(&mut b, &x, &norm).unwrap();
    let mut bwd_b = |x: &Tensor, dy: &Tensor, s: &NormStats, gg: &GpuBuffer<f32>| {
        rec.batch_norm_backward(&mut b, x, dy, s, &bn, gg, &g3)
            .is_ok()
    };
    assert!(bwd_b(&x, &x, &bstats, &g3));
    assert!(!bwd_b(&x, &t([2, 3, 5, 3]), &bstats, &g3));
    assert!(!bwd_b(&x, &x, &bstats, &g2));
    assert!(!bwd_b(&x, &x, &istats, &g3));
    let y = t([1, 3, 4, 3]);
    assert!(!bwd_b(&y, &y, &bstats, &g3));
    assert!(rec
        .instance_norm_backward(&mut b, &x, &x, &istats, &norm, &g3, &g3)
        .is_ok());
    assert!(rec
        .instance_norm_backward(&mut b, &x, &x, &bstats, &norm, &g3, &g3)
        .is_err());
    assert!(rec
        .instance_norm_backward(&mut b, &x, &x, &istats, &norm, &g3, &g2)
        .is_err());
    b.submit();
}
