//! `dpod detect`: the built-in 2D detector on a BOP split → BOP detections JSON, and its
//! recall / mean IoU against `bbox_visib` where the ground truth has them.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use dpod::detections::{detect_scene, score_detections, write_bop_detections};
use dpod::estimate::BuiltinDetector;

#[derive(Args)]
#[command(
    after_help = "Example:\n  dpod detect --dataset ../shared/data/lmo --split test \
    --detector assets/lmo/detector/detector.safetensors --out detections.json\n  \
    dpod estimate ... --detections detections.json"
)]
pub struct DetectArgs {
    /// BOP dataset root.
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test")]
    split: String,
    /// Only this scene.
    #[arg(long)]
    scene: Option<u32>,
    /// Detector weights (`dpod train --task detect`'s `detector.safetensors`).
    #[arg(long)]
    detector: PathBuf,
    /// Minimum score of a box.
    #[arg(long, default_value_t = 0.1)]
    score: f32,
    /// Boxes kept per object and image.
    #[arg(long, default_value_t = 1)]
    per_object: usize,
    /// BOP default-detections JSON; the scores against the ground truth go beside it
    /// (`.eval.json`).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: &DetectArgs) -> Result<()> {
    let ds = dpod::data::BopDataset::open(&args.dataset)?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    let mut det = BuiltinDetector::load(&ctx, &args.detector)?;
    det.options.score_thresholds = vec![args.score];
    det.options.max_per_class = args.per_object;
    let objects = det.detector.config().objects.clone();
    let scene_ids = match args.scene {
        Some(s) => vec![s],
        None => ds.scene_ids(&args.split)?,
    };
    let mut scenes = Vec::new();
    let mut all = Vec::new();
    for sid in scene_ids {
        let scene = dpod::data::Scene::open(&ds, &args.split, sid)?;
        let d = detect_scene(&mut det, &scene, |im| {
            eprint!(
                "\rscene {sid} image {}: {} boxes ({:.0} ms)",
                im.im_id,
                im.detections.len(),
                1e3 * im.seconds
            )
        })?;
        all.extend(d.iter().cloned());
        scenes.push((scene, d));
    }
    eprintln!();
    write_bop_detections(&args.out, &all)?;
    println!(
        "{} boxes for {} images -> {}",
        all.iter().map(|i| i.detections.len()).sum::<usize>(),
        all.len(),
        args.out.display()
    );
    if scenes.iter().all(|(s, _)| s.gt_info.is_some()) {
        let refs: Vec<_> = scenes.iter().map(|(s, d)| (s, d.as_slice())).collect();
        let r = score_detections(&refs, &objects)?;
        println!("object  targets  recall@0.5  mean IoU  precision");
        for (id, m) in &r.per_object {
            println!(
                "{id:>6}  {:>7}  {:>10.3}  {:>8.3}  {:>9.3}",
                m.objects, m.recall, m.mean_iou, m.precision
            );
        }
        let m = r.overall;
        println!(
            "   all  {:>7}  {:>10.3}  {:>8.3}  {:>9.3}   ({:.0} ms per image)",
            m.objects,
            m.recall,
            m.mean_iou,
            m.precision,
            1e3 * r.seconds_per_image
        );
        let p = args.out.with_extension("eval.json");
        dpod::data::write_atomic(&p, serde_json::to_string_pretty(&r)?.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
        println!("scores -> {}", p.display());
    } else {
        println!("no scene_gt_info.json: detections not scored");
    }
    Ok(())
}
