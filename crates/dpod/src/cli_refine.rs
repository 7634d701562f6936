//! `dpod refine`: multi-view refinement of BOP results (see `dpod::multiview`).
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use dpod::estimate::NetworksConfig;
use dpod::multiview::{
    camera_poses, parse_camera_poses, parse_sampling, refine_models, refine_scene_with_progress,
    view_sets,
};
use dpod_refine::RefineConfig;

#[derive(Args)]
#[command(
    after_help = "Example (a static multi-view scene of the demo object):\n  \
    dpod synth --models assets/demo/models --out /tmp/seq --images 6 --objects-per-image 1 \
    --static-scene 30\n  \
    dpod estimate --dataset /tmp/seq --models assets/demo/cenet/networks.json --out /tmp/est.csv\n  \
    dpod refine --dataset /tmp/seq --models assets/demo/cenet/networks.json \
    --estimates /tmp/est.csv --views 2 --sampling random --out /tmp/refined.csv\n  \
    dpod eval --dataset /tmp/seq --split test --results /tmp/refined.csv --out /tmp/eval.json"
)]
pub struct RefineArgs {
    /// BOP dataset root.
    #[arg(long)]
    dataset: PathBuf,
    #[arg(long, default_value = "test")]
    split: String,
    /// Only this scene.
    #[arg(long)]
    scene: Option<u32>,
    /// Networks config (object id → CENet weights) giving the per-view predictions.
    #[arg(long)]
    models: PathBuf,
    /// BOP results CSV with the per-view initial poses (e.g. from `dpod estimate`).
    #[arg(long)]
    estimates: PathBuf,
    /// Refined results CSV.
    #[arg(long)]
    out: PathBuf,
    /// Views per refinement set: 2 or 4.
    #[arg(long, default_value_t = 2)]
    views: usize,
    /// closest | random | furthest cameras for each set.
    #[arg(long, default_value = "random")]
    sampling: String,
    /// `scene` (cam_R_w2c / cam_t_w2c of scene_camera.json) or `gt:OBJ` (the ground-truth pose
    /// of object OBJ in each image as the world frame, as the paper's evaluation does).
    #[arg(long, default_value = "scene")]
    camera_poses: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Iteration cap of the optimiser.
    #[arg(long, default_value_t = 80)]
    iterations: usize,
    /// A view keeps its own estimate where that estimate's score (eq. 7, lower is better) is
    /// below this fraction of the joint pose's (`RefineConfig::keep_initial_below`): 0 turns
    /// the rule off, 1 keeps every own estimate that explains the view better.
    #[arg(long, default_value_t = RefineConfig::default().keep_initial_below)]
    keep_initial_below: f64,
}

pub fn run(args: &RefineArgs) -> Result<()> {
    use dpod::outputs::{self, NamedPath};
    if args.views == 0 {
        bail!("--views must be at least 1, not 0");
    }
    if !(1..=100_000).contains(&args.iterations) {
        bail!(
            "--iterations must be between 1 and 100000, not {}",
            args.iterations
        );
    }
    if !(0.0..=1.0).contains(&args.keep_initial_below) {
        bail!(
            "--keep-initial-below must be between 0 and 1, not {}",
            args.keep_initial_below
        );
    }
    outputs::check_distinct(
        &[NamedPath::new("--out", &args.out)],
        &[
            NamedPath::new("--estimates", &args.estimates),
            NamedPath::new("--models", &args.models),
        ],
    )?;
    outputs::prepare_file("--out", &args.out)?;
    outputs::remove_stale_temporaries(&args.out);
    let sampling = parse_sampling(&args.sampling, args.seed)?;
    let how = parse_camera_poses(&args.camera_poses)?;
    let ds = dpod::data::BopDataset::open(&args.dataset)?;
    let infos = dpod::mesh::load_models_info(&ds.models_info_path())
        .with_context(|| format!("reading {}", ds.models_info_path().display()))?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    let nets = NetworksConfig::load(&args.models)?;
    let mut predictor = nets.predictor(&ctx, &infos)?;
    predictor.check_variant(dpod::pipeline::Variant::Rgb)?;
    let estimates = dpod::eval::load_results(&args.estimates)?;
    let mut models = refine_models(&ctx, &ds, &infos, nets.networks.keys().copied())?;
    let cfg = RefineConfig {
        max_iterations: args.iterations,
        keep_initial_below: args.keep_initial_below,
        ..Default::default()
    };
    let scenes = {
        let all = ds.scene_ids(&args.split)?;
        match args.scene {
            Some(s) if !all.contains(&s) => bail!(
                "--scene {s}: {} has no scene {s} (it has {all:?})",
                ds.split_dir(&args.split).display()
            ),
            Some(s) => vec![s],
            None => all,
        }
    };
    let mut out = Vec::new();
    let t0 = std::time::Instant::now();
    // The sets of every scene first, so that the progress knows the total.
    let mut work = Vec::new();
    for sid in scenes {
        let scene = dpod::data::Scene::open(&ds, &args.split, sid)?;
        let cams = camera_poses(&scene, how)?;
        let ims: Vec<u32> = scene.image_ids();
        let sets = view_sets(&ims, &cams, args.views, sampling);
        work.push((sid, scene, cams, sets));
    }
    let n_sets: usize = work.iter().map(|w| w.3.len()).sum();
    let mut progress = dpod::progress::Progress::new("refine", n_sets as u64, "sets");
    for (sid, scene, cams, sets) in &work {
        out.extend(refine_scene_with_progress(
            scene,
            *sid,
            &estimates,
            cams,
            sets,
            &mut predictor,
            &mut models,
            &cfg,
            &mut |set| progress.inc(&format!("scene {sid} views {set:?}")),
        )?);
    }
    progress.finish();
    dpod::eval::write_results(&args.out, &out)?;
    println!(
        "{} refined poses from {n_sets} sets of up to {} views in {:.1} s -> {}",
        out.len(),
        args.views,
        t0.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}
