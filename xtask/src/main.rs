//! Developer commands: `cargo xtask setup | test | bench`.
//!
//! - `setup`: makes sure a Vulkan adapter exists. Without one, as root on Debian/Ubuntu, it
//!   installs Mesa's lavapipe (`mesa-vulkan-drivers libvulkan1`); otherwise it prints the
//!   command to run. Then it asks `dpod info` which adapter dpod will use.
//! - `test`: the Vulkan part of `setup`, one build of every test, `dpod info` from that build,
//!   then every test of the workspace.
//! - `bench`: `setup`, then the benchmarks (`cargo bench --workspace`), extra arguments passed on.
//! - `demo`: `setup`, then `dpod demo` on the bundled demo object and model, both from the one
//!   release build (`setup` builds `dpod info` in the profile of the command that follows).
//! - `fuzz`: the fuzz harness of `crates/fuzz` (release build; `cargo xtask fuzz --help`), e.g.
//!   `cargo xtask fuzz --inputs 1000000 --jobs 2`.
//! - `train-demo`: regenerates the demo object (`assets/demo/models`) and retrains its CENet
//!   in two stages (`assets/demo/cenet/train.json`, then `finetune.json` from its result),
//!   copying the model, logs, curves and validation metrics into `assets/demo/cenet/`, then the
//!   demo detector (`assets/demo/detector/train.json`) into `assets/demo/detector/`. Extra
//!   arguments go to every `dpod train` run (e.g. `--resume` after an interruption).
//! - `train-lmo`: retrains the eight LM-O CENets (synthetic data only) one after the other, each
//!   in stages: `assets/lmo/cenet/obj_*/train.json` in `target/train-lmo/`, then
//!   `finetune.json` from its result in `target/train-lmo-ft/`, then each `stageK.json` there
//!   is (K = 3, 4, …) from the stage before's result in `target/train-lmo-sK/`; writes each
//!   model of the last stage (as bf16; its interpolation back to its start where its config
//!   has `interpolate_start`, else the mean of its tail's weights where it has `average`),
//!   every stage's logs and curves (`finetune_`, `stageK_`
//!   prefixes) and the validation metrics into its `assets/lmo/cenet/obj_*` folder; then the
//!   LM-O detector (`assets/lmo/detector/train.json` in `target/train-lmo-detector/`, then
//!   each `stageK.json` there is, K = 2, 3, …, in `target/train-lmo-detector-sK/`; the last
//!   stage's weights (its interpolation back to its start where its config has
//!   `interpolate_start`, else the mean of its tail's where it has `average`) and validation
//!   metrics, every stage's log and curves into `assets/lmo/detector/`). Extra arguments go to
//!   every `dpod train` run.
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

const APT_PACKAGES: &[&str] = &["mesa-vulkan-drivers", "libvulkan1"];

fn run(cmd: &mut Command) -> Result<(), String> {
    eprintln!("xtask: running {cmd:?}");
    let status = cmd
        .status()
        .map_err(|e| format!("could not start {cmd:?}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{cmd:?} failed with {status}"))
    }
}

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

/// Whether the Vulkan loader and at least one driver manifest are installed.
fn vulkan_present() -> bool {
    let loader = [
        "/usr/lib/x86_64-linux-gnu",
        "/usr/lib/aarch64-linux-gnu",
        "/usr/lib",
        "/usr/lib64",
    ]
    .iter()
    .any(|d| Path::new(d).join("libvulkan.so.1").exists());
    let icd = [
        "/usr/share/vulkan/icd.d",
        "/etc/vulkan/icd.d",
        "/usr/local/share/vulkan/icd.d",
    ]
    .iter()
    .any(|d| {
        std::fs::read_dir(d)
            .map(|mut r| {
                r.any(|e| e.is_ok_and(|e| e.path().extension().is_some_and(|x| x == "json")))
            })
            .unwrap_or(false)
    });
    loader && icd
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// Installs lavapipe where no Vulkan driver is present (as root with apt-get), or says how.
fn ensure_vulkan() -> Result<(), String> {
    if !vulkan_present() && cfg!(target_os = "linux") {
        let install = format!("apt-get install -y {}", APT_PACKAGES.join(" "));
        if is_root() && Path::new("/usr/bin/apt-get").exists() {
            eprintln!("xtask: no Vulkan driver found; installing lavapipe");
            run(Command::new("apt-get").arg("update").arg("-q"))?;
            run(Command::new("apt-get")
                .args(["install", "-y", "-q"])
                .args(APT_PACKAGES)
                .env("DEBIAN_FRONTEND", "noninteractive"))?;
        } else {
            return Err(format!(
                "no Vulkan driver found. Install one, e.g. `sudo {install}` (Mesa's lavapipe, a \
                 CPU implementation) or your GPU vendor's driver, then run `cargo xtask setup` again"
            ));
        }
    }
    Ok(())
}

/// `dpod info` is built with `profile` (`release` before `demo`, `bench` and the training
/// commands): the build the next command needs anyway, so that the workspace compiles once,
/// not twice.
fn setup(profile: &str) -> Result<(), String> {
    ensure_vulkan()?;
    run(cargo().args([
        "run",
        "--profile",
        profile,
        "--quiet",
        "--package",
        "dpod",
        "--",
        "info",
    ]))
}

/// The cargo target directory (`cargo metadata`'s `target_directory`).
fn target_dir() -> Option<PathBuf> {
    let out = cargo()
        .args(["metadata", "--no-deps", "--format-version", "1"])
        .output()
        .ok()?;
    let text = String::from_utf8(out.stdout).ok()?;
    let key = "\"target_directory\":\"";
    let start = text.find(key)? + key.len();
    let end = start + text[start..].find('"')?;
    Some(PathBuf::from(text[start..end].replace("\\\\", "\\")))
}

/// `cargo xtask test [cargo test args] [-- test args]`: Vulkan, one build of every test (the
/// feature set of the whole workspace with its dev-dependencies: `cargo run -p dpod` alone
/// resolves other features for serde, rayon and gltf, and the workspace then compiled twice,
/// 10 + 5 minutes on 2 cores), `dpod info` from that build, then the tests.
fn test(extra: &[String]) -> Result<(), String> {
    ensure_vulkan()?;
    let split = extra.iter().position(|a| a == "--").unwrap_or(extra.len());
    run(cargo()
        .args(["test", "--workspace", "--no-run"])
        .args(&extra[..split]))?;
    let exe = format!("dpod{}", std::env::consts::EXE_SUFFIX);
    match target_dir().map(|d| d.join("debug").join(exe)) {
        Some(dpod) if dpod.exists() => run(Command::new(dpod).arg("info"))?,
        _ => setup("test")?,
    }
    run(cargo()
        .args(["test", "--workspace", "--no-fail-fast"])
        .args(extra))
}

/// Regenerates the demo object and retrains the demo CENet (see the module docs).
fn train_demo(extra: &[String]) -> Result<(), String> {
    let dpod = |args: &[&str]| {
        let mut c = cargo();
        c.args(["run", "--release", "--package", "dpod", "--"])
            .args(args);
        c
    };
    run(&mut dpod(&["demo-object", "--out", "assets/demo/models"]))?;
    // Stage 1 (train.json) from scratch, stage 2 (finetune.json) from stage 1's model.
    for (config, out, prefix) in [
        ("assets/demo/cenet/train.json", "target/train-demo", ""),
        (
            "assets/demo/cenet/finetune.json",
            "target/train-demo-ft",
            "finetune_",
        ),
    ] {
        let mut train = dpod(&["train", "--config", config, "--out", out]);
        run(train.args(extra))?;
        for f in ["log.csv", "curves.png"] {
            let (src, dst) = (
                Path::new(out).join(f),
                Path::new("assets/demo/cenet").join(format!("{prefix}{f}")),
            );
            std::fs::copy(&src, &dst)
                .map_err(|e| format!("copying {} to {}: {e}", src.display(), dst.display()))?;
        }
    }
    for f in ["model.safetensors", "validation.json"] {
        let (src, dst) = (
            Path::new("target/train-demo-ft").join(f),
            Path::new("assets/demo/cenet").join(f),
        );
        std::fs::copy(&src, &dst)
            .map_err(|e| format!("copying {} to {}: {e}", src.display(), dst.display()))?;
    }
    eprintln!("xtask: the demo CENet is in assets/demo/cenet/");
    // The demo detector (`dpod demo --detections builtin`).
    train_detector_into(
        dpod,
        "assets/demo/detector",
        "target/train-demo-detector",
        extra,
    )?;
    eprintln!("xtask: the demo detector is in assets/demo/detector/");
    Ok(())
}

/// Trains the detector of `dest/train.json` into `out` (`dpod train --task detect`, run by
/// `dpod`, with `extra` arguments), then each `dest/stageK.json` (K = 2, 3, …, while they
/// exist; each names the stage before's `detector.safetensors` as its `init_weights`) into
/// `out-sK`, and copies the last stage's weights (its interpolation back to its start where it
/// interpolates, else the mean of its tail's where it averages)
/// and validation metrics and every stage's log and curves (`stageK_` prefixes) into `dest`.
fn train_detector_into(
    dpod: fn(&[&str]) -> Command,
    dest: &str,
    out: &str,
    extra: &[String],
) -> Result<(), String> {
    let copy = |src: PathBuf, dst: PathBuf| {
        std::fs::copy(&src, &dst)
            .map(|_| ())
            .map_err(|e| format!("copying {} to {}: {e}", src.display(), dst.display()))
    };
    let mut stages = vec![("train.json".to_string(), out.to_string(), String::new())];
    for k in 2.. {
        let config = format!("stage{k}.json");
        if !Path::new(dest).join(&config).exists() {
            break;
        }
        stages.push((config, format!("{out}-s{k}"), format!("stage{k}_")));
    }
    for (config, out, prefix) in &stages {
        let config = format!("{dest}/{config}");
        let mut train = dpod(&[
            "train", "--task", "detect", "--config", &config, "--out", out,
        ]);
        run(train.args(extra))?;
        for f in ["log.csv", "curves.png"] {
            copy(
                Path::new(out).join(f),
                Path::new(dest).join(format!("{prefix}{f}")),
            )?;
        }
    }
    let last = Path::new(&stages.last().expect("stage 1 at least").1);
    // A last stage that interpolates from its start (`interpolate_start`) ships the
    // interpolation; one that averages its tail's weights (`average`) the mean.
    let (model, validation) = if last.join("detector_interpolated.safetensors").exists() {
        (
            "detector_interpolated.safetensors",
            "validation_interpolated.json",
        )
    } else if last.join("detector_average.safetensors").exists() {
        ("detector_average.safetensors", "validation_average.json")
    } else {
        ("detector.safetensors", "validation.json")
    };
    copy(
        last.join(model),
        Path::new(dest).join("detector.safetensors"),
    )?;
    copy(
        last.join(validation),
        Path::new(dest).join("validation.json"),
    )?;
    Ok(())
}

/// The LM-O objects with a shipped CENet (`assets/lmo/cenet/obj_NNNNNN`).
const LMO_OBJECTS: &[u32] = &[1, 5, 6, 8, 9, 10, 11, 12];

/// `cargo run --release --package dpod -- ARGS`.
fn dpod_release(args: &[&str]) -> Command {
    let mut c = cargo();
    c.args(["run", "--release", "--package", "dpod", "--"])
        .args(args);
    c
}

/// Retrains the LM-O CENets (see the module docs).
fn train_lmo(extra: &[String]) -> Result<(), String> {
    for id in LMO_OBJECTS {
        let dir = Path::new("assets/lmo/cenet").join(format!("obj_{id:06}"));
        // Stage 1 (train.json) from the pretrained encoder, stage 2 (finetune.json, whose
        // `init_weights` names stage 1's model) on the view sphere.
        // The last stage is the one shipped.
        let mut stages = vec![
            (
                "train.json".to_string(),
                PathBuf::from("target/train-lmo"),
                String::new(),
            ),
            (
                "finetune.json".to_string(),
                PathBuf::from("target/train-lmo-ft"),
                "finetune_".to_string(),
            ),
        ];
        // Further stages (`stage3.json`, `stage4.json`, …), each from the one before, while
        // their configs exist.
        for k in 3.. {
            let config = format!("stage{k}.json");
            if !dir.join(&config).exists() {
                break;
            }
            stages.push((
                config,
                PathBuf::from(format!("target/train-lmo-s{k}")),
                format!("stage{k}_"),
            ));
        }
        let last = stages.last().expect("two stages at least").1.clone();
        for (config, root, prefix) in &stages {
            let out = root.join(format!("obj_{id:06}"));
            let mut train = dpod_release(&["train", "--config"]);
            train.arg(dir.join(config)).arg("--out").arg(&out);
            run(train.args(extra))?;
            for f in ["log.csv", "curves.png"] {
                let (src, dst) = (out.join(f), dir.join(format!("{prefix}{f}")));
                std::fs::copy(&src, &dst)
                    .map_err(|e| format!("copying {} to {}: {e}", src.display(), dst.display()))?;
            }
        }
        let out = last.join(format!("obj_{id:06}"));
        // A last stage that interpolates from its start (`interpolate_start`) ships the
        // interpolation; one that averages its tail's weights (`average`) the mean.
        let (model, validation) = if out.join("model_interpolated.safetensors").exists() {
            (
                "model_interpolated.safetensors",
                "validation_interpolated.json",
            )
        } else if out.join("model_average.safetensors").exists() {
            ("model_average.safetensors", "validation_average.json")
        } else {
            ("model.safetensors", "validation.json")
        };
        // Shipped as bf16 (half the file; `dpod convert-weights`).
        let mut convert = dpod_release(&["convert-weights", "--storage", "bf16", "--input"]);
        convert
            .arg(out.join(model))
            .arg("--out")
            .arg(dir.join("model.safetensors"));
        run(&mut convert)?;
        let (src, dst) = (out.join(validation), dir.join("validation.json"));
        std::fs::copy(&src, &dst)
            .map_err(|e| format!("copying {} to {}: {e}", src.display(), dst.display()))?;
        eprintln!(
            "xtask: the CENet of LM-O object {id} is in {}",
            dir.display()
        );
    }
    // The LM-O detector (`dpod estimate --detections builtin`).
    train_detector_into(
        dpod_release,
        "assets/lmo/detector",
        "target/train-lmo-detector",
        extra,
    )?;
    eprintln!("xtask: the LM-O detector is in assets/lmo/detector/");
    Ok(())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("setup") => setup("test"),
        Some("test") => test(&args[1..]),
        Some("bench") => setup("bench")
            .and_then(|_| run(cargo().args(["bench", "--workspace"]).args(&args[1..]))),
        Some("demo") => setup("release").and_then(|_| {
            run(cargo()
                .args(["run", "--release", "--package", "dpod", "--", "demo"])
                .args(&args[1..]))
        }),
        // The fuzz harness needs no GPU; release build, so that a long run reaches millions.
        Some("fuzz") => run(cargo()
            .args([
                "run",
                "--release",
                "--quiet",
                "--package",
                "dpod-fuzz",
                "--",
            ])
            .args(&args[1..])),
        Some("train-demo") => setup("release").and_then(|_| train_demo(&args[1..])),
        Some("train-lmo") => setup("release").and_then(|_| train_lmo(&args[1..])),
        _ => Err(
            "usage: cargo xtask setup | test [cargo test args] | bench [cargo bench args] \
                  | demo [dpod demo args] | fuzz [dpod-fuzz args] | train-demo [dpod train args] \
                  | train-lmo [dpod train args]"
                .into(),
        ),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("xtask: {e}");
            ExitCode::FAILURE
        }
    }
}
