//! The `dpod` command-line interface.
use clap::{Parser, Subcommand};

mod cli_demo;
mod cli_detect;
mod cli_estimate;
mod cli_eval;
mod cli_refine;
mod cli_render;
mod cli_synth;
mod cli_train;
mod solve;

#[derive(Parser)]
#[command(
    name = "dpod",
    version,
    about = "DPODv2 6-DoF object pose estimation on wgpu"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Solve poses from correspondences given as JSON (PnP or Kabsch, with RANSAC).
    Solve(solve::SolveArgs),
    /// Render a synthetic BOP-format dataset of CAD models (RGB, depth, masks, ground truth).
    Synth(cli_synth::SynthArgs),
    /// Dump CENet training crops (input, mask, NOCS target) as PNGs for inspection.
    SynthCrops(cli_synth::SynthCropsArgs),
    /// Write the procedural demo object (PLY + models_info.json).
    DemoObject(cli_synth::DemoObjectArgs),
    /// Print the GPU adapter dpod uses (choose one with DPOD_ADAPTER=vulkan|gl|cpu|NAME).
    #[command(after_help = "Example:\n  DPOD_ADAPTER=llvmpipe dpod info")]
    Info,
    /// Render every ground-truth instance of a BOP image: depth, NOCS, masks, colour, gt-info.
    Render(cli_render::RenderArgs),
    /// Render a scene of the bundled demo object, estimate its poses with the bundled CENet,
    /// print the errors and write overlays.
    Demo(cli_demo::DemoArgs),
    /// Detect objects with the built-in 2D detector on a BOP dataset (BOP detections JSON,
    /// recall and IoU against the ground truth).
    Detect(cli_detect::DetectArgs),
    /// Estimate poses on a BOP dataset with trained CENets (BOP results CSV + JSON timings).
    Estimate(cli_estimate::EstimateArgs),
    /// Refine BOP results jointly over sets of calibrated views (soft-rasterizer refiner).
    Refine(cli_refine::RefineArgs),
    /// Train a CENet on synthetic crops of a CAD model, or the detector on synthetic scenes
    /// (config file, checkpoints, resume).
    Train(cli_train::TrainArgs),
    /// Evaluate BOP results (BOP19 protocol: VSD, MSSD, MSPD, AR) and ADD(-S) recall.
    Eval(cli_eval::EvalArgs),
    /// Rewrite a CENet's weights as bf16 (half the file) or f32.
    ConvertWeights(cli_train::ConvertArgs),
}

fn info() -> anyhow::Result<()> {
    let ctx = dpod::gpu::GpuContext::shared()?;
    println!("dpod {} on {}", env!("CARGO_PKG_VERSION"), ctx.adapter);
    if ctx.subgroup_min_size > 0 {
        println!(
            "subgroups of >= {} invocations; max 2D texture {}",
            ctx.subgroup_min_size, ctx.limits.max_texture_dimension_2d
        );
    } else {
        println!(
            "no subgroups (the texture GEMM convolutions are off); max 2D texture {}",
            ctx.limits.max_texture_dimension_2d
        );
    }
    Ok(())
}

fn main() {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Solve(args) => solve::run(args),
        Command::Render(args) => cli_render::run(args),
        Command::Info => info(),
        Command::Eval(args) => cli_eval::run(args),
        Command::Train(args) => cli_train::run(args),
        Command::Demo(args) => cli_demo::run(args),
        Command::Refine(args) => cli_refine::run(args),
        Command::Estimate(args) => cli_estimate::run(args),
        Command::Detect(args) => cli_detect::run(args),
        Command::Synth(args) => cli_synth::run(args),
        Command::DemoObject(args) => cli_synth::run_demo_object(args),
        Command::SynthCrops(args) => cli_synth::run_synth_crops(args),
        Command::ConvertWeights(args) => cli_train::run_convert(args),
    };
    if let Err(e) = result {
        eprintln!("error: {}", error_chain(&e));
        std::process::exit(1);
    }
}

/// The error and its causes joined by ": ", leaving out a cause whose text the message
/// already contains (an OS error that a context message quotes would be printed twice).
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if out.contains(&text) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&text);
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn error_chain_prints_each_cause_once() {
        let os = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory");
        let e = anyhow::Error::new(os).context("reading a.json: No such file or directory");
        let e = e.context("loading the networks");
        assert_eq!(
            super::error_chain(&e),
            "loading the networks: reading a.json: No such file or directory"
        );
        let e = anyhow::anyhow!("inner").context("outer");
        assert_eq!(super::error_chain(&e), "outer: inner");
    }
}
