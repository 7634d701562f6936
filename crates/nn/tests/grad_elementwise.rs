//! Backward of the elementwise and resampling ops: the f64 references
//! (`dpod_nn::grad_reference::elementwise`) against central finite differences of their
//! forward, and the GPU kernels against the references on fresh random inputs (seed printed),
//! with sizes that do not divide the workgroup size, batch > 1 and NaN-poisoned outputs.
use std::sync::Arc;

use dpod_gpu::GpuContext;
use dpod_nn::grad_reference::elementwise as gr;
use dpod_nn::{reference, Activation, Recorder, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ctx() -> Arc<GpuContext> {
    dpod_gpu::testing::test_context()
}

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(dpod_gpu::testing::test_seed())
}

fn rand_vec(r: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect()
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

/// Checks `grad` against central differences of `loss(x) = sum r . f(x)`.
#[track_caller]
fn check_fd(f: impl Fn(&[f64]) -> Vec<f64>, x: &[f64], r: &[f64], grad: &[f64], what: &str) {
    assert_eq!(grad.len(), x.len(), "{what}: gradient length");
    let loss = |x: &[f64]| -> f64 { f(x).iter().zip(r).map(|(a, b)| a * b).sum() };
    let h = 1e-6;
    let mut xp = x.to_vec();
    for i in 0..x.len() {
        xp[i] = x[i] + h;
        let lp = loss(&xp);
        xp[i] = x[i] - h;
        let lm = loss(&xp);
        xp[i] = x[i];
        let fd = (lp - lm) / (2.0 * h);
        assert!(
            (fd - grad[i]).abs() <= 1e-6 * (1.0 + fd.abs()),
            "{what}: d/dx[{i}]: finite difference {fd} vs analytic {}",
            grad[i]
        );
    }
}

// ---- references against finite differences ----

#[test]
fn activation_reference_backward_matches_finite_differences() {
    let mut r = rng();
    // Values away from the kinks at 0 and 6.
    let x: Vec<f64> = (0..300)
        .map(|_| loop {
            let v = r.random_range(-3.0..9.0);
            if f64::abs(v) > 0.01 && f64::abs(v - 6.0) > 0.01 {
                break v;
            }
        })
        .collect();
    let rr = rand_f64(&mut r, x.len());
    for act in [Activation::None, Activation::Relu, Activation::Relu6] {
        let y = gr::activation(&x, act);
        let g = gr::activation_backward(&y, &rr, act);
        check_fd(|x| gr::activation(x, act), &x, &rr, &g, &format!("{act:?}"));
    }
}

#[test]
fn concat_reference_backward_is_slicing() {
    let mut r = rng();
    let pixels = 13;
    let (ca, cb) = (3, 5);
    let a = rand_f64(&mut r, pixels * ca);
    let b = rand_f64(&mut r, pixels * cb);
    let rr = rand_f64(&mut r, pixels * (ca + cb));
    let ga = gr::slice_channels(&rr, pixels, ca + cb, 0, ca);
    let gb = gr::slice_channels(&rr, pixels, ca + cb, ca, cb);
    check_fd(
        |a| gr::concat_channels(&[(a, ca), (&b, cb)], pixels),
        &a,
        &rr,
        &ga,
        "concat part 0",
    );
    check_fd(
        |b| gr::concat_channels(&[(&a, ca), (b, cb)], pixels),
        &b,
        &rr,
        &gb,
        "concat part 1",
    );
}

/// `len` distinct values (a shuffled grid spaced 1 / len apart), so max pooling has no ties.
fn distinct(r: &mut ChaCha8Rng, len: usize) -> Vec<f64> {
    let mut v: Vec<f64> = (0..len).map(|i| i as f64 / len as f64 - 0.5).collect();
    v.shuffle(r);
    v
}

const POOLS: [(usize, usize, usize); 6] = [
    (3, 2, 1),
    (2, 2, 0),
    (3, 1, 1),
    (3, 3, 0),
    (2, 1, 1),
    (5, 2, 2),
];

#[test]
fn max_pool_reference_backward_matches_finite_differences() {
    let mut r = rng();
    for (k, s, p) in POOLS {
        let shape = [2, 7, 6, 3];
        let x = distinct(&mut r, shape.iter().product());
        let (y, ys) = gr::max_pool(&x, shape, k, s, p);
        // Same values as the inference reference.
        let xf: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let (yf, yfs) = reference::max_pool(&xf, shape, k, s, p);
        assert_eq!(ys, yfs);
        assert_close(&yf, &y, 1e-7, "max pool forward vs inference reference");
        let rr = rand_f64(&mut r, y.len());
        let g = gr::max_pool_backward(&x, shape, &rr, k, s, p);
        check_fd(
            |x| gr::max_pool(x, shape, k, s, p).0,
            &x,
            &rr,
            &g,
            &format!("max pool k{k} s{s} p{p}"),
        );
    }
}

const RESIZES: [([usize; 2], [usize; 2]); 7] = [
    ([5, 7], [10, 14]),
    ([3, 4], [6, 8]),
    ([5, 12], [12, 5]),
    ([12, 5], [5, 12]),
    ([7, 9], [3, 4]),
    ([1, 4], [4, 1]),
    ([6, 6], [6, 6]),
];

#[test]
fn upsample_reference_backward_matches_finite_differences() {
    let mut r = rng();
    for ([h, w], [oh, ow]) in RESIZES {
        let shape = [2, h, w, 3];
        let x = rand_f64(&mut r, shape.iter().product());
        let y = gr::upsample_bilinear(&x, shape, oh, ow);
        let xf: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let yf = reference::upsample_bilinear(&xf, shape, oh, ow);
        assert_close(&yf, &y, 1e-6, "bilinear forward vs inference reference");
        let rr = rand_f64(&mut r, y.len());
        let g = gr::upsample_bilinear_backward(&rr, [2, oh, ow, 3], h, w);
        check_fd(
            |x| gr::upsample_bilinear(x, shape, oh, ow),
            &x,
            &rr,
            &g,
            &format!("bilinear {h}x{w} -> {oh}x{ow}"),
        );
    }
}

// ---- GPU kernels against the references ----

#[test]
fn activation_backward_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    // 1,155 elements: one per invocation; 240: four per invocation.
    for (shape, act) in [[3, 7, 5, 11], [2, 5, 3, 8]]
        .into_iter()
        .flat_map(|s| [Activation::None, Activation::Relu, Activation::Relu6].map(|a| (s, a)))
    {
        let len: usize = shape.iter().product();
        // Pre-activations over [-4, 10]: both ReLU6 bounds are crossed, some exact 0 and 6.
        let x: Vec<f32> = (0..len).map(|_| r.random_range(-4.0f32..10.0)).collect();
        let y = reference::activation(&x, act);
        let dy = rand_vec(&mut r, len);
        let want = gr::activation_backward(&f64s(&y), &f64s(&dy), act);
        let mut rec = recorder(&ctx);
        let yt = Tensor::from_nhwc(&ctx, "y", &y, shape).unwrap();
        let dyt = Tensor::from_nhwc(&ctx, "dy", &dy, shape).unwrap();
        let mut b = ctx.batch("act backward test");
        let dx = rec.activation_backward(&mut b, &yt, &dyt, act).unwrap();
        b.submit();
        assert_close(
            &dx.read_nhwc(&ctx).unwrap(),
            &want,
            0.0,
            &format!("{act:?}"),
        );
    }
}

#[test]
fn slice_channels_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    let mut rec = recorder(&ctx);
    // 13 channels: one per invocation; 16: channel quads where offset and width allow.
    for (cx, cases) in [
        (13, &[(0, 13), (0, 4), (4, 9), (12, 1), (3, 5)][..]),
        (16, &[(0, 16), (4, 8), (12, 4), (0, 4), (2, 6), (8, 5)][..]),
    ] {
        let shape = [2, 5, 7, cx];
        let x = rand_vec(&mut r, shape.iter().product());
        let xt = Tensor::from_nhwc(&ctx, "x", &x, shape).unwrap();
        for &(off, c) in cases {
            let mut b = ctx.batch("slice test");
            let s = rec.slice_channels(&mut b, &xt, off, c).unwrap();
            b.submit();
            assert_eq!(s.shape(), [2, 5, 7, c]);
            let want = gr::slice_channels(&f64s(&x), 70, cx, off, c);
            assert_close(&s.read_nhwc(&ctx).unwrap(), &want, 0.0, "slice");
        }
    }
}

fn run_max_pool(
    ctx: &Arc<GpuContext>,
    r: &mut ChaCha8Rng,
    x: &[f32],
    shape: [usize; 4],
    pool: (usize, usize, usize),
) {
    let (k, s, p) = pool;
    let (want_y, ys) = gr::max_pool(&f64s(x), shape, k, s, p);
    let dy = rand_vec(r, want_y.len());
    let want = gr::max_pool_backward(&f64s(x), shape, &f64s(&dy), k, s, p);
    let mut rec = recorder(ctx);
    let xt = Tensor::from_nhwc(ctx, "x", x, shape).unwrap();
    let dyt = Tensor::from_nhwc(ctx, "dy", &dy, ys).unwrap();
    let mut b = ctx.batch("max pool backward test");
    let y = rec.max_pool(&mut b, &xt, k, s, p).unwrap();
    let dx = rec.max_pool_backward(&mut b, &xt, &dyt, k, s, p).unwrap();
    b.submit();
    let what = format!("max pool k{k} s{s} p{p} on {shape:?}");
    assert_close(&y.read_nhwc(ctx).unwrap(), &want_y, 0.0, &what);
    // Sums of the same dy in a fixed order: equal up to f32 rounding of the sums.
    assert_close(&dx.read_nhwc(ctx).unwrap(), &want, 1e-6, &what);
}

#[test]
fn max_pool_backward_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    for pool in POOLS {
        for shape in [[3, 9, 11, 5], [2, 6, 7, 17]] {
            let len = shape.iter().product();
            let x = rand_vec(&mut r, len);
            run_max_pool(&ctx, &mut r, &x, shape, pool);
        }
    }
}

#[test]
fn max_pool_backward_ties_go_to_the_first_maximum() {
    let ctx = ctx();
    let mut r = rng();
    for pool in POOLS {
        let shape = [2, 8, 9, 3];
        // Three levels only: many windows hold several equal maxima.
        let x: Vec<f32> = (0..shape.iter().product())
            .map(|_| r.random_range(0..3) as f32)
            .collect();
        run_max_pool(&ctx, &mut r, &x, shape, pool);
    }
}

#[test]
fn upsample_backward_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    let extra: [([usize; 2], [usize; 2]); 4] = [
        ([16, 9], [32, 18]),
        ([5, 5], [12, 12]),
        ([12, 12], [5, 5]),
        ([4, 13], [29, 3]),
    ];
    // 5 channels: one per invocation; 8: four per invocation.
    for (([h, w], [oh, ow]), c) in RESIZES
        .into_iter()
        .chain(extra)
        .flat_map(|r| [(r, 5), (r, 8)])
    {
        let n = 3;
        let dy = rand_vec(&mut r, n * oh * ow * c);
        let want = gr::upsample_bilinear_backward(&f64s(&dy), [n, oh, ow, c], h, w);
        let mut rec = recorder(&ctx);
        let dyt = Tensor::from_nhwc(&ctx, "dy", &dy, [n, oh, ow, c]).unwrap();
        let mut b = ctx.batch("upsample backward test");
        let dx = rec.upsample_bilinear_backward(&mut b, &dyt, h, w).unwrap();
        b.submit();
        assert_eq!(dx.shape(), [n, h, w, c]);
        let what = format!("bilinear backward {h}x{w} -> {oh}x{ow}");
        assert_close(&dx.read_nhwc(&ctx).unwrap(), &want, 2e-5, &what);
    }
}

#[test]
fn upsample_backward_matches_reference_for_all_small_sizes() {
    // Every up- and downsampling ratio between 1..=7 input and 1..=15 output rows (columns
    // another ratio each time), all recorded into one batch.
    let ctx = ctx();
    let mut r = rng();
    let mut rec = recorder(&ctx);
    let mut b = ctx.batch("small sizes");
    let mut cases = Vec::new();
    for h in 1..=7 {
        for oh in 1..=15 {
            let (w, ow) = ((oh + h) % 4 + 1, (3 * oh + h) % 13 + 1);
            // 3 channels (one per invocation) or 4 (one quad), alternately.
            let shape = [2, oh, ow, 3 + (h + oh) % 2];
            let dy = rand_vec(&mut r, shape.iter().product());
            let dyt = Tensor::from_nhwc(&ctx, "dy", &dy, shape).unwrap();
            let dx = rec.upsample_bilinear_backward(&mut b, &dyt, h, w).unwrap();
            let want = gr::upsample_bilinear_backward(&f64s(&dy), shape, h, w);
            cases.push((format!("{h}x{w} -> {oh}x{ow}"), dx, want, dyt));
        }
    }
    b.submit();
    for (what, dx, want, _) in &cases {
        assert_close(&dx.read_nhwc(&ctx).unwrap(), want, 2e-5, what);
    }
}

#[test]
fn upsample_backward_is_the_adjoint_of_the_gpu_forward() {
    // <up(x), dy> = <x, up^T(dy)> with both sides from the kernels.
    let ctx = ctx();
    let mut r = rng();
    for (([h, w], [oh, ow]), c) in [([5, 7], [10, 14]), ([5, 12], [12, 5]), ([9, 4], [4, 11])]
        .into_iter()
        .flat_map(|r| [(r, 3), (r, 4)])
    {
        let n = 2;
        let x = rand_vec(&mut r, n * h * w * c);
        let dy = rand_vec(&mut r, n * oh * ow * c);
        let mut rec = recorder(&ctx);
        let xt = Tensor::from_nhwc(&ctx, "x", &x, [n, h, w, c]).unwrap();
        let dyt = Tensor::from_nhwc(&ctx, "dy", &dy, [n, oh, ow, c]).unwrap();
        let mut b = ctx.batch("adjoint test");
        let y = rec.upsample_bilinear(&mut b, &xt, oh, ow).unwrap();
        let dx = rec.upsample_bilinear_backward(&mut b, &dyt, h, w).unwrap();
        b.submit();
        let dot = |a: &[f32], b: &[f32]| -> f64 {
            a.iter().zip(b).map(|(&u, &v)| u as f64 * v as f64).sum()
        };
        let lhs = dot(&y.read_nhwc(&ctx).unwrap(), &dy);
        let rhs = dot(&x, &dx.read_nhwc(&ctx).unwrap());
        assert!(
            (lhs - rhs).abs() < 1e-4 * (1.0 + lhs.abs()),
            "{h}x{w} -> {oh}x{ow}: {lhs} vs {rhs}"
        );
    }
}

#[test]
fn add_assign_accumulates_in_place() {
    // 315 elements: one per invocation; 120: four per invocation.
    for shape in [[3, 5, 7, 3], [2, 3, 5, 4]] {
        check_add_assign(shape);
    }
}

fn check_add_assign(shape: [usize; 4]) {
    let ctx = ctx();
    let mut r = rng();
    let len = shape.iter().product();
    let a = rand_vec(&mut r, len);
    let x = rand_vec(&mut r, len);
    let at = Tensor::from_nhwc(&ctx, "acc", &a, shape).unwrap();
    let xt = Tensor::from_nhwc(&ctx, "x", &x, shape).unwrap();
    let mut rec = recorder(&ctx);
    let mut b = ctx.batch("add_assign test");
    rec.add_assign(&mut b, &at, &xt).unwrap();
    rec.add_assign(&mut b, &at, &xt).unwrap();
    b.submit();
    let want: Vec<f64> = a
        .iter()
        .zip(&x)
        .map(|(&a, &x)| (a + x + x) as f64)
        .collect();
    assert_close(&at.read_nhwc(&ctx).unwrap(), &want, 1e-7, "add_assign");
    assert_eq!(x, xt.read_nhwc(&ctx).unwrap(), "x is left alone");
}

#[test]
fn shape_mismatches_are_errors() {
    let ctx = ctx();
    let mut rec = recorder(&ctx);
    let t = |shape: [usize; 4]| Tensor::filled(&ctx, "t", shape, 1.0).unwrap();
    let a = t([2, 4, 4, 3]);
    let mut b = ctx.batch("errors");
    assert!(rec
        .activation_backward(&mut b, &a, &t([2, 4, 4, 2]), Activation::Relu)
        .is_err());
    assert!(rec.slice_channels(&mut b, &a, 2, 2).is_err());
    assert!(rec
        .max_pool_backward(&mut b, &a, &t([2, 3, 3, 3]), 3, 2, 1)
        .is_err());
    assert!(rec
        .max_pool_backward(&mut b, &a, &t([2, 2, 2, 3]), 2, 2, 2)
        .is_err());
    assert!(rec
        .max_pool_backward(&mut b, &a, &t([2, 2, 2, 3]), 2, 2, 0)
        .is_ok());
    assert!(rec.upsample_bilinear_backward(&mut b, &a, 0, 3).is_err());
    assert!(rec.add_assign(&mut b, &a, &t([2, 4, 4, 2])).is_err());
    assert!(rec.add_assign(&mut b, &a, &a).is_err());
    b.submit();
}
