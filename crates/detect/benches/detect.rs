//! Detector timings per 640×480 image (letterbox, forward, decoding, NMS) at batch 1 and 8 for
//! the shipped configs' network sizes (random weights: the work does not depend on them), and
//! the network's forward FLOPs. `cargo bench -p dpod-detect --bench detect`.
use std::time::Instant;

use dpod_detect::{layers, DetectOptions, Detector, DetectorConfig, DetectorWeights};
use dpod_gpu::GpuContext;

fn flops(cfg: &DetectorConfig) -> f64 {
    // Stages 0..5 halve the resolution; the neck and the stride-16 head run at stride 16.
    let (mut h, mut w) = (cfg.input_height, cfg.input_width);
    let mut total = 0.0;
    for (i, l) in layers(cfg).iter().enumerate() {
        if i < 5 {
            h /= 2;
            w /= 2;
        }
        let (oh, ow) = match l.name.as_str() {
            "neck.fuse" | "head16" => (cfg.input_height / 16, cfg.input_width / 16),
            _ => (h, w),
        };
        total += 2.0 * (oh * ow * l.cout * l.cin * l.kernel * l.kernel) as f64;
    }
    total
}

fn main() {
    let ctx = GpuContext::shared().expect("a GPU adapter");
    println!("adapter: {}", ctx.adapter);
    let image = image::RgbImage::from_fn(640, 480, |x, y| {
        image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x * y) % 239) as u8])
    });
    let anchors = vec![
        [12.0, 14.0],
        [20.0, 24.0],
        [30.0, 28.0],
        [40.0, 44.0],
        [56.0, 60.0],
        [80.0, 84.0],
    ];
    for (name, w, h, widths, objects) in [
        ("demo", 256, 192, [8, 16, 32, 64, 128], vec![1]),
        (
            "lmo",
            320,
            256,
            [16, 32, 64, 128, 256],
            vec![1, 5, 6, 8, 9, 10, 11, 12],
        ),
    ] {
        let cfg = DetectorConfig {
            input_width: w,
            input_height: h,
            widths,
            objects,
            anchors: anchors.clone(),
        };
        let weights = DetectorWeights::init(&cfg, 1).unwrap();
        let mut det = Detector::new(ctx.clone(), &weights).unwrap();
        let opts = DetectOptions {
            score_thresholds: vec![0.005],
            ..Default::default()
        };
        for batch in [1usize, 8] {
            let imgs: Vec<&image::RgbImage> = (0..batch).map(|_| &image).collect();
            det.detect(&imgs, &opts).unwrap();
            let reps = if batch == 1 { 10 } else { 3 };
            let t = Instant::now();
            for _ in 0..reps {
                det.detect(&imgs, &opts).unwrap();
            }
            let per = t.elapsed().as_secs_f64() / (reps * batch) as f64;
            println!(
                "{name} ({w}×{h}, widths {widths:?}): batch {batch}: {:.1} ms per 640×480 image, \
                 network {:.2} GFLOP per image ({:.1} GFLOP/s overall)",
                1e3 * per,
                flops(&cfg) / 1e9,
                flops(&cfg) / per / 1e9
            );
        }
    }
}
