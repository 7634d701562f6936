//! BOP results files (`scene_id,im_id,obj_id,score,R,t,time`; bop_toolkit `inout.load_bop_results`
//! / `save_bop_results`): `R` is 9 space-separated numbers, row-major, `t` 3 numbers in mm and
//! `time` the run time of the whole image in seconds (`-1` when unknown). Errors name the file
//! and the 1-based line.
use std::path::Path;

use anyhow::{bail, Context, Result};

/// One pose estimate of a BOP results file.
#[derive(Clone, Debug, PartialEq)]
pub struct Estimate {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    /// Confidence; higher is better.
    pub score: f64,
    /// Rotation model → camera, row-major.
    pub r: [f64; 9],
    /// Translation model → camera, mm.
    pub t: [f64; 3],
    /// Seconds for the image (`-1`: unknown).
    pub time: f64,
}

const HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";

fn parse_numbers<const N: usize>(field: &str, what: &str) -> Result<[f64; N]> {
    let vals: Vec<f64> = field
        .split_whitespace()
        .map(|s| {
            s.parse::<f64>()
                .with_context(|| format!("{what}: {s:?} is not a number"))
        })
        .collect::<Result<_>>()?;
    if vals.len() != N {
        bail!("{what}: expected {N} numbers, got {}", vals.len());
    }
    if let Some(v) = vals.iter().find(|v| !v.is_finite()) {
        bail!("{what}: non-finite value {v}");
    }
    let mut out = [0.0; N];
    out.copy_from_slice(&vals);
    Ok(out)
}

/// Parses the text of a results file (`path` only names it in errors). A header line is
/// optional, empty lines are skipped, and a `time` column may be missing (then `-1`).
/// Each `R` must be a rotation (`max |RᵀR − I| <` [`dpod_data::ROTATION_TOLERANCE`],
/// `det R > 0`), `t`, `score` and `time` finite; a file without rows is an error.
pub fn parse_results(text: &str, path: &Path) -> Result<Vec<Estimate>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        let lineno = i + 1;
        if line.is_empty() || (i == 0 && line.starts_with("scene_id")) {
            continue;
        }
        let est = parse_line(line).with_context(|| format!("{}:{lineno}", path.display()))?;
        out.push(est);
    }
    if out.is_empty() {
        bail!(
            "{}: no estimates (the results file has no rows; expected {HEADER})",
            path.display()
        );
    }
    Ok(out)
}

fn parse_line(line: &str) -> Result<Estimate> {
    let f: Vec<&str> = line.split(',').map(str::trim).collect();
    if f.len() != 7 && f.len() != 6 {
        bail!(
            "expected 7 comma-separated fields ({HEADER}), got {}",
            f.len()
        );
    }
    let int = |s: &str, what: &str| -> Result<u32> {
        s.parse::<u32>()
            .with_context(|| format!("{what}: {s:?} is not a non-negative integer"))
    };
    let score: f64 = f[3]
        .parse()
        .with_context(|| format!("score: {:?} is not a number", f[3]))?;
    if !score.is_finite() {
        bail!("score: non-finite value {score}");
    }
    let time = match f.get(6) {
        Some(s) => s
            .parse::<f64>()
            .with_context(|| format!("time: {s:?} is not a number"))?,
        None => -1.0,
    };
    if !time.is_finite() {
        bail!("time: non-finite value {time}");
    }
    let scene_id = int(f[0], "scene_id")?;
    let im_id = int(f[1], "im_id")?;
    let obj_id = int(f[2], "obj_id")?;
    let r = parse_numbers::<9>(f[4], "R")?;
    if !dpod_data::is_rotation(&r) {
        let (defect, det) = dpod_data::rotation_defect(&r);
        bail!(
            "R: not a rotation matrix (max |RᵀR − I| = {defect:.3e}, det = {det:.6}): {:?}",
            f[4]
        );
    }
    Ok(Estimate {
        scene_id,
        im_id,
        obj_id,
        score,
        r,
        t: parse_numbers::<3>(f[5], "t")?,
        time,
    })
}

/// Reads a results file.
pub fn load_results(path: &Path) -> Result<Vec<Estimate>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_results(&text, path)
}

/// The results file text (with header; numbers with full precision).
pub fn to_csv_string(ests: &[Estimate]) -> String {
    let mut s = String::from(HEADER);
    s.push('\n');
    for e in ests {
        let r: Vec<String> = e.r.iter().map(|v| format!("{v}")).collect();
        let t: Vec<String> = e.t.iter().map(|v| format!("{v}")).collect();
        s.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            e.scene_id,
            e.im_id,
            e.obj_id,
            e.score,
            r.join(" "),
            t.join(" "),
            e.time
        ));
    }
    s
}

/// Writes a results file atomically.
pub fn write_results(path: &Path, ests: &[Estimate]) -> Result<()> {
    dpod_data::write_atomic(path, to_csv_string(ests).as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors_name_file_and_line() {
        let e = Estimate {
            scene_id: 2,
            im_id: 3,
            obj_id: 5,
            score: 0.75,
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            t: [1.5, -2.0, 1000.125],
            time: -1.0,
        };
        let text = to_csv_string(&[e.clone(), e.clone()]);
        let p = Path::new("r.csv");
        assert_eq!(parse_results(&text, p).unwrap(), vec![e.clone(), e]);
        let bad =
            format!("{HEADER}\n2,3,5,0.5,1 0 0 0 1 0 0 0 1,1 2 3,-1\n2,3,5,0.5,1 0 0,1 2 3,-1\n");
        let err = format!("{:#}", parse_results(&bad, p).unwrap_err());
        assert!(
            err.contains("r.csv:3") && err.contains("R: expected 9"),
            "{err}"
        );
        let err = format!(
            "{:#}",
            parse_results("x,3,5,0.5,1 0 0 0 1 0 0 0 1,1 2 3,-1", p).unwrap_err()
        );
        assert!(err.contains("r.csv:1") && err.contains("scene_id"), "{err}");
    }
}
