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
    /// A baseline's BOP results CSV on the same targets: the report adds the AR difference
    /// (MSSD + MSPD) of `--results` against it, overall and per object, with its 95 % interval
    /// from a paired bootstrap over the images (`dpod_eval::compare`; fixed seed).
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// The baseline's per-instance correspondence errors (as `--correspondences`, which it
    /// needs, with `--baseline`): the comparison adds the median error's difference.
    #[arg(long, requires_all = ["baseline", "correspondences"])]
    pub baseline_correspondences: Option<PathBuf>,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    use dpod::outputs::{self, NamedPath};
    // The output is checked before the evaluation, and may not overwrite an input.
    let mut inputs = vec![NamedPath::new("--results", &args.results)];
    inputs.extend(
        args.baseline
            .iter()
            .map(|b| NamedPath::new("--baseline", b)),
    );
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
    let images = dpod_eval::compute_errors(
        &ds,
        &args.split,
        &targets,
        &estimates,
        &models,
        &cfg,
        renderer.as_mut().map(|r| r as &mut dyn DepthRenderer),
        true,
    )?;
    let mut report = dpod_eval::report::build_report(&images, &models, &cfg, estimates.len());
    if let Some(base) = &args.baseline {
        let base_estimates = dpod_eval::load_results(base)?;
        eprintln!("eval: the baseline's {} estimates", base_estimates.len());
        // MSSD and MSPD only: the comparison does not use VSD.
        let base_images = dpod_eval::compute_errors(
            &ds,
            &args.split,
            &targets,
            &base_estimates,
            &models,
            &cfg,
            None,
            false,
        )?;
        let d = models.diameters();
        let c = dpod_eval::compare::compare(
            dpod_eval::compare::AR_FIGURE,
            &dpod_eval::compare::image_scores(&base_images, &d, &cfg),
            &dpod_eval::compare::image_scores(&images, &d, &cfg),
            dpod_eval::compare::DEFAULT_RESAMPLES,
            0,
        )
        .with_context(|| format!("comparing with {}", base.display()))?;
        report.comparison = Some(c);
    }
    if let Some(p) = &args.correspondences {
        let v = dpod_eval::correspondence::load_instance_errors(p)?;
        report.correspondence_error = Some(dpod_eval::correspondence::summarize(&v));
        if let (Some(bp), Some(c)) = (&args.baseline_correspondences, &mut report.comparison) {
            let base = dpod_eval::correspondence::load_instance_errors(bp)?;
            c.correspondence = Some(
                dpod_eval::compare::compare_medians(
                    &base,
                    &v,
                    dpod_eval::compare::DEFAULT_RESAMPLES,
                    0,
                )
                .with_context(|| format!("comparing with {}", bp.display()))?,
            );
        }
    }
    // The table says on how many images VSD was skipped and why (one line, not one per image).
    print!("{}", report.table());
    if let (Some(c), Some(b)) = (&report.comparison, &args.baseline) {
        print!("{}", c.table(&b.display().to_string()));
    }
    dpod_data::write_atomic(&args.out, report.to_json().as_bytes())?;
    eprintln!("eval: wrote {}", args.out.display());
    Ok(())
}
