//! `dpod eval`: BOP19 evaluation of a BOP results CSV (see the `dpod-eval` crate).
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use dpod_data::BopDataset;
use dpod_eval::{DepthRenderer, EvalConfig, EvalModels, GpuDepthRenderer};

#[derive(Args)]
#[command(
    after_help = "Example:\n  dpod eval --dataset ../shared/data/lmo --split test --results results.csv --out eval.json"
)]
pub struct EvalArgs {
    /// BOP dataset root (with models_eval/ or models/, camera.json, SPLIT/SCENE/...).
    #[arg(long)]
    pub dataset: PathBuf,
    /// Split folder.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// BOP results CSV (scene_id,im_id,obj_id,score,R,t,time).
    #[arg(long)]
    pub results: PathBuf,
    /// Targets file (default: DATASET/test_targets_bop19.json).
    #[arg(long)]
    pub targets: Option<PathBuf>,
    /// Output JSON.
    #[arg(long)]
    pub out: PathBuf,
    /// Per-instance correspondence errors (CSV `scene_id,im_id,obj_id,corr_err_mm`: the
    /// paper's symmetry-aware median L2 error); summarised in the report when given.
    #[arg(long)]
    pub correspondences: Option<PathBuf>,
    /// Skip VSD (no GPU needed).
    #[arg(long)]
    pub no_vsd: bool,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    use dpod::outputs::{self, NamedPath};
    // The output is checked before the evaluation, and may not overwrite an input.
    let mut inputs = vec![NamedPath::new("--results", &args.results)];
    inputs.extend(args.targets.iter().map(|t| NamedPath::new("--targets", t)));
    inputs.extend(
        args.correspondences
            .iter()
            .map(|c| NamedPath::new("--correspondences", c)),
    );
    outputs::check_distinct(&[NamedPath::new("--out", &args.out)], &inputs)?;
    outputs::prepare_file("--out", &args.out)?;
    outputs::remove_stale_temporaries(&args.out);
    let ds = BopDataset::open(&args.dataset)?;
    let targets = match &args.targets {
        Some(p) => dpod_data::load_test_targets(p)?,
        None => ds.test_targets()?.with_context(|| {
            format!(
                "{} has no test_targets_bop19.json (pass --targets)",
                args.dataset.display()
            )
        })?,
    };
    let estimates = dpod_eval::load_results(&args.results)?;
    let mut ids: Vec<u32> = targets.iter().map(|t| t.obj_id).collect();
    ids.sort_unstable();
    ids.dedup();
    let models = EvalModels::load(&ds, &ids)?;
    let mut renderer = if args.no_vsd {
        None
    } else {
        let ctx = dpod_gpu::GpuContext::shared()?;
        Some(GpuDepthRenderer::new(ctx, &models)?)
    };
    let cfg = EvalConfig::default();
    eprintln!(
        "eval: {} estimates, {} targets, models from {}",
        estimates.len(),
        targets.len(),
        models.dir.display()
    );
    let mut report = dpod_eval::evaluate(
        &ds,
        &args.split,
        &targets,
        &estimates,
        &models,
        &cfg,
        renderer.as_mut().map(|r| r as &mut dyn DepthRenderer),
        true,
    )?;
    if let Some(p) = &args.correspondences {
        let v = dpod_eval::correspondence::load_instance_errors(p)?;
        report.correspondence_error = Some(dpod_eval::correspondence::summarize(&v));
    }
    // The table says on how many images VSD was skipped and why (one line, not one per image).
    print!("{}", report.table());
    dpod_data::write_atomic(&args.out, report.to_json().as_bytes())?;
    eprintln!("eval: wrote {}", args.out.display());
    Ok(())
}
