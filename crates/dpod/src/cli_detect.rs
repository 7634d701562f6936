//! `dpod detect`: the built-in 2D detector on a BOP split → BOP detections JSON, and its
//! recall / mean IoU against `bbox_visib` where the ground truth has them.
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use dpod::detections::{
    detect_scene, recall_by_image, score_detections, write_bop_detections, DetectedImage,
};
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
    /// A baseline's BOP detections JSON of the same images (e.g. another detector's `dpod
    /// detect --out`): the scores add the recall@0.5 difference against it, overall and per
    /// object, with its 95 % interval from a paired bootstrap over the images
    /// (`dpod_eval::compare`; fixed seed).
    #[arg(long)]
    baseline: Option<PathBuf>,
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
    let mut inputs = vec![NamedPath::new("--detector", &args.detector)];
    inputs.extend(
        args.baseline
            .iter()
            .map(|b| NamedPath::new("--baseline", b)),
    );
    outputs::check_distinct(&outs, &inputs)?;
    // The baseline is read before any work, so a bad file costs nothing.
    let baseline = args
        .baseline
        .as_ref()
        .map(|b| dpod::estimate::load_detections(b))
        .transpose()?;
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
        let mut r = score_detections(&refs, &objects)?;
        if let (Some(base), Some(path)) = (&baseline, &args.baseline) {
            // The baseline's boxes of the same images (none where it has none).
            let theirs: Vec<Vec<DetectedImage>> = scenes
                .iter()
                .map(|(_, d)| {
                    d.iter()
                        .map(|im| DetectedImage {
                            scene_id: im.scene_id,
                            im_id: im.im_id,
                            detections: base
                                .get(&(im.scene_id, im.im_id))
                                .cloned()
                                .unwrap_or_default(),
                            seconds: 0.0,
                        })
                        .collect()
                })
                .collect();
            let base_refs: Vec<_> = scenes
                .iter()
                .zip(&theirs)
                .map(|((s, _), d)| (s, d.as_slice()))
                .collect();
            let c = dpod_eval::compare::compare(
                "recall@0.5",
                &recall_by_image(&base_refs, &objects)?,
                &recall_by_image(&refs, &objects)?,
                dpod_eval::compare::DEFAULT_RESAMPLES,
                0,
            )
            .with_context(|| format!("comparing with {}", path.display()))?;
            r.comparison = Some(c);
        }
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
        if let (Some(c), Some(b)) = (&r.comparison, &args.baseline) {
            print!("{}", c.table(&b.display().to_string()));
        }
        let p = scores_path;
        dpod::data::write_atomic(&p, serde_json::to_string_pretty(&r)?.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
        println!("scores -> {}", p.display());
    } else {
        println!("no scene_gt_info.json: detections not scored");
    }
    Ok(())
}
