//! `dpod train`: trains a CENet on synthetic crops of a CAD model (see `dpod-train`).
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

#[derive(Args)]
#[command(
    after_help = "Example:\n  dpod train --config assets/demo/cenet/train.json --out runs/demo\n  \
    dpod train --config assets/demo/cenet/train.json --out runs/demo --resume"
)]
pub struct TrainArgs {
    /// Training config (JSON; paths in it are relative to the file).
    #[arg(long)]
    config: PathBuf,
    /// Output folder: checkpoint, log.csv, curves.png, validation.json, model.safetensors.
    #[arg(long)]
    out: PathBuf,
    /// Continue from OUT/checkpoint.safetensors (same config): ends with the same weights as
    /// an unbroken run.
    #[arg(long)]
    resume: bool,
    /// Use this background-photo folder instead of the config's.
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// Override the config's number of steps.
    #[arg(long)]
    steps: Option<u64>,
}

pub fn run(args: &TrainArgs) -> Result<()> {
    let mut cfg = dpod_train::TrainConfig::load(&args.config)?;
    if let Some(b) = &args.backgrounds {
        cfg.backgrounds = Some(b.clone());
    }
    if let Some(s) = args.steps {
        cfg.steps = s;
    }
    let ctx = dpod::gpu::GpuContext::shared()?;
    eprintln!(
        "training object {} ({:?}, {} × {} crops, batch {}) for {} steps on {}",
        cfg.object,
        cfg.network.encoder,
        cfg.network.input_size,
        cfg.network.input_size,
        cfg.batch_size,
        cfg.steps,
        ctx.adapter
    );
    let s = dpod_train::train(
        ctx,
        &cfg,
        &dpod_train::TrainOptions {
            out: args.out.clone(),
            resume: args.resume,
            stop_after: None,
            progress: true,
        },
    )
    .with_context(|| format!("training with {}", args.config.display()))?;
    println!(
        "step {}: loss {:.4} (first {:.4}), {:.2} samples/s",
        s.step, s.last_loss, s.first_loss, s.samples_per_s
    );
    if let Some(v) = s.validation {
        println!(
            "validation: mask IoU {:.3}, median correspondence error {:.1} mm, ADD recall {:.3}",
            v.mask_iou, v.median_corr_err_mm, v.add_recall
        );
    }
    println!("model: {}", s.model.display());
    Ok(())
}
