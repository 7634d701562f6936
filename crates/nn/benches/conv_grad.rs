//! Convolution backward throughput: median wall time of one submitted-and-waited batch of
//! `reps` identical dX (`conv2d_backward_input`) or dW + db (`conv2d_backward_params`) calls,
//! divided by `reps`, as GFLOP/s (2 x multiply-adds, the forward count), next to the forward
//! pass of the same trainable layer, without and (where it applies) with the texture GEMM kernel
//! (`+tex`). `cargo bench -p dpod-nn --bench conv_grad`.
use dpod_gpu::{Batch, GpuBuffer, GpuContext};
use dpod_nn::{Activation, Conv2d, ConvSpec, Recorder, Tensor};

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

fn median(ctx: &GpuContext, reps: usize, mut record: impl FnMut(&mut Batch<'_>)) -> f64 {
    let mut times = Vec::new();
    for it in 0..5 {
        let mut b = ctx.batch("bench");
        for _ in 0..reps {
            record(&mut b);
        }
        let t = std::time::Instant::now();
        b.submit();
        ctx.wait_idle().unwrap();
        if it > 0 {
            times.push(t.elapsed().as_secs_f64() / reps as f64);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    times[times.len() / 2]
}

fn main() {
    let ctx = GpuContext::shared().expect("a GPU adapter");
    println!("adapter: {}", ctx.adapter);
    let shapes = [
        Shape {
            name: "3x3 64->64 @32x32",
            n: 8,
            hw: 32,
            cin: 64,
            cout: 64,
            k: 3,
            stride: 1,
            groups: 1,
        },
        Shape {
            name: "7x7 3->64 s2 @128x128",
            n: 8,
            hw: 128,
            cin: 3,
            cout: 64,
            k: 7,
            stride: 2,
            groups: 1,
        },
        Shape {
            name: "1x1 256->256 @16x16",
            n: 8,
            hw: 16,
            cin: 256,
            cout: 256,
            k: 1,
            stride: 1,
            groups: 1,
        },
        Shape {
            name: "dw3x3 144 @32x32",
            n: 8,
            hw: 32,
            cin: 144,
            cout: 144,
            k: 3,
            stride: 1,
            groups: 144,
        },
    ];
    println!(
        "{:<24} {:>5} {:>11} {:>11} {:>11} {:>10}",
        "layer", "batch", "fwd GF/s", "dX GF/s", "dW GF/s", "kind"
    );
    for s in &shapes {
        let wlen = s.cout * (s.cin / s.groups) * s.k * s.k;
        let w: Vec<f32> = (0..wlen)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01)
            .collect();
        let spec = ConvSpec::new(s.stride, s.k / 2, 1, s.groups);
        let shape = [s.cout, s.cin / s.groups, s.k, s.k];
        let layer = Conv2d::trainable(&ctx, &w, None, shape, spec).unwrap();
        let xs = [s.n, s.hw, s.hw, s.cin];
        let (oh, ow) = layer.output_size(s.hw, s.hw).unwrap();
        let x: Vec<f32> = (0..xs.iter().product())
            .map(|i| ((i * 13 % 29) as f32) * 0.03)
            .collect();
        let dy: Vec<f32> = (0..s.n * oh * ow * s.cout)
            .map(|i| ((i * 7 % 31) as f32 - 15.0) * 0.02)
            .collect();
        let xt = Tensor::from_nhwc(&ctx, "x", &x, xs).unwrap();
        let dyt = Tensor::from_nhwc(&ctx, "dy", &dy, [s.n, oh, ow, s.cout]).unwrap();
        let gw = GpuBuffer::<f32>::zeros(&ctx, "gw", &[layer.weight_buffer().len()]).unwrap();
        let gb = GpuBuffer::<f32>::zeros(&ctx, "gb", &[layer.bias_buffer().len()]).unwrap();
        for texture in [false, true] {
            let mut rec = Recorder::new(ctx.clone()).unwrap();
            rec.set_texture_conv(texture);
            let flops = layer.flops(s.n, s.hw, s.hw);
            let reps = ((1e9 / flops) as usize).clamp(1, 10);
            let fwd = median(&ctx, reps, |b| {
                rec.begin();
                rec.conv2d(b, &xt, &layer, Activation::None, None).unwrap();
            });
            let dx = median(&ctx, reps, |b| {
                rec.begin();
                rec.conv2d_backward_input(b, &dyt, &layer, xs).unwrap();
            });
            let dw = median(&ctx, reps, |b| {
                rec.begin();
                rec.conv2d_backward_params(b, &xt, &dyt, &layer, &gw, Some(&gb))
                    .unwrap();
            });
            let used = rec.texture_dispatches() > 0;
            if texture && !used {
                continue;
            }
            println!(
                "{:<24} {:>5} {:>11.2} {:>11.2} {:>11.2} {:>10}",
                s.name,
                s.n,
                flops / fwd / 1e9,
                flops / dx / 1e9,
                flops / dw / 1e9,
                format!("{:?}{}", layer.kind, if used { "+tex" } else { "" })
            );
        }
    }
}
