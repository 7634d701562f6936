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
    use dpod::outputs::{self, NamedPath};
    if !(args.score.is_finite() && (0.0..=1.0).contains(&args.score)) {
        anyhow::bail!("--score must be a number in [0, 1], not {}", args.score);
    }
    if args.per_object == 0 {
        anyhow::bail!("--per-object must be at least 1, not 0");
    }
    let scores_path = args.out.with_extension("eval.json");
    let outs = [
        NamedPath::new("--out", &args.out),
        NamedPath::new("the scores written beside --out", &scores_path),
    ];
    outputs::check_distinct(&outs, &[NamedPath::new("--detector", &args.detector)])?;
    for o in &outs {
        outputs::prepare_file(&o.what, &o.path)?;
        outputs::remove_stale_temporaries(&o.path);
    }
    let ds = dpod::data::BopDataset::open(&args.dataset)?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    let mut det = BuiltinDetector::load(&ctx, &args.detector)?;
    det.options.score_thresholds = vec![args.score];
    det.options.max_per_class = args.per_object;
    let objects = det.detector.config().objects.clone();
    let scene_ids = {
        let all = ds.scene_ids(&args.split)?;
        match args.scene {
            Some(s) if !all.contains(&s) => anyhow::bail!(
                "--scene {s}: {} has no scene {s} (it has {all:?})",
                ds.split_dir(&args.split).display()
            ),
            Some(s) => vec![s],
            None => all,
        }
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
        let p = scores_path;
        dpod::data::write_atomic(&p, serde_json::to_string_pretty(&r)?.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
        println!("scores -> {}", p.display());
    } else {
        println!("no scene_gt_info.json: detections not scored");
    }
    Ok(())
}
