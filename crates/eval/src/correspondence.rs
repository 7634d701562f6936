//! The paper's correspondence error (DPODv2 ablation tables, "Corr. Err."): per instance, the
//! symmetry-aware median L2 distance (mm) between the predicted and the true model coordinates
//! of the object's pixels (`dpod_geometry::correspondence_error`, minimised over the model's
//! BOP symmetry set); per object and overall, the mean and the median of the per-instance values.
//!
//! Poses alone do not determine it, so the pipeline supplies the per-instance values: either
//! computed with [`instance_error`] or read from a CSV `scene_id,im_id,obj_id,corr_err_mm`
//! ([`load_instance_errors`]).
use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use dpod_geometry::DVec3;
use serde::Serialize;

use crate::models::EvalModel;

/// The correspondence error of one instance: predicted vs true model coordinates (mm) of the
/// same pixels, symmetric-aware with the model's symmetry set.
pub fn instance_error(pred: &[DVec3], gt: &[DVec3], model: &EvalModel) -> Result<f64> {
    Ok(dpod_geometry::correspondence_error(pred, gt, &model.syms)?)
}

/// One instance's value.
#[derive(Clone, Debug, PartialEq)]
pub struct InstanceCorrError {
    pub scene_id: u32,
    pub im_id: u32,
    pub obj_id: u32,
    /// mm.
    pub error: f64,
}

/// Parses `scene_id,im_id,obj_id,corr_err_mm` lines (header optional); errors name file and line.
pub fn parse_instance_errors(text: &str, path: &Path) -> Result<Vec<InstanceCorrError>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || (i == 0 && line.starts_with("scene_id")) {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let parse = || -> Result<InstanceCorrError> {
            if f.len() != 4 {
                bail!(
                    "expected 4 fields (scene_id,im_id,obj_id,corr_err_mm), got {}",
                    f.len()
                );
            }
            let error: f64 = f[3].parse().context("corr_err_mm")?;
            if !error.is_finite() || error < 0.0 {
                bail!("corr_err_mm: {error} is not a finite non-negative number");
            }
            Ok(InstanceCorrError {
                scene_id: f[0].parse().context("scene_id")?,
                im_id: f[1].parse().context("im_id")?,
                obj_id: f[2].parse().context("obj_id")?,
                error,
            })
        };
        out.push(parse().with_context(|| format!("{}:{}", path.display(), i + 1))?);
    }
    Ok(out)
}

/// Reads a per-instance correspondence-error CSV.
pub fn load_instance_errors(path: &Path) -> Result<Vec<InstanceCorrError>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_instance_errors(&text, path)
}

/// Mean and median of per-instance errors.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CorrStats {
    pub instances: usize,
    pub mean: f64,
    pub median: f64,
}

/// Per object and overall.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CorrSummary {
    pub overall: CorrStats,
    pub per_object: BTreeMap<u32, CorrStats>,
}

/// The median of `v` (sorted in place): the mean of the two middle values of an even count,
/// NaN when empty.
pub(crate) fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn stats(v: &mut [f64]) -> CorrStats {
    CorrStats {
        instances: v.len(),
        mean: v.iter().sum::<f64>() / v.len().max(1) as f64,
        median: median(v),
    }
}

/// Aggregates per-instance values.
pub fn summarize(errors: &[InstanceCorrError]) -> CorrSummary {
    let mut all: Vec<f64> = errors.iter().map(|e| e.error).collect();
    let mut by_obj: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for e in errors {
        by_obj.entry(e.obj_id).or_default().push(e.error);
    }
    CorrSummary {
        overall: stats(&mut all),
        per_object: by_obj
            .into_iter()
            .map(|(k, mut v)| (k, stats(&mut v)))
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_summarize() {
        let t = "scene_id,im_id,obj_id,corr_err_mm\n2,3,1,4.0\n2,3,5,1.0\n2,4,1,2.0\n";
        let v = parse_instance_errors(t, Path::new("c.csv")).unwrap();
        let s = summarize(&v);
        assert_eq!(s.overall.instances, 3);
        assert!((s.overall.mean - 7.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.overall.median, 2.0);
        assert_eq!(s.per_object[&1].median, 3.0);
        let err = format!(
            "{:#}",
            parse_instance_errors("2,3,1,x", Path::new("c.csv")).unwrap_err()
        );
        assert!(err.contains("c.csv:1"), "{err}");
    }
}
