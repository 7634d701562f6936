//! CENet forward (inference path: mask softmax + fused bin heads, read back) on the default
//! adapter. `cargo bench -p dpod-cenet --bench cenet_forward [-- ITERS] [FILTER]`, FILTER e.g.
//! `MobilenetV2/64/8` (encoder/input size/batch substring). With `DPOD_GPU_PROFILE=1`, per-dispatch times.
use std::time::Instant;

use dpod_cenet::{Cenet, CenetConfig, CenetWeights, EncoderKind, InitMode};
use dpod_gpu::GpuContext;

fn main() {
    let iters: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(5);
    let filter = std::env::args()
        .skip(1)
        .find(|a| a.parse::<usize>().is_err() && !a.starts_with('-'));
    let ctx = GpuContext::shared().expect("a GPU adapter");
    let small = CenetConfig::small(EncoderKind::Resnet18, 0.25, 64, 32);
    // The shipped LM-O networks (`assets/lmo/cenet/obj_*/train.json`).
    let lmo = CenetConfig {
        decoder_channels: [64, 32, 32, 16, 16],
        ..CenetConfig::small(EncoderKind::MobilenetV2, 1.0, 64, 32)
    };
    for cfg in [
        CenetConfig::rgb(EncoderKind::Resnet34),
        CenetConfig::rgb(EncoderKind::MobilenetV2),
        small,
        lmo,
    ] {
        let enc = cfg.encoder;
        let w = CenetWeights::init(&cfg, 1, InitMode::Random).unwrap();
        let mut net = Cenet::new(ctx.clone(), &w).unwrap();
        let gflop = net.flops_per_crop() / 1e9;
        for n in [1usize, 8] {
            let s = cfg.input_size;
            if filter
                .as_ref()
                .is_some_and(|f| !format!("{enc:?}/{s}/{n}").contains(f.as_str()))
            {
                continue;
            }
            let x: Vec<f32> = (0..n * 3 * s * s)
                .map(|i| ((i as f32) * 0.01).sin())
                .collect();
            net.forward(&x, n).unwrap(); // warm-up: pipelines, arena
            let t = Instant::now();
            for _ in 0..iters {
                net.forward(&x, n).unwrap();
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / iters as f64;
            println!(
                "{enc:?}×{}/{s} {}, {} bins, batch {n}: {ms:.1} ms ({:.1} ms/crop), {:.2} GFLOP/crop, {:.1} GFLOP/s",
                cfg.width_mult,
                if cfg.shared_decoder { "shared decoder" } else { "four decoders" },
                cfg.bins,
                ms / n as f64,
                gflop,
                gflop * n as f64 / (ms / 1e3)
            );
        }
    }
}
