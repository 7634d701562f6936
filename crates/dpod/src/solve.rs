//! `dpod solve`: poses from correspondences given as JSON (the third stage of the paper,
//! PnP + RANSAC for RGB, Kabsch + RANSAC for RGB-D / depth), via `dpod-geometry`.
//!
//! `FILE` is one JSON object (possibly spanning several lines) or JSON lines, one case per
//! line. PnP case: `{"K": [9 numbers, row-major], "points_2d": [[u, v], …],
//! "points_3d": [[x, y, z], …]}`; Kabsch case: `{"points_model": [[x, y, z], …],
//! "points_camera": [[x, y, z], …]}`; unknown keys are ignored. Output: one JSON line per
//! case, `{"R": [9, row-major], "t": [3], "inliers": n, "iterations": k, "time_ms": t}`
//! (solve time, parsing excluded) or `{"error": "…"}` when the solver fails. A file that
//! is not valid JSON or a case of the wrong shape stops the command with an error naming
//! the file and line.
use anyhow::{bail, Context};
use dpod_geometry::{
    kabsch_ransac, pnp_ransac, Camera, DVec2, DVec3, KabschRansacOptions, PnpRansacOptions, Pose,
};
use serde::Deserialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `dpod solve`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Examples:\n  dpod solve pnp --input cases.jsonl --threshold 4 --seed 1\n  dpod solve kabsch --input pairs.json --threshold 10\n\nA PnP case: {\"K\": [fx,0,cx, 0,fy,cy, 0,0,1], \"points_2d\": [[u,v],...], \"points_3d\": [[x,y,z],...]}\nA Kabsch case: {\"points_model\": [[x,y,z],...], \"points_camera\": [[x,y,z],...]}"
)]
pub struct SolveArgs {
    #[command(subcommand)]
    pub method: SolveMethod,
}

/// The solver to run.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum SolveMethod {
    /// 2D–3D correspondences: P3P + LO-RANSAC + Levenberg–Marquardt on the inliers.
    Pnp(PnpArgs),
    /// 3D–3D correspondences: Kabsch + LO-RANSAC.
    Kabsch(KabschArgs),
}

/// Options shared by both solvers.
#[derive(clap::Args, Debug, Clone)]
pub struct CommonArgs {
    /// Input file: one JSON object or JSON lines (one case per line).
    #[arg(long)]
    pub input: PathBuf,
    /// RANSAC confidence.
    #[arg(long, default_value_t = 0.999)]
    pub confidence: f64,
    /// Maximum number of RANSAC hypotheses.
    #[arg(long, default_value_t = 10_000)]
    pub max_iterations: usize,
    /// Fewer inliers than this is reported as an error.
    #[arg(long, default_value_t = 6)]
    pub min_inliers: usize,
    /// Seed of the RANSAC sampler.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// `dpod solve pnp`.
#[derive(clap::Args, Debug, Clone)]
pub struct PnpArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Inlier threshold on the reprojection error (pixels).
    #[arg(long, default_value_t = 4.0, allow_negative_numbers = true)]
    pub threshold: f64,
}

/// `dpod solve kabsch`.
#[derive(clap::Args, Debug, Clone)]
pub struct KabschArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Inlier threshold on the 3D distance (millimetres).
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    pub threshold: f64,
}

#[derive(Deserialize)]
struct PnpCase {
    #[serde(rename = "K")]
    k: [f64; 9],
    points_2d: Vec<[f64; 2]>,
    points_3d: Vec<[f64; 3]>,
}

#[derive(Deserialize)]
struct KabschCase {
    points_model: Vec<[f64; 3]>,
    points_camera: Vec<[f64; 3]>,
}

/// Runs `dpod solve`, writing one JSON line per case to stdout.
pub fn run(args: &SolveArgs) -> anyhow::Result<()> {
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    run_to(args, &mut out)?;
    out.flush()?;
    Ok(())
}

/// Splits the file into cases: `(line number, JSON text)`. A whole file that parses as
/// one JSON value is a single case; otherwise each non-empty line is one.
fn cases(path: &Path, text: &str) -> anyhow::Result<Vec<(usize, serde_json::Value)>> {
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(text) {
        let first = text.lines().position(|l| !l.trim().is_empty()).unwrap_or(0) + 1;
        return Ok(vec![(first, v)]);
    }
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line)
            .with_context(|| format!("{}:{}: invalid JSON", path.display(), i + 1))?;
        out.push((i + 1, v));
    }
    if out.is_empty() {
        bail!("{}: no cases in the file", path.display());
    }
    Ok(out)
}

fn parse_case<T: for<'de> Deserialize<'de>>(
    path: &Path,
    line: usize,
    v: serde_json::Value,
) -> anyhow::Result<T> {
    if !v.is_object() {
        bail!("{}:{}: a case must be a JSON object", path.display(), line);
    }
    serde_json::from_value(v).with_context(|| format!("{}:{}: bad case", path.display(), line))
}

/// One output line on success (fields in the documented order).
#[derive(serde::Serialize)]
struct Solved {
    #[serde(rename = "R")]
    r: [f64; 9],
    t: [f64; 3],
    inliers: usize,
    iterations: usize,
    time_ms: f64,
}

fn pose_json(pose: &Pose, inliers: usize, iterations: usize, ms: f64) -> String {
    let s = Solved {
        r: pose.r_row_major(),
        t: pose.t.to_array(),
        inliers,
        iterations,
        time_ms: ms,
    };
    serde_json::to_string(&s).unwrap_or_else(error_json)
}

fn error_json(e: impl std::fmt::Display) -> String {
    serde_json::json!({ "error": e.to_string() }).to_string()
}

/// Refuses option values the solvers cannot use, naming the option and the value.
fn check_options(c: &CommonArgs, threshold: f64) -> anyhow::Result<()> {
    if !(threshold > 0.0 && threshold.is_finite()) {
        bail!("--threshold must be a positive number, not {threshold}");
    }
    if !(c.confidence > 0.0 && c.confidence < 1.0) {
        bail!(
            "--confidence must be a probability in (0, 1), not {}",
            c.confidence
        );
    }
    if !(1..=10_000_000).contains(&c.max_iterations) {
        bail!(
            "--max-iterations must be between 1 and 10000000, not {}",
            c.max_iterations
        );
    }
    Ok(())
}

/// [`run`] with the output going to `out`.
pub fn run_to(args: &SolveArgs, out: &mut impl Write) -> anyhow::Result<()> {
    let common = match &args.method {
        SolveMethod::Pnp(a) => &a.common,
        SolveMethod::Kabsch(a) => &a.common,
    };
    let threshold = match &args.method {
        SolveMethod::Pnp(a) => a.threshold,
        SolveMethod::Kabsch(a) => a.threshold,
    };
    check_options(common, threshold)?;
    let path = &common.input;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    // Parse everything first: a malformed file produces no partial output.
    let cases = cases(path, &text)?;
    match &args.method {
        SolveMethod::Pnp(a) => {
            let parsed: Vec<PnpCase> = cases
                .into_iter()
                .map(|(line, v)| parse_case(path, line, v))
                .collect::<anyhow::Result<_>>()?;
            let opts = PnpRansacOptions {
                threshold: a.threshold,
                confidence: common.confidence,
                max_iterations: common.max_iterations,
                min_inliers: common.min_inliers,
                seed: common.seed,
                ..Default::default()
            };
            for c in parsed {
                let t0 = Instant::now();
                let p2: Vec<DVec2> = c.points_2d.iter().map(|p| DVec2::from_array(*p)).collect();
                let p3: Vec<DVec3> = c.points_3d.iter().map(|p| DVec3::from_array(*p)).collect();
                let res = Camera::from_k_row_major(&c.k)
                    .and_then(|cam| pnp_ransac(&cam, &p2, &p3, &opts));
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let v = match res {
                    Ok(r) => pose_json(&r.model, r.num_inliers, r.iterations, ms),
                    Err(e) => error_json(e),
                };
                writeln!(out, "{v}")?;
            }
        }
        SolveMethod::Kabsch(a) => {
            let parsed: Vec<KabschCase> = cases
                .into_iter()
                .map(|(line, v)| parse_case(path, line, v))
                .collect::<anyhow::Result<_>>()?;
            let opts = KabschRansacOptions {
                threshold: a.threshold,
                confidence: common.confidence,
                max_iterations: common.max_iterations,
                min_inliers: common.min_inliers,
                seed: common.seed,
            };
            for c in parsed {
                let t0 = Instant::now();
                let pm: Vec<DVec3> = c
                    .points_model
                    .iter()
                    .map(|p| DVec3::from_array(*p))
                    .collect();
                let pc: Vec<DVec3> = c
                    .points_camera
                    .iter()
                    .map(|p| DVec3::from_array(*p))
                    .collect();
                let res = kabsch_ransac(&pm, &pc, &opts);
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let v = match res {
                    Ok(r) => pose_json(&r.model, r.num_inliers, r.iterations, ms),
                    Err(e) => error_json(e),
                };
                writeln!(out, "{v}")?;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use dpod_geometry::DMat3;

    #[derive(Parser)]
    struct Cli {
        #[command(subcommand)]
        cmd: Cmd,
    }
    #[derive(clap::Subcommand)]
    enum Cmd {
        Solve(SolveArgs),
    }

    fn tmp(name: &str, content: &str) -> PathBuf {
        let p = std::env::temp_dir().join(format!("dpod-solve-test-{}-{name}", std::process::id()));
        std::fs::write(&p, content).unwrap();
        p
    }

    fn args(v: &[&str]) -> SolveArgs {
        let mut all = vec!["dpod", "solve"];
        all.extend_from_slice(v);
        match Cli::try_parse_from(all).unwrap().cmd {
            Cmd::Solve(a) => a,
        }
    }

    fn run_lines(a: &SolveArgs) -> anyhow::Result<Vec<serde_json::Value>> {
        let mut buf = Vec::new();
        run_to(a, &mut buf)?;
        Ok(String::from_utf8(buf)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect())
    }

    fn gt() -> Pose {
        Pose::new(
            DMat3::from_euler(glam::EulerRot::XYZ, 0.4, -0.3, 1.2),
            DVec3::new(15.0, -10.0, 650.0),
        )
    }

    fn model_points(n: usize) -> Vec<DVec3> {
        (0..n)
            .map(|i| {
                let f = i as f64 + 0.5;
                DVec3::new(
                    (f * 1.37).sin() * 50.0,
                    (f * 0.77).cos() * 40.0,
                    (f * 2.31).sin() * 30.0,
                )
            })
            .collect()
    }

    fn pnp_case_json(n: usize, extra: &str) -> String {
        let cam = Camera::lmo();
        let pw = model_points(n);
        let p2: Vec<[f64; 2]> = pw
            .iter()
            .map(|p| cam.project(gt().transform_point(*p)).to_array())
            .collect();
        let p3: Vec<[f64; 3]> = pw.iter().map(|p| p.to_array()).collect();
        let k = [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0];
        format!(
            "{{\"K\": {}, \"points_2d\": {}, \"points_3d\": {}{extra}}}",
            serde_json::to_string(&k).unwrap(),
            serde_json::to_string(&p2).unwrap(),
            serde_json::to_string(&p3).unwrap()
        )
    }

    fn check_pose(v: &serde_json::Value) {
        let r: Vec<f64> = v["R"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let t: Vec<f64> = v["t"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let p = Pose::from_row_major(&r.try_into().unwrap(), &t.try_into().unwrap());
        let g = gt();
        assert!(dpod_geometry::rotation_error_deg(&p.r, &g.r) < 1e-3, "{v}");
        assert!((p.t - g.t).length() < 1e-2, "{v}");
        assert!(v["time_ms"].as_f64().unwrap() >= 0.0);
        assert!(v["iterations"].as_u64().unwrap() >= 1);
    }

    #[test]
    fn pnp_json_lines_with_unknown_keys_and_a_failing_case() {
        let text = format!(
            "{}\n\n{}\n{}\n",
            pnp_case_json(50, ", \"comment\": \"ignored\""),
            pnp_case_json(3, ""),
            pnp_case_json(100, "")
        );
        let f = tmp("pnp.jsonl", &text);
        let out = run_lines(&args(&[
            "pnp",
            "--input",
            f.to_str().unwrap(),
            "--threshold",
            "2",
            "--seed",
            "7",
        ]))
        .unwrap();
        assert_eq!(out.len(), 3);
        check_pose(&out[0]);
        assert_eq!(out[0]["inliers"].as_u64(), Some(50));
        assert!(
            out[1]["error"]
                .as_str()
                .unwrap()
                .contains("not enough points"),
            "{}",
            out[1]
        );
        check_pose(&out[2]);
        std::fs::remove_file(f).ok();
    }

    #[test]
    fn pnp_single_pretty_object() {
        let v: serde_json::Value = serde_json::from_str(&pnp_case_json(30, "")).unwrap();
        let f = tmp("pnp.json", &serde_json::to_string_pretty(&v).unwrap());
        let out = run_lines(&args(&["pnp", "--input", f.to_str().unwrap()])).unwrap();
        assert_eq!(out.len(), 1);
        check_pose(&out[0]);
        std::fs::remove_file(f).ok();
    }

    #[test]
    fn kabsch_cases() {
        let pm = model_points(40);
        let mut pc: Vec<[f64; 3]> = pm
            .iter()
            .map(|p| gt().transform_point(*p).to_array())
            .collect();
        // Ten gross outliers.
        for p in pc.iter_mut().take(10) {
            p[0] += 300.0;
        }
        let pm: Vec<[f64; 3]> = pm.iter().map(|p| p.to_array()).collect();
        let good = serde_json::json!({"points_model": pm, "points_camera": pc});
        let mismatched = serde_json::json!({"points_model": pm, "points_camera": &pc[..5]});
        let f = tmp("kabsch.jsonl", &format!("{good}\n{mismatched}\n"));
        let out = run_lines(&args(&[
            "kabsch",
            "--input",
            f.to_str().unwrap(),
            "--threshold",
            "1",
        ]))
        .unwrap();
        assert_eq!(out.len(), 2);
        check_pose(&out[0]);
        assert_eq!(out[0]["inliers"].as_u64(), Some(30));
        assert!(out[1]["error"]
            .as_str()
            .unwrap()
            .contains("length mismatch"));
        std::fs::remove_file(f).ok();
    }

    #[test]
    fn parse_errors_name_file_and_line() {
        let f = tmp(
            "bad.jsonl",
            &format!("{}\n{{\"K\": [1, 2\n", pnp_case_json(10, "")),
        );
        let e = run_lines(&args(&["pnp", "--input", f.to_str().unwrap()])).unwrap_err();
        let msg = format!("{e:#}");
        assert!(msg.contains(&format!("{}:2", f.display())), "{msg}");
        std::fs::remove_file(&f).ok();
        // Wrong shape: K with 8 numbers on line 1.
        let f = tmp(
            "shape.jsonl",
            "{\"K\": [1,2,3,4,5,6,7,8], \"points_2d\": [], \"points_3d\": []}\n",
        );
        let msg = format!(
            "{:#}",
            run_lines(&args(&["pnp", "--input", f.to_str().unwrap()])).unwrap_err()
        );
        assert!(msg.contains(&format!("{}:1", f.display())), "{msg}");
        std::fs::remove_file(&f).ok();
        let missing = std::env::temp_dir().join("dpod-solve-test-does-not-exist.json");
        assert!(run_lines(&args(&["pnp", "--input", missing.to_str().unwrap()])).is_err());
    }
}
