//! `dpod estimate`: poses for a BOP split with trained CENets → BOP results CSV + JSON timings.
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use dpod::estimate::{
    estimate_scene, load_detections, DetectionSource, NetworksConfig, StageTimes,
};
use dpod::pipeline::{Pipeline, Variant};

#[derive(Args)]
#[command(
    after_help = "Example:\n  dpod estimate --dataset demo-out/dataset --split test \
    --models assets/demo/cenet/networks.json --variant rgb --detections gt --out results.csv\n  \
    dpod eval --dataset demo-out/dataset --split test --results results.csv --out eval.json"
)]
pub struct EstimateArgs {
    /// BOP dataset root (models/, models_info.json, <split>/).
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test")]
    split: String,
    /// Only this scene.
    #[arg(long)]
    scene: Option<u32>,
    /// Networks config: `{"networks": {"<obj_id>": "weights.safetensors"}}`.
    #[arg(long)]
    models: PathBuf,
    /// rgb (PnP-RANSAC), rgb-dkabsch (RGB correspondences lifted with depth, Kabsch-RANSAC)
    /// or rgbd (depth CENets, Kabsch-RANSAC).
    #[arg(long, default_value = "rgb")]
    variant: String,
    /// `gt` (ground-truth visible boxes) or a BOP detections JSON file.
    #[arg(long, default_value = "gt")]
    detections: String,
    /// Results CSV (BOP format); a JSON with the same rows and per-stage timings is written
    /// beside it.
    #[arg(long)]
    out: PathBuf,
    /// Write an overlay PNG per image (estimated boxes blue, ground truth green) here.
    #[arg(long)]
    vis: Option<PathBuf>,
}

pub fn run(args: &EstimateArgs) -> Result<()> {
    let variant = match args.variant.as_str() {
        "rgb" => Variant::Rgb,
        "rgb-dkabsch" => Variant::RgbDKabsch,
        "rgbd" => Variant::Rgbd,
        v => bail!("--variant must be rgb, rgbd or rgb-dkabsch, not {v:?}"),
    };
    let ds = dpod::data::BopDataset::open(&args.dataset)?;
    let info_path = ds.models_info_path();
    let infos = dpod::mesh::load_models_info(&info_path)
        .with_context(|| format!("reading {}", info_path.display()))?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    let nets = NetworksConfig::load(&args.models)?;
    let predictor = nets.predictor(&ctx, &infos)?;
    predictor.check_variant(variant)?;
    let mut pipeline = Pipeline::new(predictor, variant);
    pipeline.crop_size = pipeline.predictor.crop_size()?;
    let (source, file) = if args.detections == "gt" {
        (DetectionSource::GroundTruth, None)
    } else {
        let p = PathBuf::from(&args.detections);
        let d = load_detections(&p)?;
        (DetectionSource::File(p), Some(d))
    };
    let scenes = match args.scene {
        Some(s) => vec![s],
        None => ds.scene_ids(&args.split)?,
    };
    if let Some(v) = &args.vis {
        std::fs::create_dir_all(v).with_context(|| format!("creating {}", v.display()))?;
    }
    let mut times = StageTimes::default();
    let mut all = Vec::new();
    for sid in scenes {
        let scene = dpod::data::Scene::open(&ds, &args.split, sid)?;
        let est = estimate_scene(
            &mut pipeline,
            &ds,
            &scene,
            sid,
            &source,
            file.as_ref(),
            &mut times,
            |res, image| {
                eprint!(
                    "\rscene {sid} image {}: {} poses",
                    res.im_id,
                    res.poses.len()
                );
                let Some(dir) = &args.vis else { return Ok(()) };
                let mut img = dpod::overlay::to_image(image.width, image.height, image.rgb)
                    .context("image buffer")?;
                for g in scene
                    .gt
                    .get(&res.im_id)
                    .map(Vec::as_slice)
                    .unwrap_or_default()
                {
                    if let Some(info) = infos.get(&g.obj_id) {
                        let pose = dpod::geometry::Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c);
                        dpod::overlay::draw_box(
                            &mut img,
                            &image.camera,
                            &pose,
                            info.min,
                            info.size,
                            dpod::overlay::GROUND_TRUTH_COLOR,
                        );
                    }
                }
                for p in &res.poses {
                    let info = &infos[&p.detection.obj_id];
                    dpod::overlay::draw_box(
                        &mut img,
                        &image.camera,
                        &p.pose,
                        info.min,
                        info.size,
                        dpod::overlay::ESTIMATE_COLOR,
                    );
                }
                let path = dir.join(format!("{sid:06}_{:06}.png", res.im_id));
                dpod_plot::save_png_atomic(&img, &path)
                    .with_context(|| format!("writing {}", path.display()))?;
                Ok(())
            },
        )?;
        all.extend(est);
    }
    eprintln!();
    dpod::eval::write_results(&args.out, &all)?;
    let json = serde_json::json!({
        "results": all.iter().map(|e| serde_json::json!({
            "scene_id": e.scene_id, "im_id": e.im_id, "obj_id": e.obj_id, "score": e.score,
            "R": e.r, "t": e.t, "time": e.time,
        })).collect::<Vec<_>>(),
        "timings_s": times,
        "variant": args.variant,
    });
    let jpath = args.out.with_extension("json");
    dpod::data::write_atomic(&jpath, serde_json::to_string_pretty(&json)?.as_bytes())?;
    println!(
        "{} poses for {} images ({:.0} ms per image, pipeline {:.0} ms) -> {} and {}",
        all.len(),
        times.images,
        1e3 * (times.load + times.pipeline) / times.images.max(1) as f64,
        1e3 * times.pipeline / times.images.max(1) as f64,
        args.out.display(),
        jpath.display()
    );
    Ok(())
}
