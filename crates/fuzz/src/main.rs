//! `dpod-fuzz` (run it as `cargo xtask fuzz`): fuzzes the targets of `dpod_fuzz` and prints,
//! per target, the inputs tried, accepted and refused, the time and the first failure.
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use clap::Parser;
use dpod_fuzz::{all_targets, quiet_panics, run_target, save_failure, RunOptions};

#[derive(Parser)]
#[command(
    name = "dpod-fuzz",
    about = "Fuzz dpod's loaders, readers and solvers (random and mutated inputs; panics, hangs \
             and wrong answers are failures)",
    after_help = "Example:\n  cargo xtask fuzz --inputs 1000000 --jobs 2\n  cargo xtask fuzz ply pnp_ransac --inputs 20000"
)]
struct Args {
    /// Targets to run (default: all); `--list` prints them.
    targets: Vec<String>,
    /// Inputs per target.
    #[arg(long, default_value_t = 100_000)]
    inputs: u64,
    /// Stop each target after this many seconds.
    #[arg(long, default_value_t = 3600.0)]
    max_seconds: f64,
    /// One input running longer than this many seconds is a hang.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Targets fuzzed at the same time.
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Failing inputs are written here, as `<target>/<kind>-<hash>.bin`.
    #[arg(long, default_value = "target/fuzz-failures")]
    failures: PathBuf,
    /// Print the targets and stop.
    #[arg(long)]
    list: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let all = all_targets();
    if args.list {
        for t in &all {
            println!("{}", t.name());
        }
        return ExitCode::SUCCESS;
    }
    let chosen: Vec<Arc<dyn dpod_fuzz::Target>> = if args.targets.is_empty() {
        all
    } else {
        let mut v = Vec::new();
        for name in &args.targets {
            match all.iter().find(|t| t.name() == name) {
                Some(t) => v.push(t.clone()),
                None => {
                    eprintln!("error: no fuzz target {name:?} (--list prints them)");
                    return ExitCode::FAILURE;
                }
            }
        }
        v
    };
    if !(args.max_seconds > 0.0 && args.timeout > 0.0 && args.timeout.is_finite()) {
        eprintln!("error: --max-seconds and --timeout must be positive");
        return ExitCode::FAILURE;
    }
    quiet_panics();
    let opts = RunOptions {
        inputs: args.inputs,
        max_time: Duration::from_secs_f64(args.max_seconds.min(1e9)),
        input_timeout: Duration::from_secs_f64(args.timeout),
        seed: args.seed,
    };
    let queue = std::sync::Mutex::new(chosen.into_iter());
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..args.jobs.max(1) {
            s.spawn(|| loop {
                let Some(t) = queue.lock().unwrap().next() else {
                    break;
                };
                let name = t.name();
                let r = run_target(t, &opts, |n| {
                    if n.is_multiple_of(100_000) {
                        eprintln!("{name}: {n} inputs");
                    }
                });
                eprintln!(
                    "{name}: {} inputs in {:.1} s{}",
                    r.inputs,
                    r.seconds,
                    if r.failure.is_some() { ", FAILED" } else { "" }
                );
                results.lock().unwrap().push(r);
            });
        }
    });
    let results = results.into_inner().unwrap();
    println!(
        "{:<22} {:>10} {:>10} {:>10} {:>9} {:>10}  result",
        "target", "inputs", "accepted", "refused", "seconds", "inputs/s"
    );
    let mut failed = false;
    for r in &results {
        let verdict = match &r.failure {
            None => "ok".to_string(),
            Some(f) => {
                failed = true;
                let saved = save_failure(&args.failures, f)
                    .map(|p| p.display().to_string())
                    .unwrap_or_else(|e| format!("(not saved: {e})"));
                format!("{:?}: {} -> {saved}", f.kind, f.message)
            }
        };
        println!(
            "{:<22} {:>10} {:>10} {:>10} {:>9.1} {:>10.0}  {verdict}",
            r.target,
            r.inputs,
            r.accepted,
            r.rejected,
            r.seconds,
            r.inputs as f64 / r.seconds.max(1e-9)
        );
    }
    // A hung worker thread cannot be joined; leave without waiting for it.
    std::process::exit(if failed { 1 } else { 0 })
}
