//! Convolution throughput per layer shape: median wall time of one submitted-and-waited batch
//! holding `REPS` identical dispatches, divided by `REPS`, and GFLOP/s (2 x multiply-adds).
//! `cargo bench -p dpod-nn --bench conv` (set `DPOD_BENCH_FILTER` to run matching shapes only).
//! Dense layers the texture GEMM kernel can run are timed with it (`Texture`) and without.
use dpod_gpu::GpuContext;
use dpod_nn::io::TensorFile;
use dpod_nn::{fold_batch_norm, Activation, BinHead, Conv2d, ConvSpec, Recorder, Tensor};

struct Shape {
    name: &'static str,
    n: usize,
    hw: usize,
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    groups: usize,
}

/// CPU seconds used by this process so far (all threads, from /proc/self/stat; 0 elsewhere).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return 0.0;
    };
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = f.get(11).and_then(|v| v.parse().ok()).unwrap_or(0.0)
        + f.get(12).and_then(|v| v.parse().ok()).unwrap_or(0.0);
    ticks / 100.0
}

fn main() {
    let ctx = GpuContext::shared().expect("a GPU adapter");
    println!("adapter: {}", ctx.adapter);
    let filter = std::env::var("DPOD_BENCH_FILTER").unwrap_or_default();
    let mut shapes = Vec::new();
    for n in [1, 8] {
        shapes.push(Shape {
            name: "3x3 64->64 @32x32",
            n,
            hw: 32,
            cin: 64,
            cout: 64,
            k: 3,
            stride: 1,
            groups: 1,
        });
        shapes.push(Shape {
            name: "3x3 3->64 s2 @128x128",
            n,
            hw: 128,
            cin: 3,
            cout: 64,
            k: 3,
            stride: 2,
            groups: 1,
        });
        shapes.push(Shape {
            name: "1x1 256->256 @16x16",
            n,
            hw: 16,
            cin: 256,
            cout: 256,
            k: 1,
            stride: 1,
            groups: 1,
        });
        shapes.push(Shape {
            name: "1x1 16->32 @64x64",
            n,
            hw: 64,
            cin: 16,
            cout: 32,
            k: 1,
            stride: 1,
            groups: 1,
        });
        shapes.push(Shape {
            name: "3x3 32->16 @64x64",
            n,
            hw: 64,
            cin: 32,
            cout: 16,
            k: 3,
            stride: 1,
            groups: 1,
        });
        shapes.push(Shape {
            name: "dw3x3 144 @32x32",
            n,
            hw: 32,
            cin: 144,
            cout: 144,
            k: 3,
            stride: 1,
            groups: 144,
        });
    }
    println!(
        "{:<26} {:>5} {:>10} {:>10} {:>8}",
        "layer", "batch", "median ms", "GFLOP/s", "kernel"
    );
    for s in shapes.iter().filter(|s| s.name.contains(&filter)) {
        let wlen = s.cout * (s.cin / s.groups) * s.k * s.k;
        let w: Vec<f32> = (0..wlen)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
            .collect();
        let bias = vec![0.1; s.cout];
        let layer = Conv2d::new(
            &ctx,
            &w,
            Some(&bias),
            [s.cout, s.cin / s.groups, s.k, s.k],
            s.stride,
            s.k / 2,
            1,
            s.groups,
        )
        .unwrap();
        let x: Vec<f32> = (0..s.n * s.hw * s.hw * s.cin)
            .map(|i| ((i * 13 % 29) as f32) * 0.03)
            .collect();
        let xt = Tensor::from_nhwc(&ctx, "x", &x, [s.n, s.hw, s.hw, s.cin]).unwrap();
        let modes: &[bool] = if layer.has_texture_weights() {
            &[false, true]
        } else {
            &[false]
        };
        for &texture in modes {
            let mut rec = Recorder::new(ctx.clone()).unwrap();
            rec.set_uniform_weights_min_pixels(0);
            rec.set_texture_conv(texture);
            let flops = layer.flops(s.n, s.hw, s.hw);
            let reps = ((2e9 / flops) as usize).clamp(1, 20);
            let mut times = Vec::new();
            let mut cpu = 0.0;
            for it in 0..6 {
                rec.begin();
                let mut b = ctx.batch("bench");
                let mut outs = Vec::new();
                for _ in 0..reps {
                    outs.push(
                        rec.conv2d(&mut b, &xt, &layer, Activation::Relu, None)
                            .unwrap(),
                    );
                }
                let t = std::time::Instant::now();
                let c0 = cpu_seconds();
                b.submit();
                ctx.wait_idle().unwrap();
                if it > 0 {
                    times.push(t.elapsed().as_secs_f64() / reps as f64);
                    cpu += (cpu_seconds() - c0) / reps as f64;
                }
            }
            times.sort_by(|a, b| a.total_cmp(b));
            let med = times[times.len() / 2];
            let cpu = cpu / times.len() as f64;
            println!(
                "{:<26} {:>5} {:>10.3} {:>10.2} {:>12.2} {:>8}",
                s.name,
                s.n,
                med * 1e3,
                flops / med / 1e9,
                if cpu > 0.0 {
                    flops / cpu / 1e9
                } else {
                    f64::NAN
                },
                if texture {
                    "Texture".to_string()
                } else {
                    format!("{:?}", layer.kind)
                }
            );
        }
    }
    // Fused head: 1x1 conv 64 -> 256 bins + per-pixel softmax / argmax at 64x64.
    if "bin head".contains(&filter) || filter.is_empty() {
        let (n, hw, f, bins) = (1, 64, 64, 256);
        let w: Vec<f32> = (0..bins * f)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
            .collect();
        let head = BinHead::new(&ctx, &w, None, bins, f).unwrap();
        let x: Vec<f32> = (0..n * hw * hw * f)
            .map(|i| ((i * 13 % 29) as f32) * 0.03)
            .collect();
        let xt = Tensor::from_nhwc(&ctx, "x", &x, [n, hw, hw, f]).unwrap();
        let mut rec = Recorder::new(ctx.clone()).unwrap();
        let flops = 2.0 * (n * hw * hw * f * bins) as f64;
        let mut times = Vec::new();
        for it in 0..6 {
            rec.begin();
            let mut b = ctx.batch("bench head");
            let _p = rec.bin_head(&mut b, &xt, &head).unwrap();
            let t = std::time::Instant::now();
            b.submit();
            ctx.wait_idle().unwrap();
            if it > 0 {
                times.push(t.elapsed().as_secs_f64());
            }
        }
        times.sort_by(|a, b| a.total_cmp(b));
        let med = times[times.len() / 2];
        println!(
            "{:<26} {:>5} {:>10.3} {:>10.2} {:>12} {:>8}",
            "bin head 64->256 @64x64",
            n,
            med * 1e3,
            flops / med / 1e9,
            "-",
            "head"
        );
    }
    if "mobilenet".contains(&filter) || filter.is_empty() {
        mobilenet(&ctx);
    }
}

/// MobileNetV2 `features` (pretrained weights from the shared data, BN folded) at 128x128,
/// batch 8, as one submission per pass; skipped without the data.
fn mobilenet(ctx: &std::sync::Arc<GpuContext>) {
    let dir = std::env::var("DPOD_DATA").unwrap_or_else(|_| {
        concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data").to_string()
    });
    let Ok(f) = TensorFile::load(format!("{dir}/pretrained/mobilenetv2_features.safetensors"))
    else {
        println!("mobilenet: SKIPPED (no data)");
        return;
    };
    let layer = |conv: &str, bn: &str, stride: usize| {
        let (s, w) = f.get(&format!("{conv}.weight")).unwrap();
        let g = |n: &str| f.get(&format!("{bn}.{n}")).unwrap().1;
        let (w, b) = fold_batch_norm(
            w,
            None,
            g("weight"),
            g("bias"),
            g("running_mean"),
            g("running_var"),
            1e-5,
        );
        let groups = if s[1] == 1 { s[0] } else { 1 };
        let mut spec = ConvSpec::new(stride, s[2] / 2, 1, groups);
        if groups == 1 && std::env::var("DPOD_BENCH_STORAGE").is_ok_and(|v| v == "1") {
            spec.kind = Some(dpod_nn::ConvKind::GemmStorage);
        }
        Conv2d::with_spec(ctx, &w, Some(&b), [s[0], s[1], s[2], s[3]], spec).unwrap()
    };
    let strides = [1, 2, 1, 2, 1, 1, 2, 1, 1, 1, 1, 1, 1, 2, 1, 1, 1];
    // (conv, activation, saves its input as the residual, adds the residual)
    let mut net = vec![(
        layer("features.0.0", "features.0.1", 2),
        Activation::Relu6,
        false,
        false,
    )];
    for (i, &s) in strides.iter().enumerate() {
        let p = format!("features.{}.conv", i + 1);
        let convs = if i == 0 {
            vec![
                (
                    layer(&format!("{p}.0.0"), &format!("{p}.0.1"), s),
                    Activation::Relu6,
                ),
                (
                    layer(&format!("{p}.1"), &format!("{p}.2"), 1),
                    Activation::None,
                ),
            ]
        } else {
            vec![
                (
                    layer(&format!("{p}.0.0"), &format!("{p}.0.1"), 1),
                    Activation::Relu6,
                ),
                (
                    layer(&format!("{p}.1.0"), &format!("{p}.1.1"), s),
                    Activation::Relu6,
                ),
                (
                    layer(&format!("{p}.2"), &format!("{p}.3"), 1),
                    Activation::None,
                ),
            ]
        };
        let res = s == 1 && convs[0].0.cin == convs.last().unwrap().0.cout;
        let last = convs.len() - 1;
        for (j, (c, a)) in convs.into_iter().enumerate() {
            net.push((c, a, res && j == 0, res && j == last));
        }
    }
    net.push((
        layer("features.18.0", "features.18.1", 1),
        Activation::Relu6,
        false,
        false,
    ));
    let (n, hw) = (8, 128);
    let flops: f64 = {
        let (mut h, mut w, mut total) = (hw, hw, 0.0);
        for (c, ..) in &net {
            total += c.flops(n, h, w);
            (h, w) = c.output_size(h, w).unwrap();
        }
        total
    };
    let x: Vec<f32> = (0..n * hw * hw * 3)
        .map(|i| ((i * 13 % 29) as f32) * 0.03 - 0.4)
        .collect();
    let input = Tensor::from_nhwc(ctx, "input", &x, [n, hw, hw, 3]).unwrap();
    let mut rec = Recorder::new(ctx.clone()).unwrap();
    if let Some(v) = std::env::var("DPOD_NN_UBO_MIN_PIXELS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        rec.set_uniform_weights_min_pixels(v);
    }
    let mut times = Vec::new();
    let mut dispatches = 0;
    let mut cpu = 0.0;
    for it in 0..4 {
        rec.begin();
        let mut b = ctx.batch("mobilenet");
        let mut t: Option<Tensor> = None;
        let mut saved: Option<Tensor> = None;
        for (c, act, save_in, add) in &net {
            let res = if *add { saved.take() } else { None };
            let y = rec
                .conv2d(&mut b, t.as_ref().unwrap_or(&input), c, *act, res.as_ref())
                .unwrap();
            if let Some(r) = res {
                rec.release(r);
            }
            match t.take() {
                Some(old) if *save_in => saved = Some(old),
                Some(old) => rec.release(old),
                None => {}
            }
            t = Some(y);
        }
        dispatches = b.dispatch_count();
        let start = std::time::Instant::now();
        let c0 = cpu_seconds();
        b.submit();
        ctx.wait_idle().unwrap();
        if it > 0 {
            times.push(start.elapsed().as_secs_f64());
            cpu += cpu_seconds() - c0;
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let med = times[times.len() / 2];
    let cpu = cpu / times.len() as f64;
    println!(
        "{:<26} {:>5} {:>10.3} {:>10.2} {:>12.2} {:>8}",
        "MobileNetV2 features @128",
        n,
        med * 1e3,
        flops / med / 1e9,
        flops / cpu / 1e9,
        "net"
    );
    println!(
        "  ({dispatches} dispatches in one submission, {:.2} GFLOP per pass)",
        flops / 1e9
    );
}
