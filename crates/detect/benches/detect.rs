//! Detector timings per 640×480 image (letterbox, forward, decoding, NMS with the default
//! options) at batch 1 and 8 for the shipped detectors (`assets/*/detector`) on an LM-O test
//! image, and the network's forward FLOPs. `cargo bench -p dpod-detect --bench detect`.
use std::time::Instant;

use dpod_detect::{
    backbone_convs, layers, DetectOptions, Detector, DetectorConfig, DetectorWeights,
};
use dpod_gpu::GpuContext;

fn flops(cfg: &DetectorConfig) -> f64 {
    let (ih, iw) = (cfg.input_height, cfg.input_width);
    let mut total = 0.0;
    // The MobileNetV2 backbone (if any), at each convolution's input resolution.
    let (mut h, mut w) = (ih, iw);
    for d in backbone_convs(cfg) {
        total += d.flops(h, w);
        h = (h + 2 * d.pad() - d.k) / d.stride + 1;
        w = (w + 2 * d.pad() - d.k) / d.stride + 1;
    }
    // The plain stages `backbone.i` (i < 5) output stride 2^(i+1); the fuse and the
    // stride-16 head run at stride 16, the rest at stride 32.
    for l in layers(cfg) {
        let stride = match l.name.as_str() {
            "neck.fuse" | "head16" => 16,
            n => match n
                .strip_prefix("backbone.")
                .and_then(|i| i.parse::<u32>().ok())
            {
                Some(i) if i < 5 => 2 << i,
                _ => 32,
            },
        };
        let (oh, ow) = (ih / stride, iw / stride);
        total += 2.0 * (oh * ow * l.cout * l.cin * l.kernel * l.kernel) as f64;
    }
    total
}

fn main() {
    let ctx = GpuContext::shared().expect("a GPU adapter");
    println!("adapter: {}", ctx.adapter);
    // An LM-O test image when the shared data is there, else a synthetic pattern.
    let data = std::env::var_os("DPOD_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data").into());
    let image = image::open(data.join("lmo/test/000002/rgb/000003.png"))
        .map(|i| i.to_rgb8())
        .unwrap_or_else(|_| {
            image::RgbImage::from_fn(640, 480, |x, y| {
                image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x * y) % 239) as u8])
            })
        });
    let assets = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets"));
    for (name, file) in [
        ("demo", "demo/detector/detector.safetensors"),
        ("lmo", "lmo/detector/detector.safetensors"),
    ] {
        let weights = DetectorWeights::load(&assets.join(file)).unwrap();
        let cfg: DetectorConfig = weights.config.clone();
        let mut det = Detector::new(ctx.clone(), &weights).unwrap();
        let opts = DetectOptions::default();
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
                "{name} ({}×{}, {:?} backbone, widths {:?}): batch {batch}: {:.1} ms per {}×{} \
                 image, network {:.2} GFLOP per image ({:.1} GFLOP/s overall)",
                cfg.input_width,
                cfg.input_height,
                cfg.backbone,
                cfg.widths,
                1e3 * per,
                image.width(),
                image.height(),
                flops(&cfg) / 1e9,
                flops(&cfg) / per / 1e9
            );
        }
    }
}
