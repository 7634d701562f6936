//! Every kernel against the CPU reference (`dpod_nn::reference`) on fresh random inputs, with
//! sizes that do not divide the workgroup size, batch > 1 and NaN-poisoned outputs.
use std::sync::Arc;

use dpod_gpu::GpuContext;
use dpod_nn::{
    reference, Activation, BinHead, Conv2d, ConvKind, ConvSpec, InstanceNorm, Recorder, Tensor,
};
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

fn recorder(ctx: &Arc<GpuContext>) -> Recorder {
    let mut rec = Recorder::new(ctx.clone()).unwrap();
    rec.set_poison(Some(f32::NAN));
    // Small test layers still take the uniform-window GEMM path.
    rec.set_uniform_weights_min_pixels(0);
    rec
}

#[track_caller]
fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * (1.0 + w.abs()),
            "{what}: element {i} of {}: gpu {g} vs cpu {w}",
            got.len()
        );
    }
}

struct Case {
    n: usize,
    h: usize,
    w: usize,
    cin: usize,
    cout: usize,
    k: [usize; 2],
    spec: ConvSpec,
    act: Activation,
    residual: bool,
    kind: ConvKind,
}

/// The storage / uniform-window kernels (the texture kernel switched off).
fn run_conv(ctx: &Arc<GpuContext>, r: &mut ChaCha8Rng, c: &Case) {
    run_conv_with(ctx, r, c, false);
}

/// `texture`: run the texture GEMM kernel, asserting that it ran where the adapter supports it.
fn run_conv_with(ctx: &Arc<GpuContext>, r: &mut ChaCha8Rng, c: &Case, texture: bool) {
    let g = c.spec.groups;
    let wshape = [c.cout, c.cin / g, c.k[0], c.k[1]];
    let wt = rand_vec(r, wshape.iter().product());
    let bias = rand_vec(r, c.cout);
    let x = rand_vec(r, c.n * c.h * c.w * c.cin);
    let mut spec = c.spec;
    spec.kind = Some(c.kind);
    let layer = Conv2d::with_spec(ctx, &wt, Some(&bias), wshape, spec).unwrap();
    assert_eq!(layer.kind, c.kind);
    let (oh, ow) = layer.output_size(c.h, c.w).unwrap();
    let res = c.residual.then(|| rand_vec(r, c.n * oh * ow * c.cout));
    let (want, shape) = reference::conv2d(
        &x,
        [c.n, c.h, c.w, c.cin],
        &wt,
        &bias,
        wshape,
        &spec,
        c.act,
        res.as_deref(),
    );
    assert_eq!(shape, [c.n, oh, ow, c.cout]);
    let mut rec = recorder(ctx);
    rec.set_texture_conv(texture);
    if texture && c.kind != ConvKind::Depthwise {
        assert_texture_kernel(ctx, &layer);
    }
    let xt = Tensor::from_nhwc(ctx, "x", &x, [c.n, c.h, c.w, c.cin]).unwrap();
    let rt = res
        .as_ref()
        .map(|d| Tensor::from_nhwc(ctx, "res", d, shape).unwrap());
    let mut b = ctx.batch("conv test");
    let y = rec.conv2d(&mut b, &xt, &layer, c.act, rt.as_ref()).unwrap();
    b.submit();
    let got = y.read_nhwc(ctx).unwrap();
    assert_eq!(
        rec.texture_dispatches() > 0,
        texture && layer.has_texture_weights(),
        "texture kernel choice"
    );
    let what = format!(
        "{:?} texture {texture} n{} {}x{} {}->{} k{:?} {:?} {:?} res {}",
        c.kind, c.n, c.h, c.w, c.cin, c.cout, c.k, c.spec, c.act, c.residual
    );
    assert_close(&got, &want, 2e-4, &what);
}

#[allow(clippy::too_many_arguments)]
fn case(
    n: usize,
    hw: [usize; 2],
    cin: usize,
    cout: usize,
    k: [usize; 2],
    spec: ConvSpec,
    act: Activation,
    residual: bool,
    kind: ConvKind,
) -> Case {
    Case {
        n,
        h: hw[0],
        w: hw[1],
        cin,
        cout,
        k,
        spec,
        act,
        residual,
        kind,
    }
}

#[test]
fn gemm_conv_matches_cpu() {
    let ctx = ctx();
    let mut r = rng();
    let s = ConvSpec::new;
    let asym = ConvSpec {
        stride: [2, 1],
        pad: [0, 1, 2, 0],
        dilation: [1, 2],
        groups: 1,
        kind: Option::None,
    };
    use Activation::*;
    for kind in [ConvKind::Gemm, ConvKind::GemmStorage] {
        for c in [
            case(2, [9, 11], 8, 20, [3, 3], s(1, 1, 1, 1), Relu, false, kind),
            case(3, [7, 5], 12, 16, [1, 1], s(1, 0, 1, 1), None, true, kind),
            case(
                1,
                [13, 10],
                3,
                17,
                [3, 3],
                s(2, 1, 1, 1),
                Relu6,
                false,
                kind,
            ),
            case(2, [6, 7], 5, 33, [2, 3], asym, Relu, true, kind),
            case(2, [8, 8], 4, 9, [5, 5], s(1, 4, 2, 1), None, false, kind),
            case(1, [3, 3], 16, 48, [3, 3], s(2, 0, 1, 1), Relu6, false, kind),
        ] {
            run_conv(&ctx, &mut r, &c);
        }
    }
}

/// The texture kernel needs subgroups of >= 8 invocations (lavapipe on 256-bit CPUs has them);
/// elsewhere the layer must not claim it, and the test says the kernel was not exercised.
#[track_caller]
fn assert_texture_kernel(ctx: &GpuContext, layer: &Conv2d) {
    if ctx.subgroup_min_size >= 8 {
        assert!(layer.has_texture_weights(), "layer without texture weights");
    } else {
        assert!(!layer.has_texture_weights());
        eprintln!(
            "NOTE: {} has subgroups of {} (< 8): texture GEMM kernel not exercised",
            ctx.adapter, ctx.subgroup_min_size
        );
    }
}

#[test]
fn texture_gemm_conv_matches_cpu() {
    let ctx = ctx();
    let mut r = rng();
    let s = ConvSpec::new;
    let asym = ConvSpec {
        stride: [2, 1],
        pad: [0, 1, 2, 0],
        dilation: [1, 2],
        groups: 1,
        kind: Option::None,
    };
    use Activation::*;
    for kind in [ConvKind::Gemm, ConvKind::GemmStorage] {
        for c in [
            // Under 64 output pixels the one-pixel kernel (`conv_gemm_tex1.wgsl`) runs, under
            // 2048 the 8-invocation workgroups (`main_small`), from 2048 the 64-invocation ones
            // (`main`).
            // 198 output pixels, input rows of 352 bytes: the compute copy into the texture.
            case(2, [9, 11], 8, 20, [3, 3], s(1, 1, 1, 1), Relu, false, kind),
            // 2 × 41 × 33 = 2706 output pixels: `main`, five workgroups of 512, a ragged tail.
            case(2, [41, 33], 8, 20, [3, 3], s(1, 1, 1, 1), Relu6, true, kind),
            // Rows of 1024 bytes: the transfer copy; 816 pixels, several small workgroups,
            // ragged tail.
            case(
                3,
                [17, 16],
                16,
                40,
                [3, 3],
                s(1, 1, 1, 1),
                Relu6,
                true,
                kind,
            ),
            case(3, [7, 5], 24, 16, [1, 1], s(1, 0, 1, 1), None, true, kind),
            case(
                1,
                [13, 10],
                32,
                17,
                [3, 3],
                s(2, 1, 1, 1),
                Relu6,
                false,
                kind,
            ),
            case(2, [6, 7], 8, 33, [2, 3], asym, Relu, true, kind),
            case(2, [8, 8], 16, 9, [5, 5], s(1, 4, 2, 1), None, false, kind),
            case(1, [3, 3], 64, 48, [3, 3], s(2, 0, 1, 1), Relu6, false, kind),
            case(2, [33, 31], 8, 64, [7, 7], s(2, 3, 1, 1), Relu, false, kind),
        ] {
            run_conv_with(&ctx, &mut r, &c, true);
        }
    }
}

#[test]
fn texture_gemm_follows_weight_updates_of_trainable_layers() {
    // A trainable layer's weights change in place (the optimiser); the texture copy must follow.
    let ctx = ctx();
    let mut r = rng();
    let (n, h, w, cin, cout) = (2, 6, 9, 16, 24);
    let spec = ConvSpec::new(1, 1, 1, 1);
    let x = rand_vec(&mut r, n * h * w * cin);
    let xt = Tensor::from_nhwc(&ctx, "x", &x, [n, h, w, cin]).unwrap();
    let w0 = rand_vec(&mut r, cout * cin * 9);
    let bias = rand_vec(&mut r, cout);
    let layer = Conv2d::trainable(&ctx, &w0, Some(&bias), [cout, cin, 3, 3], spec).unwrap();
    assert_texture_kernel(&ctx, &layer);
    let mut rec = recorder(&ctx);
    for step in 0..3 {
        let w1 = rand_vec(&mut r, cout * cin * 9);
        let packed = Conv2d::trainable(&ctx, &w1, Some(&bias), [cout, cin, 3, 3], spec).unwrap();
        let data = packed.weight_buffer().read(&ctx).unwrap();
        layer.weight_buffer().write(&ctx, &data).unwrap();
        rec.begin();
        let mut b = ctx.batch("trainable texture conv");
        let y = rec
            .conv2d(&mut b, &xt, &layer, Activation::None, None)
            .unwrap();
        b.submit();
        let got = y.read_nhwc(&ctx).unwrap();
        let (want, _) = reference::conv2d(
            &x,
            [n, h, w, cin],
            &w1,
            &bias,
            [cout, cin, 3, 3],
            &layer.spec,
            Activation::None,
            None,
        );
        assert_close(&got, &want, 2e-4, &format!("step {step}"));
    }
}

#[test]
fn gemm_falls_back_to_storage_weights_for_large_k() {
    let ctx = ctx();
    let mut r = rng();
    let wt = vec![0.0; 8 * 232 * 9];
    let layer = Conv2d::new(&ctx, &wt, None, [8, 232, 3, 3], 1, 1, 1, 1).unwrap();
    assert_eq!(layer.kind, ConvKind::GemmStorage);
    let small = Conv2d::new(&ctx, &wt[..8 * 200 * 9], None, [8, 200, 3, 3], 1, 1, 1, 1).unwrap();
    assert_eq!(small.kind, ConvKind::Gemm);
    let c = case(
        2,
        [5, 3],
        232,
        8,
        [3, 3],
        ConvSpec::new(1, 1, 1, 1),
        Activation::Relu,
        true,
        ConvKind::GemmStorage,
    );
    run_conv(&ctx, &mut r, &c);
}

#[test]
fn depthwise_conv_matches_cpu() {
    let ctx = ctx();
    let mut r = rng();
    use Activation::*;
    let d = ConvKind::Depthwise;
    for c in [
        case(
            2,
            [9, 11],
            12,
            12,
            [3, 3],
            ConvSpec::new(1, 1, 1, 12),
            Relu6,
            false,
            d,
        ),
        case(
            3,
            [10, 7],
            8,
            8,
            [3, 3],
            ConvSpec::new(2, 1, 1, 8),
            Relu,
            true,
            d,
        ),
        case(
            1,
            [9, 9],
            4,
            4,
            [5, 5],
            ConvSpec::new(1, 4, 2, 4),
            None,
            false,
            d,
        ),
        case(
            2,
            [17, 13],
            32,
            32,
            [3, 3],
            ConvSpec::new(1, 1, 1, 32),
            Relu6,
            true,
            d,
        ),
        case(
            1,
            [15, 22],
            20,
            20,
            [3, 3],
            ConvSpec::new(2, 1, 1, 20),
            None,
            false,
            d,
        ),
        // Stride 2 with 2 × 17 × 4 = 136 tiles: `main` (the cases above with fewer than 64
        // tiles run `main_flat`).
        case(
            2,
            [33, 29],
            16,
            16,
            [3, 3],
            ConvSpec::new(2, 1, 1, 16),
            Relu6,
            true,
            d,
        ),
        // The deep layers of a 64-px crop: 2 × 2 and 3 × 5 pixels, many channels (one tile or
        // a few, `main_flat` with a ragged last workgroup).
        case(
            1,
            [2, 2],
            52,
            52,
            [3, 3],
            ConvSpec::new(1, 1, 1, 52),
            Relu6,
            false,
            d,
        ),
        case(
            3,
            [3, 5],
            36,
            36,
            [3, 3],
            ConvSpec::new(1, 1, 1, 36),
            None,
            true,
            d,
        ),
    ] {
        // The storage kernels and, for 3x3, the texture variants.
        run_conv(&ctx, &mut r, &c);
        run_conv_with(&ctx, &mut r, &c, true);
    }
}

#[test]
fn direct_conv_matches_cpu() {
    let ctx = ctx();
    let mut r = rng();
    use Activation::*;
    let d = ConvKind::Direct;
    for c in [
        case(
            2,
            [7, 9],
            6,
            9,
            [3, 3],
            ConvSpec::new(1, 1, 1, 3),
            Relu,
            true,
            d,
        ),
        case(
            2,
            [9, 6],
            5,
            5,
            [3, 3],
            ConvSpec::new(2, 1, 1, 5),
            Relu6,
            false,
            d,
        ),
        case(
            1,
            [8, 5],
            3,
            7,
            [3, 2],
            ConvSpec::new(1, 2, 2, 1),
            None,
            false,
            d,
        ),
    ] {
        run_conv(&ctx, &mut r, &c);
    }
}

/// A convolution writing a channel slice of a wider tensor leaves the other channels as they
/// were (NaN-poisoned here), on both texture GEMM twins: Cout 6 into 13 channels at 4 (scalar
/// stores) and Cout 8 into 20 at 12 (`conv_gemm_tex_v4.wgsl`, vec4 stores), 70 and 130
/// output pixels.
#[test]
fn conv_writes_a_channel_slice_and_keeps_the_rest() {
    for (h, w, cout, ctot, off) in [(5, 7, 6, 13, 4), (5, 13, 8, 20, 12)] {
        check_conv_into_slice(h, w, cout, ctot, off);
    }
}

fn check_conv_into_slice(h: usize, w: usize, cout: usize, ctot: usize, off: usize) {
    let ctx = ctx();
    let mut r = rng();
    let (n, cin) = (2, 8);
    let wt = rand_vec(&mut r, cout * cin * 9);
    let bias = rand_vec(&mut r, cout);
    let x = rand_vec(&mut r, n * h * w * cin);
    let layer = Conv2d::new(&ctx, &wt, Some(&bias), [cout, cin, 3, 3], 1, 1, 1, 1).unwrap();
    let spec = layer.spec;
    let (want, _) = reference::conv2d(
        &x,
        [n, h, w, cin],
        &wt,
        &bias,
        [cout, cin, 3, 3],
        &spec,
        Activation::Relu,
        None,
    );
    let xt = Tensor::from_nhwc(&ctx, "x", &x, [n, h, w, cin]).unwrap();
    let out = Tensor::filled(&ctx, "out", [n, h, w, ctot], f32::NAN).unwrap();
    let mut rec = recorder(&ctx);
    let mut b = ctx.batch("slice");
    rec.conv2d_into(&mut b, &xt, &layer, Activation::Relu, None, &out, off)
        .unwrap();
    b.submit();
    let got = out.read_nhwc(&ctx).unwrap();
    for p in 0..n * h * w {
        for c in 0..ctot {
            let v = got[p * ctot + c];
            if (off..off + cout).contains(&c) {
                let e = want[p * cout + c - off];
                assert!(
                    (v - e).abs() <= 2e-4 * (1.0 + e.abs()),
                    "Cout {cout} at {off} of {ctot}: pixel {p} channel {c}: {v} vs {e}"
                );
            } else {
                assert!(
                    v.is_nan(),
                    "pixel {p} channel {c} outside the slice was written"
                );
            }
        }
    }
}

#[test]
fn elementwise_pooling_and_resize_match_cpu() {
    // 5 channels: the one-channel kernels; 8: the channel-quad ones (resize, concatenation).
    for shape in [[3, 9, 7, 5], [2, 9, 7, 8]] {
        check_elementwise_pooling_and_resize(shape);
    }
}

fn check_elementwise_pooling_and_resize(shape: [usize; 4]) {
    let ctx = ctx();
    let mut r = rng();
    let x = rand_vec(&mut r, shape.iter().product::<usize>());
    let y = rand_vec(&mut r, x.len());
    let xt = Tensor::from_nhwc(&ctx, "x", &x, shape).unwrap();
    let yt = Tensor::from_nhwc(
        &ctx,
        "y",
        &(y.iter().map(|v| v * 8.0).collect::<Vec<_>>()),
        shape,
    )
    .unwrap();
    let mut rec = recorder(&ctx);
    let mut b = ctx.batch("misc");
    let relu = rec.activation(&mut b, &xt, Activation::Relu).unwrap();
    let relu6 = rec.activation(&mut b, &yt, Activation::Relu6).unwrap();
    let sum = rec.add(&mut b, &xt, &yt, Activation::None).unwrap();
    let mp = rec.max_pool(&mut b, &xt, 3, 2, 1).unwrap();
    let mp2 = rec.max_pool(&mut b, &xt, 2, 2, 0).unwrap();
    let gap = rec.global_avg_pool(&mut b, &xt).unwrap();
    let up = rec.upsample_bilinear(&mut b, &xt, 20, 13).unwrap();
    let down = rec.upsample_bilinear(&mut b, &xt, 4, 3).unwrap();
    let cat = rec.concat(&mut b, &[&xt, &relu, &xt]).unwrap();
    b.submit();
    let y8: Vec<f32> = y.iter().map(|v| v * 8.0).collect();
    assert_close(
        &relu.read_nhwc(&ctx).unwrap(),
        &reference::activation(&x, Activation::Relu),
        0.0,
        "relu",
    );
    assert_close(
        &relu6.read_nhwc(&ctx).unwrap(),
        &reference::activation(&y8, Activation::Relu6),
        0.0,
        "relu6",
    );
    let want_sum: Vec<f32> = x.iter().zip(&y8).map(|(a, b)| a + b).collect();
    assert_close(&sum.read_nhwc(&ctx).unwrap(), &want_sum, 1e-6, "add");
    let (want, s) = reference::max_pool(&x, shape, 3, 2, 1);
    assert_eq!(mp.shape(), s);
    assert_close(&mp.read_nhwc(&ctx).unwrap(), &want, 0.0, "max pool 3/2/1");
    let (want, s) = reference::max_pool(&x, shape, 2, 2, 0);
    assert_eq!(mp2.shape(), s);
    assert_close(&mp2.read_nhwc(&ctx).unwrap(), &want, 0.0, "max pool 2/2/0");
    assert_close(
        &gap.read_nhwc(&ctx).unwrap(),
        &reference::global_avg_pool(&x, shape),
        1e-5,
        "avg pool",
    );
    assert_close(
        &up.read_nhwc(&ctx).unwrap(),
        &reference::upsample_bilinear(&x, shape, 20, 13),
        1e-5,
        "upsample",
    );
    assert_close(
        &down.read_nhwc(&ctx).unwrap(),
        &reference::upsample_bilinear(&x, shape, 4, 3),
        1e-5,
        "downsample",
    );
    let got = cat.read_nhwc(&ctx).unwrap();
    let rl = reference::activation(&x, Activation::Relu);
    let c = shape[3];
    for p in 0..x.len() / c {
        assert_eq!(&got[p * 3 * c..p * 3 * c + c], &x[p * c..(p + 1) * c]);
        assert_eq!(
            &got[p * 3 * c + c..p * 3 * c + 2 * c],
            &rl[p * c..(p + 1) * c]
        );
        assert_eq!(
            &got[p * 3 * c + 2 * c..(p + 1) * 3 * c],
            &x[p * c..(p + 1) * c]
        );
    }
}

#[test]
fn bilinear_matches_pytorch_values() {
    // torch.nn.functional.interpolate(torch.tensor([[[[1., 2.], [3., 4.]]]]), size=(4, 4),
    // mode="bilinear", align_corners=False)
    let want = [
        1.0, 1.25, 1.75, 2.0, 1.5, 1.75, 2.25, 2.5, 2.5, 2.75, 3.25, 3.5, 3.0, 3.25, 3.75, 4.0,
    ];
    let ctx = ctx();
    let xt = Tensor::from_nchw(&ctx, "x", &[1.0, 2.0, 3.0, 4.0], [1, 1, 2, 2]).unwrap();
    let mut rec = recorder(&ctx);
    let mut b = ctx.batch("bilinear");
    let up = rec.upsample_bilinear(&mut b, &xt, 4, 4).unwrap();
    b.submit();
    assert_close(
        &up.read_nchw(&ctx).unwrap(),
        &want,
        1e-6,
        "bilinear 2x2 -> 4x4",
    );
}

#[test]
fn instance_norm_matches_cpu() {
    let ctx = ctx();
    let mut r = rng();
    let shape = [3, 11, 6, 7];
    let x: Vec<f32> = rand_vec(&mut r, shape.iter().product::<usize>())
        .iter()
        .map(|v| v * 3.0 + 1.5)
        .collect();
    let gamma = rand_vec(&mut r, 7);
    let beta = rand_vec(&mut r, 7);
    let norm = InstanceNorm::new(&ctx, 7, Some(&gamma), Some(&beta), 1e-5).unwrap();
    let xt = Tensor::from_nhwc(&ctx, "x", &x, shape).unwrap();
    let mut rec = recorder(&ctx);
    let mut b = ctx.batch("instnorm");
    let y = rec
        .instance_norm(&mut b, &xt, &norm, Activation::Relu)
        .unwrap();
    b.submit();
    let want = reference::instance_norm(&x, shape, &gamma, &beta, 1e-5, Activation::Relu);
    assert_close(&y.read_nhwc(&ctx).unwrap(), &want, 1e-4, "instance norm");
}

#[test]
fn softmax_and_argmax_match_cpu() {
    let ctx = ctx();
    let mut r = rng();
    for c in [2usize, 7, 33] {
        let shape = [2, 5, 13, c];
        let x: Vec<f32> = rand_vec(&mut r, shape.iter().product::<usize>())
            .iter()
            .map(|v| v * 6.0)
            .collect();
        let xt = Tensor::from_nhwc(&ctx, "x", &x, shape).unwrap();
        let mut rec = recorder(&ctx);
        let mut b = ctx.batch("softmax");
        let sm = rec.softmax(&mut b, &xt).unwrap();
        let am = rec.argmax(&mut b, &xt).unwrap();
        b.submit();
        assert_close(
            &sm.read_nhwc(&ctx).unwrap(),
            &reference::softmax(&x, c),
            1e-5,
            "softmax",
        );
        let want = reference::argmax_with_neighbours(&x, c);
        let idx = am.index.read(&ctx).unwrap();
        let prob = am.prob.read(&ctx).unwrap();
        for (i, (wi, wp)) in want.iter().enumerate() {
            assert_eq!(idx[i], *wi, "argmax of pixel {i}");
            assert!((prob[i] - wp[1]).abs() < 1e-5, "argmax prob of pixel {i}");
        }
    }
}

#[test]
fn fused_bin_head_matches_cpu() {
    let ctx = ctx();
    let mut r = rng();
    for (n, h, w, f, bins) in [
        (2usize, 7usize, 9usize, 8usize, 37usize),
        (1, 5, 5, 16, 256),
        (3, 3, 1, 4, 16),
        // The shipped heads: 16 features, 32 bins (no padding: the argmax can be the last bin).
        (2, 9, 11, 16, 32),
    ] {
        let x = rand_vec(&mut r, n * h * w * f);
        let wt: Vec<f32> = rand_vec(&mut r, bins * f).iter().map(|v| v * 3.0).collect();
        let bias = rand_vec(&mut r, bins);
        let head = BinHead::new(&ctx, &wt, Some(&bias), bins, f).unwrap();
        let xt = Tensor::from_nhwc(&ctx, "x", &x, [n, h, w, f]).unwrap();
        let mut rec = recorder(&ctx);
        let mut b = ctx.batch("head");
        let pred = rec.bin_head(&mut b, &xt, &head).unwrap();
        b.submit();
        let logits = reference::linear(&x, f, &wt, &bias, bins);
        let want = reference::argmax_with_neighbours(&logits, bins);
        let idx = pred.index.read(&ctx).unwrap();
        let prob = pred.prob.read(&ctx).unwrap();
        for (i, (wi, wp)) in want.iter().enumerate() {
            // A near-tie may flip the argmax under float rounding; then the probabilities agree.
            let px = &logits[i * bins..(i + 1) * bins];
            if idx[i] != *wi {
                let d = (px[idx[i] as usize] - px[*wi as usize]).abs();
                assert!(d < 1e-4, "pixel {i}: argmax {} vs {wi}", idx[i]);
                continue;
            }
            for k in 0..3 {
                let g = prob[3 * i + k];
                assert!(
                    (g - wp[k]).abs() < 1e-5,
                    "pixel {i} prob {k}: {g} vs {}",
                    wp[k]
                );
            }
        }
    }
}

#[test]
fn every_nn_shader_validates_with_naga() {
    let mut n = 0;
    for (path, source) in dpod_gpu::shaders::SHADERS
        .iter()
        .filter(|(p, _)| p.starts_with("nn/"))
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
    assert!(n >= 15, "only {n} nn shaders embedded");
}
