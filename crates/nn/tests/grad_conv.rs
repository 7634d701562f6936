//! Convolution backward: the f64 reference against central finite differences, and the GPU
//! kernels (dX, dW, db of every kind) against the reference on fresh random inputs, with
//! sizes that do not divide the workgroup size, batch > 1 and NaN-poisoned outputs.
use std::sync::Arc;

use dpod_gpu::{GpuBuffer, GpuContext};
use dpod_nn::grad_reference::conv as gref;
use dpod_nn::{Conv2d, ConvKind, ConvSpec, Recorder, Tensor};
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

fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Every element within `tol * (1 + max |want|)`: relative to the tensor's scale.
#[track_caller]
fn assert_close(got: &[f32], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let scale = 1.0 + want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= tol * scale,
            "{what}: element {i} of {}: gpu {g} vs reference {w}",
            got.len()
        );
    }
}

#[derive(Clone, Copy, Debug)]
struct Case {
    n: usize,
    hw: [usize; 2],
    cin: usize,
    cout: usize,
    k: [usize; 2],
    spec: ConvSpec,
}

fn case(n: usize, hw: [usize; 2], cin: usize, cout: usize, k: [usize; 2], spec: ConvSpec) -> Case {
    Case {
        n,
        hw,
        cin,
        cout,
        k,
        spec,
    }
}

fn spec(stride: [usize; 2], pad: [usize; 4], dilation: [usize; 2], groups: usize) -> ConvSpec {
    ConvSpec {
        stride,
        pad,
        dilation,
        groups,
        kind: None,
    }
}

impl Case {
    fn xshape(&self) -> [usize; 4] {
        [self.n, self.hw[0], self.hw[1], self.cin]
    }
    fn wshape(&self) -> [usize; 4] {
        [self.cout, self.cin / self.spec.groups, self.k[0], self.k[1]]
    }
}

#[test]
fn reference_backward_matches_finite_differences() {
    let mut r = rng();
    let s = ConvSpec::new;
    let cases = [
        case(2, [5, 6], 3, 4, [3, 3], s(1, 1, 1, 1)),
        case(1, [7, 6], 4, 3, [3, 3], s(2, 1, 1, 1)),
        case(1, [7, 7], 2, 2, [3, 3], s(1, 2, 2, 1)),
        case(
            2,
            [5, 5],
            4,
            6,
            [3, 2],
            spec([2, 1], [0, 1, 1, 0], [1, 1], 2),
        ),
        case(1, [6, 6], 4, 4, [3, 3], s(2, 1, 1, 4)),
        case(2, [5, 4], 3, 2, [1, 1], s(2, 0, 1, 1)),
    ];
    for c in &cases {
        let (xs, ws) = (c.xshape(), c.wshape());
        let x = f64s(&rand_vec(&mut r, xs.iter().product()));
        let w = f64s(&rand_vec(&mut r, ws.iter().product()));
        let bias = f64s(&rand_vec(&mut r, c.cout));
        let (y, _) = gref::conv2d(&x, xs, &w, Some(&bias), ws, &c.spec);
        let dy = f64s(&rand_vec(&mut r, y.len()));
        let loss = |x: &[f64], w: &[f64], b: &[f64]| -> f64 {
            let (y, _) = gref::conv2d(x, xs, w, Some(b), ws, &c.spec);
            y.iter().zip(&dy).map(|(a, b)| a * b).sum()
        };
        let (dx, dw, db) = gref::conv2d_backward(&x, xs, &w, ws, &dy, &c.spec);
        let eps = 1e-5;
        let fd = |v: &[f64], i: usize, f: &dyn Fn(&[f64]) -> f64| -> f64 {
            let mut p = v.to_vec();
            p[i] += eps;
            let lp = f(&p);
            p[i] -= 2.0 * eps;
            (lp - f(&p)) / (2.0 * eps)
        };
        let check = |name: &str, got: &[f64], v: &[f64], f: &dyn Fn(&[f64]) -> f64| {
            for (i, &g) in got.iter().enumerate() {
                let want = fd(v, i, f);
                assert!(
                    (g - want).abs() <= 1e-6 * (1.0 + want.abs()),
                    "{c:?} {name}[{i}]: analytic {g} vs finite difference {want}"
                );
            }
        };
        check("dx", &dx, &x, &|p| loss(p, &w, &bias));
        check("dw", &dw, &w, &|p| loss(&x, p, &bias));
        check("db", &db, &bias, &|p| loss(&x, &w, p));
    }
}

struct GpuGrads {
    dx: Vec<f32>,
    grad_w: Vec<f32>,
    grad_b: Vec<f32>,
}

/// Runs both backward ops of `layer` once (grad buffers pre-filled with `w0` / `b0`), with the
/// texture GEMM kernel enabled or not.
#[allow(clippy::too_many_arguments)]
fn gpu_backward(
    ctx: &Arc<GpuContext>,
    layer: &Conv2d,
    x: &[f32],
    xs: [usize; 4],
    dy: &[f32],
    w0: &[f32],
    b0: &[f32],
    texture: bool,
) -> GpuGrads {
    let (oh, ow) = layer.output_size(xs[1], xs[2]).unwrap();
    let mut rec = Recorder::new(ctx.clone()).unwrap();
    rec.set_poison(Some(f32::NAN));
    rec.set_texture_conv(texture);
    let xt = Tensor::from_nhwc(ctx, "x", x, xs).unwrap();
    let dyt = Tensor::from_nhwc(ctx, "dy", dy, [xs[0], oh, ow, layer.cout]).unwrap();
    let gw = GpuBuffer::from_vec(ctx, "grad w", w0).unwrap();
    let gb = GpuBuffer::from_vec(ctx, "grad b", b0).unwrap();
    let mut b = ctx.batch("conv backward test");
    let dx = rec.conv2d_backward_input(&mut b, &dyt, layer, xs).unwrap();
    let dx_texture = rec.texture_dispatches() > 0;
    rec.conv2d_backward_params(&mut b, &xt, &dyt, layer, &gw, Some(&gb))
        .unwrap();
    let dw_texture = rec.texture_dispatches() > usize::from(dx_texture);
    b.submit();
    // dX runs the texture GEMM kernel for dense stride-1 layers with Cout % 8 == 0 and padding
    // within the dilated kernel, where the adapter has subgroups of >= 8.
    // dW runs it for dense layers with Cin % 8 == 0 and Cout % 16 == 0.
    let s = &layer.spec;
    let dense = texture
        && ctx.subgroup_min_size >= 8
        && matches!(layer.kind, ConvKind::Gemm | ConvKind::GemmStorage);
    let expect_dx = dense
        && s.stride == [1, 1]
        && layer.cout.is_multiple_of(8)
        && s.pad[0] <= s.dilation[0] * (layer.kh - 1)
        && s.pad[2] <= s.dilation[1] * (layer.kw - 1);
    // 3x3 depthwise stride-1 dX runs the texture depthwise kernel (no subgroups needed).
    let expect_dx = expect_dx
        || (texture
            && layer.kind == ConvKind::Depthwise
            && [layer.kh, layer.kw] == [3, 3]
            && s.dilation == [1, 1]
            && s.stride == [1, 1]
            && s.pad[0] <= 2
            && s.pad[2] <= 2);
    let dw3 = texture
        && layer.kind == ConvKind::Depthwise
        && [layer.kh, layer.kw] == [3, 3]
        && s.dilation == [1, 1]
        && s.stride[0] == s.stride[1]
        && s.stride[0] <= 2;
    let expect_dw = (dense && layer.cin.is_multiple_of(8) && layer.cout.is_multiple_of(16)) || dw3;
    assert_eq!(
        (dx_texture, dw_texture),
        (expect_dx, expect_dw),
        "texture {texture}: (dX, dW) kernel choice for {:?} {} -> {}",
        s,
        layer.cin,
        layer.cout
    );
    GpuGrads {
        dx: dx.read_nhwc(ctx).unwrap(),
        grad_w: gw.read(ctx).unwrap(),
        grad_b: gb.read(ctx).unwrap(),
    }
}

fn run_case(ctx: &Arc<GpuContext>, r: &mut ChaCha8Rng, c: &Case, kind: ConvKind) {
    let (xs, ws) = (c.xshape(), c.wshape());
    let w = rand_vec(r, ws.iter().product());
    let bias = rand_vec(r, c.cout);
    let x = rand_vec(r, xs.iter().product());
    let mut sp = c.spec;
    sp.kind = Some(kind);
    let layer = Conv2d::trainable(ctx, &w, Some(&bias), ws, sp).unwrap();
    assert_eq!(layer.kind, kind);
    let (oh, ow) = layer.output_size(xs[1], xs[2]).unwrap();
    let dy = rand_vec(r, xs[0] * oh * ow * c.cout);
    let (dx_ref, dw_ref, db_ref) =
        gref::conv2d_backward(&f64s(&x), xs, &f64s(&w), ws, &f64s(&dy), &c.spec);
    // The reference gradients in the layer's packed layout (padding entries 0).
    let dw32: Vec<f32> = dw_ref.iter().map(|&v| v as f32).collect();
    let db32: Vec<f32> = db_ref.iter().map(|&v| v as f32).collect();
    let packed = Conv2d::trainable(ctx, &dw32, Some(&db32), ws, sp).unwrap();
    let dw_packed = packed.weight_buffer().read(ctx).unwrap();
    let db_packed = packed.bias_buffer().read(ctx).unwrap();
    let w0 = rand_vec(r, layer.weight_buffer().len());
    let b0 = rand_vec(r, layer.bias_buffer().len());
    for texture in [false, true] {
        let got = gpu_backward(ctx, &layer, &x, xs, &dy, &w0, &b0, texture);
        let what = format!("{kind:?} texture {texture} {c:?}");
        assert_close(&got.dx, &dx_ref, 1e-4, &format!("dx {what}"));
        // += semantics: the pre-filled values stay, padding entries get exactly zero gradient.
        let dw_scale = 1.0 + dw_ref.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (i, ((&g, &p), &d)) in got.grad_w.iter().zip(&w0).zip(&dw_packed).enumerate() {
            let want = p as f64 + d as f64;
            assert!(
                (g as f64 - want).abs() <= 1e-4 * (dw_scale + 1.0),
                "dw {what}: packed element {i}: gpu {g} vs {want}"
            );
        }
        let db_scale = 1.0 + db_ref.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for (i, ((&g, &p), &d)) in got.grad_b.iter().zip(&b0).zip(&db_packed).enumerate() {
            let want = p as f64 + d as f64;
            assert!(
                (g as f64 - want).abs() <= 1e-4 * (db_scale + 1.0),
                "db {what}: element {i}: gpu {g} vs {want}"
            );
        }
    }
}

#[test]
fn dense_backward_matches_reference() {
    let ctx = ctx();
    let mut r = rng();
    let s = ConvSpec::new;
    let asym = spec([2, 1], [0, 1, 2, 0], [1, 2], 1);
    for c in [
        case(2, [9, 11], 8, 20, [3, 3], s(1, 1, 1, 1)),
        case(3, [7, 5], 12, 16, [1, 1], s(1, 0, 1, 1)),
        case(1, [13, 10], 3, 17, [3, 3], s(2, 1, 1, 1)),
        case(2, [6, 7], 5, 33, [2, 3], asym),
        case(2, [8, 8], 4, 9, [5, 5], s(1, 4, 2, 1)),
        case(2, [11, 9], 3, 8, [7, 7], s(2, 3, 1, 1)),
        case(2, [6, 5], 16, 2, [1, 1], s(1, 0, 1, 1)),
        case(2, [10, 9], 8, 12, [1, 1], s(2, 0, 1, 1)),
        case(1, [3, 3], 16, 48, [3, 3], s(2, 0, 1, 1)),
        case(2, [9, 7], 20, 24, [3, 3], s(2, 1, 1, 1)),
        // Stride 1, Cout % 8 == 0: dX as a convolution by the texture kernel.
        case(2, [9, 11], 16, 24, [3, 3], s(1, 1, 1, 1)),
        case(2, [17, 16], 32, 32, [3, 3], s(1, 1, 1, 1)),
        case(2, [8, 8], 5, 8, [5, 5], s(1, 4, 2, 1)),
        case(
            1,
            [7, 9],
            8,
            16,
            [2, 3],
            spec([1, 1], [0, 1, 2, 0], [1, 2], 1),
        ),
        // Padding beyond the kernel: the transposed-GEMM kernel even with textures on.
        case(1, [5, 4], 8, 8, [3, 3], s(1, 3, 1, 1)),
        // Cout % 16 == 0: dW by the texture kernel, with stride, dilation, padding, 1x1.
        case(2, [9, 7], 8, 16, [3, 3], s(2, 1, 1, 1)),
        case(2, [10, 13], 16, 32, [5, 5], s(1, 4, 2, 1)),
        case(3, [7, 5], 24, 16, [1, 1], s(1, 0, 1, 1)),
        // dW texture kernel: 8-wide workgroups (few taps x ci octets) over many pixels, chunks
        // ending mid-row; 64-wide ones on rows 1 and 2 pixels wide.
        case(2, [33, 31], 16, 32, [1, 1], s(1, 0, 1, 1)),
        case(3, [3, 2], 64, 16, [3, 3], s(1, 1, 1, 1)),
        case(2, [5, 1], 16, 48, [3, 3], s(2, 1, 1, 1)),
        case(
            1,
            [11, 9],
            8,
            16,
            [2, 3],
            spec([2, 1], [0, 1, 2, 0], [1, 2], 1),
        ),
    ] {
        run_case(&ctx, &mut r, &c, ConvKind::GemmStorage);
    }
}

#[test]
fn depthwise_and_grouped_backward_match_reference() {
    let ctx = ctx();
    let mut r = rng();
    let s = ConvSpec::new;
    for c in [
        case(2, [9, 11], 12, 12, [3, 3], s(1, 1, 1, 12)),
        case(2, [10, 7], 8, 8, [3, 3], s(2, 1, 1, 8)),
        case(1, [7, 8], 4, 4, [5, 5], s(1, 4, 2, 4)),
        case(
            2,
            [9, 9],
            16,
            16,
            [3, 3],
            spec([2, 2], [0, 1, 0, 1], [1, 1], 16),
        ),
        // 3x3 stride 1: dX by the texture depthwise kernel, padding 1, asymmetric, 2.
        case(2, [17, 13], 32, 32, [3, 3], s(1, 1, 1, 32)),
        case(
            1,
            [7, 9],
            8,
            8,
            [3, 3],
            spec([1, 1], [0, 1, 2, 0], [1, 1], 8),
        ),
        case(1, [6, 5], 16, 16, [3, 3], s(1, 2, 1, 16)),
    ] {
        run_case(&ctx, &mut r, &c, ConvKind::Depthwise);
        run_case(&ctx, &mut r, &c, ConvKind::Direct);
    }
    for c in [
        case(2, [7, 6], 4, 6, [3, 3], s(1, 1, 1, 2)),
        case(1, [8, 9], 6, 9, [3, 3], s(2, 1, 1, 3)),
        case(2, [6, 6], 3, 3, [3, 3], s(1, 1, 1, 3)),
        case(2, [5, 5], 5, 7, [3, 3], s(1, 1, 1, 1)),
        case(
            1,
            [7, 5],
            4,
            8,
            [3, 2],
            spec([1, 2], [1, 0, 2, 1], [2, 1], 4),
        ),
    ] {
        run_case(&ctx, &mut r, &c, ConvKind::Direct);
    }
}

#[test]
fn trainable_picks_storage_kinds_and_read_params_round_trips() {
    let ctx = ctx();
    let mut r = rng();
    let s = ConvSpec::new;
    for (c, kind) in [
        (
            case(1, [4, 4], 232, 8, [3, 3], s(1, 1, 1, 1)),
            ConvKind::GemmStorage,
        ),
        (
            case(1, [4, 4], 3, 2, [7, 7], s(2, 3, 1, 1)),
            ConvKind::GemmStorage,
        ),
        (
            case(1, [4, 4], 12, 12, [3, 3], s(1, 1, 1, 12)),
            ConvKind::Depthwise,
        ),
        (
            case(1, [4, 4], 6, 4, [3, 3], s(1, 1, 1, 2)),
            ConvKind::Direct,
        ),
        (
            case(1, [4, 4], 3, 3, [3, 3], s(1, 1, 1, 3)),
            ConvKind::Direct,
        ),
    ] {
        let ws = c.wshape();
        let w = rand_vec(&mut r, ws.iter().product());
        let bias = rand_vec(&mut r, c.cout);
        let layer = Conv2d::trainable(&ctx, &w, Some(&bias), ws, c.spec).unwrap();
        assert_eq!(layer.kind, kind, "{c:?}");
        let (w2, b2) = layer.read_params(&ctx).unwrap();
        assert_eq!(w2, w, "{c:?}");
        assert_eq!(b2, bias, "{c:?}");
        let (_, b3) = Conv2d::trainable(&ctx, &w, None, ws, c.spec)
            .unwrap()
            .read_params(&ctx)
            .unwrap();
        assert_eq!(b3, vec![0.0; c.cout]);
    }
    let mut gemm = s(1, 1, 1, 1);
    gemm.kind = Some(ConvKind::Gemm);
    assert!(Conv2d::trainable(&ctx, &[0.0; 36], None, [4, 1, 3, 3], gemm).is_err());
}

#[test]
fn backward_is_deterministic_and_rejects_bad_shapes() {
    let ctx = ctx();
    let mut r = rng();
    let c = case(2, [12, 10], 16, 24, [3, 3], ConvSpec::new(1, 1, 1, 1));
    let (xs, ws) = (c.xshape(), c.wshape());
    let layer = Conv2d::trainable(
        &ctx,
        &rand_vec(&mut r, ws.iter().product()),
        None,
        ws,
        c.spec,
    )
    .unwrap();
    let x = rand_vec(&mut r, xs.iter().product());
    let dy = rand_vec(&mut r, 2 * 12 * 10 * 24);
    let w0 = vec![0.0; layer.weight_buffer().len()];
    let b0 = vec![0.0; layer.bias_buffer().len()];
    let a = gpu_backward(&ctx, &layer, &x, xs, &dy, &w0, &b0, true);
    let b = gpu_backward(&ctx, &layer, &x, xs, &dy, &w0, &b0, true);
    let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.dx), bits(&b.dx));
    assert_eq!(bits(&a.grad_w), bits(&b.grad_w));
    assert_eq!(bits(&a.grad_b), bits(&b.grad_b));

    let mut rec = Recorder::new(ctx.clone()).unwrap();
    let xt = Tensor::from_nhwc(&ctx, "x", &x, xs).unwrap();
    let bad_dy = Tensor::filled(&ctx, "dy", [2, 12, 9, 24], 0.0).unwrap();
    let dyt = Tensor::from_nhwc(&ctx, "dy", &dy, [2, 12, 10, 24]).unwrap();
    let gw = GpuBuffer::<f32>::zeros(&ctx, "gw", &[layer.weight_buffer().len()]).unwrap();
    let short = GpuBuffer::<f32>::zeros(&ctx, "short", &[7]).unwrap();
    let mut bt = ctx.batch("bad shapes");
    assert!(rec
        .conv2d_backward_input(&mut bt, &bad_dy, &layer, xs)
        .is_err());
    assert!(rec
        .conv2d_backward_input(&mut bt, &dyt, &layer, [2, 12, 10, 8])
        .is_err());
    assert!(rec
        .conv2d_backward_params(&mut bt, &xt, &bad_dy, &layer, &gw, None)
        .is_err());
    assert!(rec
        .conv2d_backward_params(&mut bt, &xt, &dyt, &layer, &short, None)
        .is_err());
    assert!(rec
        .conv2d_backward_params(&mut bt, &xt, &dyt, &layer, &gw, Some(&short))
        .is_err());
}
