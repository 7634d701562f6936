//! `dpod train`: trains a CENet on synthetic crops of a CAD model, or (`--task detect`) the 2D
//! detector on synthetic multi-object scenes (see `dpod-train`).
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};

/// What `dpod train` trains.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Task {
    /// A CENet (one object).
    Cenet,
    /// The 2D detector (several objects).
    Detect,
}

#[derive(Args)]
#[command(
    after_help = "Example:\n  dpod train --config assets/demo/cenet/train.json --out runs/demo\n  \
    dpod train --config assets/demo/cenet/train.json --out runs/demo --resume\n  \
    dpod train --task detect --config assets/lmo/detector/train.json --out runs/detector"
)]
pub struct TrainArgs {
    /// What to train (the config format follows).
    #[arg(long, value_enum, default_value = "cenet")]
    task: Task,
    /// Training config (JSON; paths in it are relative to the file).
    #[arg(long)]
    config: PathBuf,
    /// Output folder: checkpoint, log.csv, curves.png, validation.json, model.safetensors
    /// (detector: detector.safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Continue from OUT/checkpoint.safetensors (same config): ends with the same weights as
    /// an unbroken run. With --steps N the run continues (or ends) at step N instead: N may
    /// extend a finished run, not go below the checkpoint's step; the learning-rate milestones
    /// stay those of the config.
    #[arg(long)]
    resume: bool,
    /// Use this background-photo folder instead of the config's.
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// Override the config's number of steps (at least 1).
    #[arg(long)]
    steps: Option<u64>,
}

/// The checks of `dpod train` before any GPU work: `--steps`, `--backgrounds`, `--out`
/// (created, writable) and, with `--resume`, the checkpoint and its step.
fn check_train_args(args: &TrainArgs) -> Result<()> {
    if args.steps == Some(0) {
        anyhow::bail!("--steps must be at least 1, not 0");
    }
    if let Some(b) = &args.backgrounds {
        crate::cli_synth::check_backgrounds("--backgrounds", b)?;
    }
    dpod::outputs::prepare_dir("--out", &args.out)?;
    if args.resume {
        let ckpt = args.out.join("checkpoint.safetensors");
        if !ckpt.is_file() {
            anyhow::bail!(
                "--resume: there is no checkpoint {} (leave --resume out to start the run)",
                ckpt.display()
            );
        }
        let step = dpod_train::checkpoint_step(&ckpt)?;
        if let Some(n) = args.steps {
            if n < step {
                anyhow::bail!(
                    "--steps {n} is below step {step} of the checkpoint {}: --resume can only \
                     continue a run (pass --steps {step} or more)",
                    ckpt.display()
                );
            }
        }
    }
    Ok(())
}

pub fn run(args: &TrainArgs) -> Result<()> {
    if args.task == Task::Detect {
        return run_detect(args);
    }
    let mut cfg = dpod_train::TrainConfig::load(&args.config)?;
    check_train_args(args)?;
    if let Some(b) = &args.backgrounds {
        cfg.backgrounds = Some(b.clone());
    }
    if let Some(s) = args.steps {
        cfg.steps = s;
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("config {}: {e}", args.config.display()))?;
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
    if let Some((path, count, v)) = &s.average {
        println!(
            "the mean of {count} weights ({}): mask IoU {:.3}, median correspondence error \
             {:.1} mm, ADD recall {:.3}",
            path.display(),
            v.mask_iou,
            v.median_corr_err_mm,
            v.add_recall
        );
    }
    if let Some((path, v)) = &s.interpolated {
        println!(
            "interpolated from init_weights ({}): mask IoU {:.3}, median correspondence error \
             {:.1} mm, ADD recall {:.3}",
            path.display(),
            v.mask_iou,
            v.median_corr_err_mm,
            v.add_recall
        );
    }
    println!("model: {}", s.model.display());
    Ok(())
}

fn run_detect(args: &TrainArgs) -> Result<()> {
    let mut cfg = dpod_train::DetectTrainConfig::load(&args.config)?;
    check_train_args(args)?;
    if let Some(b) = &args.backgrounds {
        cfg.backgrounds = Some(b.clone());
    }
    if let Some(s) = args.steps {
        cfg.steps = s;
    }
    cfg.validate()
        .map_err(|e| anyhow::anyhow!("config {}: {e}", args.config.display()))?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    eprintln!(
        "training the detector for objects {:?} ({} × {} input, batch {}) for {} steps on {}",
        cfg.objects,
        cfg.network.input_width,
        cfg.network.input_height,
        cfg.batch_size,
        cfg.steps,
        ctx.adapter
    );
    let s = dpod_train::train_detector(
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
        "step {}: mean loss {:.4} (first steps {:.4}), {:.2} samples/s",
        s.step, s.last_mean_loss, s.first_mean_loss, s.samples_per_s
    );
    if let Some(v) = s.validation {
        println!(
            "validation: recall@0.5 {:.3}, mean IoU {:.3}, precision {:.3}",
            v.recall, v.mean_iou, v.precision
        );
    }
    if let Some((path, count, v)) = &s.average {
        println!(
            "the mean of {count} weights ({}): recall@0.5 {:.3}, mean IoU {:.3}, precision {:.3}",
            path.display(),
            v.recall,
            v.mean_iou,
            v.precision
        );
    }
    if let Some((path, v)) = &s.interpolated {
        println!(
            "interpolated from init_weights ({}): recall@0.5 {:.3}, mean IoU {:.3}, precision \
             {:.3}",
            path.display(),
            v.recall,
            v.mean_iou,
            v.precision
        );
    }
    println!("detector: {}", s.model.display());
    Ok(())
}

/// How `dpod convert-weights` stores the tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum StorageArg {
    F32,
    /// bfloat16: half the file (how the LM-O CENets are shipped).
    Bf16,
}

#[derive(Args)]
#[command(
    after_help = "Examples:\n  dpod convert-weights --input runs/obj_000001/model.safetensors \
    --out assets/lmo/cenet/obj_000001/model.safetensors --storage bf16\n  \
    dpod convert-weights --input stage4/model.safetensors --input stage5/model_average.safetensors \
    --out soup.safetensors\n\nWith several --input files the output is their mean, tensor by \
    tensor (batch-norm statistics included; in f64, rounded once per input to f32, in the order \
    given): a \"model soup\" of runs of one network, e.g. two stages fine-tuned from the same \
    weights. Every input must be the same network (the same config and tensors)."
)]
pub struct ConvertArgs {
    /// A CENet `model.safetensors` (f32 or bf16); repeat for the mean of several.
    #[arg(long, required = true)]
    input: Vec<PathBuf>,
    /// Output file (written atomically; not the input).
    #[arg(long)]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "bf16")]
    storage: StorageArg,
}

/// `dpod convert-weights`: rewrites a CENet's weights in another storage type (the network
/// still computes in f32), or writes the mean of several runs' weights of one network.
pub fn run_convert(args: &ConvertArgs) -> Result<()> {
    use dpod::outputs::{check_distinct, prepare_file, NamedPath};
    for input in &args.input {
        crate::cli_synth::check_file("--input", input)?;
    }
    let inputs: Vec<NamedPath> = args
        .input
        .iter()
        .map(|p| NamedPath::new("--input", p))
        .collect();
    check_distinct(&[NamedPath::new("--out", &args.out)], &inputs)?;
    prepare_file("--out", &args.out)?;
    let first = dpod_cenet::CenetWeights::load(&args.input[0])?;
    let mut mean = dpod_train::WeightMean::new(first);
    for input in &args.input[1..] {
        let w = dpod_cenet::CenetWeights::load(input)?;
        mean.add(&w).with_context(|| {
            format!(
                "averaging {} with {}",
                input.display(),
                args.input[0].display()
            )
        })?;
    }
    let w = mean.mean;
    let storage = match args.storage {
        StorageArg::F32 => dpod_cenet::Storage::F32,
        StorageArg::Bf16 => dpod_cenet::Storage::Bf16,
    };
    w.save_as(&args.out, storage)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let bytes = std::fs::metadata(&args.out).map(|m| m.len()).unwrap_or(0);
    let names: Vec<String> = args.input.iter().map(|p| p.display().to_string()).collect();
    println!(
        "{}{} -> {} ({:?}, {:.1} MB)",
        if names.len() > 1 { "the mean of " } else { "" },
        names.join(" + "),
        args.out.display(),
        args.storage,
        bytes as f64 / 1e6
    );
    Ok(())
}
