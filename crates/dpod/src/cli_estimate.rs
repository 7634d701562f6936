//! `dpod estimate`: poses for a BOP split with trained CENets → BOP results CSV + JSON timings.
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use dpod::estimate::{
    estimate_images, load_detections, DetectionSource, NetworksConfig, StageTimes,
};
use dpod::pipeline::{Pipeline, Variant};

#[derive(Args)]
#[command(
    after_help = "Example:\n  dpod estimate --dataset demo-out/dataset --split test \
    --models assets/demo/cenet/networks.json --variant rgb --detections gt --out results.csv\n  \
    dpod estimate --dataset demo-out/dataset --models assets/demo/cenet/networks.json \
    --variant rgb-dkabsch --refine icp --out results-icp.csv\n  \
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
    /// `gt` (ground-truth visible boxes), `builtin` (the detector named in the networks
    /// config) or a BOP detections JSON file.
    #[arg(long, default_value = "gt")]
    detections: String,
    /// Results CSV (BOP format); a JSON with the same rows and per-stage timings is written
    /// beside it (the same name with `.json`). While the run goes, every finished image is
    /// recorded in `OUT.partial`, which is removed at the end.
    #[arg(long)]
    out: PathBuf,
    /// Continue a killed run from its `OUT.partial` journal (same settings required): the
    /// images it holds are not estimated again.
    #[arg(long)]
    resume: bool,
    /// Write an overlay PNG per image (estimated boxes blue, ground truth green) here; with
    /// `--refine multiview` the overlays show the poses before the multi-view refinement.
    #[arg(long)]
    vis: Option<PathBuf>,
    /// `none`, `icp` (point-to-plane ICP against the depth image, per estimate) or
    /// `multiview` (the soft-rasterizer refiner over sets of `--views` calibrated images).
    #[arg(long, default_value = "none")]
    refine: String,
    /// Views per multi-view set.
    #[arg(long, default_value_t = 2)]
    views: usize,
    /// Multi-view sets: closest | random | furthest cameras.
    #[arg(long, default_value = "random")]
    sampling: String,
    /// Multi-view camera poses: `scene` (cam_R_w2c / cam_t_w2c) or `gt:OBJ`.
    #[arg(long, default_value = "scene")]
    camera_poses: String,
    /// Write the paper's correspondence error of each crop with ground truth here (CSV
    /// `scene_id,im_id,obj_id,corr_err_mm`, the input of `dpod eval --correspondences`) and
    /// print CENet's mean mask IoU against the ground truth rendered through the crops.
    #[arg(long)]
    correspondence_errors: Option<PathBuf>,
    /// PnP-RANSAC's inlier threshold on the reprojection error (px, > 0; variant rgb).
    #[arg(long, default_value_t = dpod::geometry::PnpRansacOptions::default().threshold)]
    pnp_threshold: f64,
    /// PnP's last refinement (variant rgb): `reprojection` (RANSAC's own refit), or
    /// `object-space[:FACTOR]` (then a refit of the 3D points' offsets from the pixels' lines
    /// of sight, inliers within FACTOR × the pixel threshold at the pose's depth, default 2;
    /// without the far bias that noise in the predicted coordinates gives the reprojection
    /// error, see `dpod_geometry::object_space`).
    #[arg(long, default_value = "reprojection")]
    pnp_refit: String,
}

/// Parses `--pnp-refit`.
fn parse_pnp_refit(s: &str) -> Result<dpod::geometry::PnpRefit> {
    use dpod::geometry::PnpRefit;
    let bad = || {
        anyhow::anyhow!(
            "--pnp-refit must be reprojection or object-space[:FACTOR] with FACTOR > 0, not {s:?}"
        )
    };
    match s.split_once(':') {
        None if s == "reprojection" => Ok(PnpRefit::Reprojection),
        None if s == "object-space" => Ok(PnpRefit::ObjectSpace { factor: 2.0 }),
        Some(("object-space", f)) => match f.parse::<f64>() {
            Ok(factor) if factor.is_finite() && factor > 0.0 => {
                Ok(PnpRefit::ObjectSpace { factor })
            }
            _ => Err(bad()),
        },
        _ => Err(bad()),
    }
}

/// The JSON written beside the results CSV `out` (`out` with the extension `.json`).
fn json_path(out: &std::path::Path) -> PathBuf {
    out.with_extension("json")
}

/// The settings that decide a run's results, as the journal records them: a resumed run
/// must have the same.
fn journal_settings(args: &EstimateArgs) -> serde_json::Value {
    use dpod::outputs::normalized;
    let detections = match args.detections.as_str() {
        d @ ("gt" | "builtin") => d.to_string(),
        f => normalized(std::path::Path::new(f)).display().to_string(),
    };
    let mut settings = serde_json::json!({
        "dpod": env!("CARGO_PKG_VERSION"),
        "dataset": normalized(&args.dataset).display().to_string(),
        "split": args.split,
        "scene": args.scene,
        "models": normalized(&args.models).display().to_string(),
        "variant": args.variant,
        "detections": detections,
        "refine": args.refine,
        "views": args.views,
        "sampling": args.sampling,
        "camera_poses": args.camera_poses,
        "correspondence_errors": args.correspondence_errors.is_some(),
    });
    // Only where it is not the default, so that the journal of a run from before the option
    // still resumes.
    if args.pnp_threshold != dpod::geometry::PnpRansacOptions::default().threshold {
        settings["pnp_threshold"] = serde_json::json!(args.pnp_threshold);
    }
    if args.pnp_refit != "reprojection" {
        settings["pnp_refit"] = serde_json::json!(args.pnp_refit);
    }
    settings
}

pub fn run(args: &EstimateArgs) -> Result<()> {
    use dpod::estimate_journal::{ImageRecord, Journal, SceneRecord};
    use dpod::outputs::{self, NamedPath};
    // Every option and output checked before any work.
    let variant = match args.variant.as_str() {
        "rgb" => Variant::Rgb,
        "rgb-dkabsch" => Variant::RgbDKabsch,
        "rgbd" => Variant::Rgbd,
        v => bail!("--variant must be rgb, rgbd or rgb-dkabsch, not {v:?}"),
    };
    match args.refine.as_str() {
        "none" | "icp" | "multiview" => {}
        r => bail!("--refine must be none, icp or multiview, not {r:?}"),
    }
    let sampling = dpod::multiview::parse_sampling(&args.sampling, 0)?;
    let camera_poses = dpod::multiview::parse_camera_poses(&args.camera_poses)?;
    if args.refine == "multiview" && args.views == 0 {
        bail!("--views must be at least 1, not 0");
    }
    if !(args.pnp_threshold.is_finite() && args.pnp_threshold > 0.0) {
        bail!(
            "--pnp-threshold must be a positive number of pixels, not {}",
            args.pnp_threshold
        );
    }
    let pnp_refit = parse_pnp_refit(&args.pnp_refit)?;
    let jpath = json_path(&args.out);
    let journal_path = Journal::path_for(&args.out);
    let mut outs = vec![
        NamedPath::new("--out", &args.out),
        NamedPath::new("the JSON written beside --out", &jpath),
        NamedPath::new("the run's journal", &journal_path),
    ];
    if let Some(c) = &args.correspondence_errors {
        outs.push(NamedPath::new("--correspondence-errors", c));
    }
    if let Some(v) = &args.vis {
        outs.push(NamedPath::new("--vis", v));
    }
    let mut inputs = vec![NamedPath::new("--models", &args.models)];
    if !matches!(args.detections.as_str(), "gt" | "builtin") {
        inputs.push(NamedPath::new("--detections", &args.detections));
    }
    outputs::check_distinct(&outs, &inputs)?;
    for o in &outs {
        if Some(&o.path) == args.vis.as_ref() {
            outputs::prepare_dir("--vis", &o.path)?;
        } else {
            outputs::prepare_file(&o.what, &o.path)?;
            outputs::remove_stale_temporaries(&o.path);
        }
    }
    let file_detections = match args.detections.as_str() {
        "gt" | "builtin" => None,
        f => Some(load_detections(&PathBuf::from(f))?),
    };
    let settings = journal_settings(args);
    let mut journal = if journal_path.exists() {
        if !args.resume {
            bail!(
                "{} holds an unfinished run of this command: continue it with --resume, or \
                 delete it to start again",
                journal_path.display()
            );
        }
        let j = Journal::resume(&journal_path, &settings)?;
        eprintln!(
            "resuming: {} images already done ({})",
            j.images.len(),
            journal_path.display()
        );
        j
    } else {
        if args.resume {
            eprintln!(
                "no unfinished run at {}: starting from the beginning",
                journal_path.display()
            );
        }
        Journal::create(&journal_path, &settings)?
    };
    let ds = dpod::data::BopDataset::open(&args.dataset)?;
    let info_path = ds.models_info_path();
    let infos = dpod::mesh::load_models_info(&info_path)
        .with_context(|| format!("reading {}", info_path.display()))?;
    let scenes = {
        let all = ds.scene_ids(&args.split)?;
        match args.scene {
            Some(s) if !all.contains(&s) => bail!(
                "--scene {s}: {} has no scene {s} (it has {:?})",
                ds.split_dir(&args.split).display(),
                all
            ),
            Some(s) => vec![s],
            None => all,
        }
    };
    let nets = NetworksConfig::load(&args.models)?;
    if args.detections == "builtin" && nets.detector.is_none() {
        bail!(
            "--detections builtin: {} names no \"detector\"",
            args.models.display()
        );
    }
    let ctx = dpod::gpu::GpuContext::shared()?;
    let predictor = nets.predictor(&ctx, &infos)?;
    predictor.check_variant(variant)?;
    let mut pipeline = Pipeline::new(predictor, variant);
    pipeline.pnp.threshold = args.pnp_threshold;
    pipeline.pnp.refit = pnp_refit;
    let mut source = match file_detections {
        Some(d) => DetectionSource::File(d),
        None if args.detections == "gt" => DetectionSource::GroundTruth,
        None => DetectionSource::Builtin(Box::new(
            nets.builtin_detector(&ctx)
                .with_context(|| format!("--detections builtin with {}", args.models.display()))?,
        )),
    };
    let icp = match args.refine.as_str() {
        "icp" => Some(dpod::icp_refine::icp_models(
            &ds,
            &infos,
            nets.networks.keys().copied(),
        )?),
        _ => None,
    };
    let mut multiview = if args.refine == "multiview" {
        Some(dpod::multiview::refine_models(
            &ctx,
            &ds,
            &infos,
            nets.networks.keys().copied(),
        )?)
    } else {
        None
    };
    // The dataset's objects on the GPU (every one with a model file, not only the networks'),
    // rendered as ground truth for the overlays' NOCS panels and the crop figures: an annotated
    // object without a network still occludes the others, so a crop's figures do not depend on
    // which networks run.
    let mut truth = None;
    if args.vis.is_some() || args.correspondence_errors.is_some() {
        pipeline.keep_correspondences = true;
        let ids: Vec<u32> = infos
            .keys()
            .copied()
            .filter(|&id| ds.model_path(id).is_file())
            .chain(nets.networks.keys().copied())
            .collect();
        let models = dpod::models::ObjectModels::load(&ds, &ids, &ctx)?;
        truth = Some(dpod::crop_quality::GroundTruthModels::new(&ctx, models)?);
    }
    let mut times = StageTimes::default();
    // The scenes and images left to do, so that the progress knows the total.
    let mut work = Vec::new();
    for &sid in &scenes {
        if journal.scenes.contains_key(&sid) {
            continue;
        }
        let scene = dpod::data::Scene::open(&ds, &args.split, sid)?;
        let todo: Vec<u32> = scene
            .image_ids()
            .into_iter()
            .filter(|im| !journal.images.contains_key(&(sid, *im)))
            .collect();
        work.push((sid, scene, todo));
    }
    let total: usize = work.iter().map(|w| w.2.len()).sum();
    let mut progress = dpod::progress::Progress::new("estimate", total as u64, "images");
    for (sid, scene, todo) in work {
        estimate_images(
            &mut pipeline,
            &ds,
            &scene,
            sid,
            &todo,
            &mut source,
            icp.as_ref(),
            &mut times,
            |res, image| {
                progress.inc(&format!(
                    "scene {sid} image {}: {} poses",
                    res.im_id,
                    res.poses.len()
                ));
                let mut quality = Vec::new();
                if let (Some(truth), Some(_)) = (&mut truth, &args.correspondence_errors) {
                    let gts = scene
                        .gt
                        .get(&res.im_id)
                        .map(Vec::as_slice)
                        .unwrap_or_default();
                    let q = dpod::crop_quality::crop_quality(
                        truth,
                        &image.camera,
                        gts,
                        &res.crops,
                        args.pnp_threshold,
                    )
                    .with_context(|| format!("scene {sid} image {}: crop figures", res.im_id))?;
                    quality.extend(q.into_iter().flatten());
                }
                if let Some(dir) = &args.vis {
                    write_overlay(dir, &scene, sid, res, image, &infos, truth.as_mut())?;
                }
                journal.record_image(
                    sid,
                    res.im_id,
                    ImageRecord {
                        estimates: res.estimates.clone(),
                        quality,
                        times: res.times.clone(),
                    },
                )
            },
        )?;
        if let Some(models) = &mut multiview {
            let est: Vec<_> = journal
                .done_images(sid)
                .flat_map(|(_, r)| r.estimates.iter().cloned())
                .collect();
            let t = std::time::Instant::now();
            let cams = dpod::multiview::camera_poses(&scene, camera_poses)?;
            let sets = dpod::multiview::view_sets(&scene.image_ids(), &cams, args.views, sampling);
            let mut sets_done =
                dpod::progress::Progress::new("multi-view refinement", sets.len() as u64, "sets");
            let refined = dpod::multiview::refine_scene_with_progress(
                &scene,
                sid,
                &est,
                &cams,
                &sets,
                &mut pipeline.predictor,
                models,
                &dpod_refine::RefineConfig::default(),
                &mut |set| sets_done.inc(&format!("scene {sid} views {set:?}")),
            )?;
            sets_done.finish();
            let secs = t.elapsed().as_secs_f64();
            // Each image's time gains its share of the scene's refinement.
            let per = secs / scene.image_ids().len().max(1) as f64;
            let time: std::collections::BTreeMap<u32, f64> =
                est.iter().map(|e| (e.im_id, e.time)).collect();
            let estimates = refined
                .into_iter()
                .map(|mut e| {
                    e.time = time.get(&e.im_id).copied().unwrap_or(0.0) + per;
                    e
                })
                .collect();
            journal.record_scene(
                sid,
                SceneRecord {
                    estimates,
                    refine_s: secs,
                },
            )?;
        }
    }
    progress.finish();
    // Everything the results files hold comes from the journal, so that a resumed run writes
    // what an unbroken one would.
    let mut all = Vec::new();
    let mut quality = Vec::new();
    let mut times = StageTimes::default();
    for &sid in &scenes {
        for (im, rec) in journal.done_images(sid) {
            times.add(&rec.times);
            quality.extend(rec.quality.iter().map(|q| (sid, im, *q)));
            if !journal.scenes.contains_key(&sid) {
                all.extend(rec.estimates.iter().cloned());
            }
        }
        if let Some(rec) = journal.scenes.get(&sid) {
            times.refine += rec.refine_s;
            all.extend(rec.estimates.iter().cloned());
        }
    }
    let json = serde_json::json!({
        "results": all.iter().map(|e| serde_json::json!({
            "scene_id": e.scene_id, "im_id": e.im_id, "obj_id": e.obj_id, "score": e.score,
            "R": e.r, "t": e.t, "time": e.time,
        })).collect::<Vec<_>>(),
        "timings_s": times,
        "variant": args.variant,
    });
    // The JSON goes last: where it exists, the CSV beside it is from the same run.
    if jpath.exists() {
        std::fs::remove_file(&jpath).with_context(|| format!("removing {}", jpath.display()))?;
    }
    if let Some(path) = &args.correspondence_errors {
        write_correspondence_errors(path, &quality)?;
    }
    dpod::eval::write_results(&args.out, &all)?;
    dpod::data::write_atomic(&jpath, serde_json::to_string_pretty(&json)?.as_bytes())?;
    journal.remove()?;
    let per = |t: f64| 1e3 * t / times.images.max(1) as f64;
    println!(
        "{} poses for {} images ({:.0} ms per image: detector {:.0} ms, pipeline {:.0} ms \
         (correspondences {:.0} ms, poses {:.0} ms), refinement {:.0} ms) -> {} and {}",
        all.len(),
        times.images,
        per(times.load + times.detect + times.pipeline + times.refine),
        per(times.detect),
        per(times.pipeline),
        per(times.correspondences),
        per(times.solve),
        per(times.refine),
        args.out.display(),
        jpath.display()
    );
    Ok(())
}

/// The `--vis` overlay of one image: 3D boxes (ground truth green, estimates blue) and the
/// predicted and ground-truth NOCS crops.
fn write_overlay(
    dir: &std::path::Path,
    scene: &dpod::data::Scene,
    sid: u32,
    res: &dpod::estimate::ImageResult,
    image: &dpod::pipeline::ImageInput<'_>,
    infos: &std::collections::BTreeMap<u32, dpod::mesh::ModelInfo>,
    truth: Option<&mut dpod::crop_quality::GroundTruthModels>,
) -> Result<()> {
    let mut img =
        dpod::overlay::to_image(image.width, image.height, image.rgb).context("image buffer")?;
    let gts = scene
        .gt
        .get(&res.im_id)
        .map(Vec::as_slice)
        .unwrap_or_default();
    for g in gts {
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
    let panels = nocs_panels(res, image, gts, infos, truth.context("set up with --vis")?)?;
    let img = dpod::overlay::with_panels(&img, &panels);
    let path = dir.join(format!("{sid:06}_{:06}.png", res.im_id));
    dpod_plot::save_png_atomic(&img, &path).with_context(|| format!("writing {}", path.display()))
}

/// The `--correspondence-errors` CSV, and a summary of the crop figures on stderr.
fn write_correspondence_errors(
    path: &std::path::Path,
    quality: &[(u32, u32, dpod::crop_quality::CropQuality)],
) -> Result<()> {
    let mut csv = String::from("scene_id,im_id,obj_id,corr_err_mm\n");
    let mut errors = Vec::new();
    let mut centre = Vec::new();
    for (sid, im, q) in quality {
        if let (Some(e), Some(c)) = (q.corr_err_mm, q.centre_err_mm) {
            csv.push_str(&format!("{sid},{im},{},{e}\n", q.obj_id));
            errors.push(e);
            centre.push(c);
        }
    }
    dpod::data::write_atomic(path, csv.as_bytes())?;
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    let n = quality.len().max(1) as f64;
    let mut inliers: Vec<f64> = quality
        .iter()
        .filter_map(|q| q.2.true_pose_inliers)
        .collect();
    eprintln!(
        "{} crops with ground truth: mean mask IoU {:.3} (the detection box as a mask {:.3}), \
         median correspondence error {:.1} mm over {} crops (the model centre as every \
         prediction {:.1} mm), median true-pose inlier fraction {:.3} -> {}",
        quality.len(),
        quality.iter().map(|q| q.2.mask_iou).sum::<f64>() / n,
        quality.iter().map(|q| q.2.box_iou).sum::<f64>() / n,
        median(&mut errors),
        errors.len(),
        median(&mut centre),
        median(&mut inliers),
        path.display()
    );
    let mut per_object: std::collections::BTreeMap<u32, Vec<_>> = Default::default();
    for (_, _, q) in quality {
        per_object.entry(q.obj_id).or_default().push(q);
    }
    for (id, qs) in per_object {
        let mut errors: Vec<f64> = qs.iter().filter_map(|q| q.corr_err_mm).collect();
        let mut inliers: Vec<f64> = qs.iter().filter_map(|q| q.true_pose_inliers).collect();
        eprintln!(
            "  object {id}: {} crops, mean mask IoU {:.3}, median correspondence error {:.1} mm, \
             median true-pose inlier fraction {:.3}",
            qs.len(),
            qs.iter().map(|q| q.mask_iou).sum::<f64>() / qs.len() as f64,
            median(&mut errors),
            median(&mut inliers),
        );
    }
    Ok(())
}

/// Per crop of `res`: the predicted NOCS and, when the image has ground truth of the object,
/// the ground-truth NOCS rendered through the same crop (the instance nearest the estimate,
/// or the box centre when the crop has no pose).
fn nocs_panels(
    res: &dpod::estimate::ImageResult,
    image: &dpod::pipeline::ImageInput<'_>,
    gts: &[dpod::data::GtPose],
    infos: &std::collections::BTreeMap<u32, dpod::mesh::ModelInfo>,
    truth: &mut dpod::crop_quality::GroundTruthModels,
) -> Result<Vec<Vec<image::RgbImage>>> {
    use dpod::geometry::{DVec3, NocsFrame, Pose};
    let cam = &image.camera;
    let mut panels = Vec::new();
    let mut views = Vec::new();
    let mut slots = Vec::new();
    for c in &res.crops {
        let id = c.detection.obj_id;
        let info = &infos[&id];
        let frame = NocsFrame::new(info.min.into(), info.size.map(|s| s.max(1e-9)).into())?;
        let pred = dpod::overlay::predicted_nocs(&c.crop, &c.correspondences, &frame);
        panels.push(vec![dpod::overlay::nocs_panel(c.crop.size, &pred)]);
        let est = res
            .poses
            .iter()
            .find(|p| p.detection.bbox == c.detection.bbox && p.detection.obj_id == id);
        let b = c.detection.bbox;
        let centre = DVec3::new(b[0] + 0.5 * b[2], b[1] + 0.5 * b[3], 0.0);
        let gt = gts
            .iter()
            .filter(|g| g.obj_id == id)
            .map(|g| Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c))
            .min_by(|a, b| {
                let d = |p: &Pose| match est {
                    Some(e) => (p.t - e.pose.t).length(),
                    None => {
                        let u = DVec3::new(
                            cam.fx * p.t.x / p.t.z + cam.cx,
                            cam.fy * p.t.y / p.t.z + cam.cy,
                            0.0,
                        );
                        (u - centre).length()
                    }
                };
                d(a).total_cmp(&d(b))
            });
        let (Some(gt), Some(mesh)) = (gt, truth.models.index(id)) else {
            continue;
        };
        let (fx, fy, cx, cy) = c.crop.crop_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy);
        let s = c.crop.size as u32;
        let mut v = dpod::render::View::new(dpod::render::Intrinsics { fx, fy, cx, cy }, s, s);
        v.instances.push(dpod::render::RenderInstance {
            mesh,
            rotation: gt.r_row_major(),
            translation: gt.t.to_array(),
            nocs: Some(dpod::render::NocsFrame {
                min: info.min,
                size: info.size,
            }),
        });
        views.push(v);
        slots.push(panels.len() - 1);
    }
    if !views.is_empty() {
        let rendered = truth
            .renderer
            .render(&truth.models.store, &views, &Default::default())?;
        for (r, &k) in rendered.iter().zip(&slots) {
            let n: Vec<Option<[f64; 3]>> = r
                .instance
                .iter()
                .zip(&r.nocs)
                .map(|(&i, c)| (i == 0).then(|| c.map(f64::from)))
                .collect();
            panels[k].push(dpod::overlay::nocs_panel(r.width as usize, &n));
        }
    }
    Ok(panels)
}

#[cfg(test)]
mod tests {
    use super::parse_pnp_refit;
    use dpod::geometry::PnpRefit;

    #[test]
    fn pnp_refit_parses_its_two_forms_and_refuses_the_rest() {
        assert_eq!(
            parse_pnp_refit("reprojection").unwrap(),
            PnpRefit::Reprojection
        );
        assert_eq!(
            parse_pnp_refit("object-space").unwrap(),
            PnpRefit::ObjectSpace { factor: 2.0 }
        );
        assert_eq!(
            parse_pnp_refit("object-space:1.5").unwrap(),
            PnpRefit::ObjectSpace { factor: 1.5 }
        );
        for bad in [
            "",
            "object",
            "object-space:",
            "object-space:-1",
            "object-space:inf",
            "reprojection:1",
        ] {
            let e = parse_pnp_refit(bad).unwrap_err().to_string();
            assert!(e.contains("--pnp-refit"), "{bad:?}: {e}");
        }
    }
}
