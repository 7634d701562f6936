//! `dpod demo`: a synthetic scene of the bundled demo object rendered by our rasterizer, its
//! poses estimated with the bundled CENet (ground-truth boxes, PnP-RANSAC), the errors printed
//! and an overlay written.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use dpod_data::{BopDataset, Scene};
use dpod_eval::{evaluate, EvalConfig, EvalModels, EvalReport, GpuDepthRenderer};
use dpod_geometry::{metrics, Pose};
use dpod_gpu::GpuContext;
use glam::DVec3;

use crate::estimate::{estimate_scene, DetectionSource, NetworksConfig, StageTimes};
use crate::pipeline::{Pipeline, Variant};
use crate::synth::{synthesize, SynthConfig};

/// What the demo does.
#[derive(Clone, Debug)]
pub struct DemoConfig {
    /// `models_info.json` + `obj_*.ply` of the demo object.
    pub models: PathBuf,
    /// Networks config (object → weights).
    pub networks: PathBuf,
    pub out: PathBuf,
    pub images: usize,
    pub objects_per_image: usize,
    pub seed: u64,
    pub variant: Variant,
    /// Refine each pose by point-to-plane ICP against the rendered depth.
    pub icp: bool,
    /// Boxes from the built-in detector of the networks config instead of the ground truth.
    pub builtin_detector: bool,
}

/// One instance's outcome.
#[derive(Clone, Debug)]
pub struct DemoInstance {
    pub im_id: u32,
    pub obj_id: u32,
    /// Rotation error (degrees), translation error (mm), ADD (mm); None when no pose.
    pub errors: Option<(f64, f64, f64)>,
    pub diameter: f64,
}

/// The demo's results.
pub struct DemoReport {
    pub instances: Vec<DemoInstance>,
    pub report: EvalReport,
    pub times: StageTimes,
    pub overlays: Vec<PathBuf>,
}

/// Runs the demo (see the module docs); images and overlays go under `cfg.out`.
pub fn run_demo(ctx: &Arc<GpuContext>, cfg: &DemoConfig) -> Result<DemoReport> {
    let scfg = SynthConfig {
        images: cfg.images,
        objects_per_image: cfg.objects_per_image,
        seed: cfg.seed,
        ..Default::default()
    };
    scfg.validate().context("demo")?;
    let info_path = cfg.models.join("models_info.json");
    let infos = dpod_mesh::load_models_info(&info_path)
        .with_context(|| format!("reading {}", info_path.display()))?;
    let nets = NetworksConfig::load(&cfg.networks)?;
    let mut models = BTreeMap::new();
    for id in nets.networks.keys() {
        let p = cfg.models.join(format!("obj_{id:06}.ply"));
        models.insert(
            *id,
            dpod_mesh::load_mesh(&p).with_context(|| format!("reading {}", p.display()))?,
        );
    }
    let infos: BTreeMap<_, _> = infos
        .into_iter()
        .filter(|(k, _)| models.contains_key(k))
        .collect();
    let data = cfg.out.join("dataset");
    let _ = std::fs::remove_dir_all(&data);
    synthesize(ctx, &models, &infos, &scfg, &data, "test", |_, _| {})?;
    let ds = BopDataset::open(&data)?;
    let scene = Scene::open(&ds, "test", 0)?;
    let predictor = nets.predictor(ctx, &infos)?;
    predictor.check_variant(cfg.variant)?;
    let mut pipeline = Pipeline::new(predictor, cfg.variant);
    let icp: Option<BTreeMap<u32, crate::icp_refine::IcpModel>> = cfg.icp.then(|| {
        models
            .iter()
            .map(|(id, m)| (*id, crate::icp_refine::IcpModel::new(m, &infos[id])))
            .collect()
    });
    let mut source = if cfg.builtin_detector {
        DetectionSource::Builtin(Box::new(nets.builtin_detector(ctx)?))
    } else {
        DetectionSource::GroundTruth
    };
    let mut times = StageTimes::default();
    let mut instances = Vec::new();
    let mut overlays = Vec::new();
    let estimates = estimate_scene(
        &mut pipeline,
        &ds,
        &scene,
        0,
        &mut source,
        icp.as_ref(),
        &mut times,
        |res, image| {
            let gt = &scene.gt[&res.im_id];
            let mut img = crate::overlay::to_image(image.width, image.height, image.rgb)
                .context("image buffer")?;
            for g in gt {
                let info = &infos[&g.obj_id];
                let gt_pose = Pose::from_row_major(&g.cam_r_m2c, &g.cam_t_m2c);
                crate::overlay::draw_box(
                    &mut img,
                    &image.camera,
                    &gt_pose,
                    info.min,
                    info.size,
                    crate::overlay::GROUND_TRUTH_COLOR,
                );
                // The estimate of this instance: the one whose projected centre is closest.
                let est = res
                    .poses
                    .iter()
                    .filter(|p| p.detection.obj_id == g.obj_id)
                    .min_by(|a, b| {
                        let d = |p: &Pose| (p.t - gt_pose.t).length();
                        d(&a.pose).total_cmp(&d(&b.pose))
                    });
                let errors = est.map(|e| {
                    let pts: Vec<DVec3> = models[&g.obj_id]
                        .positions
                        .iter()
                        .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
                        .collect();
                    let add = metrics::add(&e.pose, &gt_pose, &pts).unwrap_or(f64::NAN);
                    (
                        metrics::rotation_error_deg(&e.pose.r, &gt_pose.r),
                        metrics::translation_error(e.pose.t, gt_pose.t),
                        add,
                    )
                });
                if let Some(e) = est {
                    crate::overlay::draw_box(
                        &mut img,
                        &image.camera,
                        &e.pose,
                        info.min,
                        info.size,
                        crate::overlay::ESTIMATE_COLOR,
                    );
                }
                instances.push(DemoInstance {
                    im_id: res.im_id,
                    obj_id: g.obj_id,
                    errors,
                    diameter: info.diameter,
                });
            }
            let p = cfg.out.join(format!("overlay_{:06}.png", res.im_id));
            dpod_plot::save_png_atomic(&img, &p)
                .with_context(|| format!("writing {}", p.display()))?;
            overlays.push(p);
            Ok(())
        },
    )?;
    let results = cfg.out.join("results.csv");
    dpod_eval::write_results(&results, &estimates)?;
    let ids: Vec<u32> = models.keys().copied().collect();
    let eval_models = EvalModels::load(&ds, &ids)?;
    let targets = ds
        .test_targets()?
        .context("the synthetic dataset has test targets")?;
    let mut depth = GpuDepthRenderer::new(ctx.clone(), &eval_models)?;
    let report = evaluate(
        &ds,
        "test",
        &targets,
        &estimates,
        &eval_models,
        &EvalConfig::default(),
        Some(&mut depth),
        false,
    )?;
    Ok(DemoReport {
        instances,
        report,
        times,
        overlays,
    })
}

/// The default paths of the bundled demo, relative to `root` (the repository).
pub fn default_config(root: &Path) -> DemoConfig {
    DemoConfig {
        models: root.join("assets/demo/models"),
        networks: root.join("assets/demo/cenet/networks.json"),
        out: root.join("demo-out"),
        images: 4,
        objects_per_image: 2,
        seed: 7,
        variant: Variant::Rgb,
        icp: false,
        builtin_detector: false,
    }
}
