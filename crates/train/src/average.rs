//! The running mean of a run's weights along its tail ([`crate::WeightAverage`]).
use std::collections::BTreeMap;
use std::path::Path;

use dpod_cenet::CenetWeights;
use dpod_detect::DetectorWeights;

use crate::TrainError;

/// Weights whose every tensor can be averaged: CENet's and the detector's.
pub trait AveragedWeights: Clone {
    /// name → (shape, row-major data).
    fn tensors(&self) -> &Tensors;
    fn tensors_mut(&mut self) -> &mut Tensors;
    /// Whether `other` is the same network (config), so that the two can be averaged.
    fn same_network(&self, other: &Self) -> bool;
}

impl AveragedWeights for CenetWeights {
    fn tensors(&self) -> &Tensors {
        &self.tensors
    }
    fn tensors_mut(&mut self) -> &mut Tensors {
        &mut self.tensors
    }
    fn same_network(&self, other: &Self) -> bool {
        self.config == other.config
    }
}

impl AveragedWeights for DetectorWeights {
    fn tensors(&self) -> &Tensors {
        &self.tensors
    }
    fn tensors_mut(&mut self) -> &mut Tensors {
        &mut self.tensors
    }
    fn same_network(&self, other: &Self) -> bool {
        self.config == other.config
    }
}

/// The mean of `count` weights of one network, every tensor (batch-norm statistics included).
#[derive(Clone, Debug, PartialEq)]
pub struct WeightMean<W = CenetWeights> {
    pub count: u64,
    pub mean: W,
}

impl<W: AveragedWeights> WeightMean<W> {
    /// The mean of one set of weights: the weights.
    pub fn new(first: W) -> Self {
        Self {
            count: 1,
            mean: first,
        }
    }

    /// Adds `w` to the mean: `mean += (w - mean) / count`, in f64 and rounded once to f32, so
    /// the result depends only on the weights added and their order (a resumed run's mean is an
    /// unbroken run's, bit for bit).
    pub fn add(&mut self, w: &W) -> Result<(), TrainError> {
        if !w.same_network(&self.mean) {
            return Err(TrainError::Config(
                "weight averaging: the weights added are of another network".into(),
            ));
        }
        self.count += 1;
        add_to_mean(self.mean.tensors_mut(), w.tensors(), self.count)
    }
}

/// Named tensors: name → (shape, row-major data), as CENet and detector weights hold them.
pub type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Makes `mean`, the mean of `count - 1` sets of tensors, the mean of `count` with `w`:
/// `mean += (w - mean) / count`, in f64 and rounded once to f32, so the result depends only
/// on the tensors added and their order (a resumed run's mean is an unbroken run's, bit for
/// bit).
fn add_to_mean(mean: &mut Tensors, w: &Tensors, count: u64) -> Result<(), TrainError> {
    let n = count as f64;
    combine(mean, w, "weight averaging", |m, x| m + (x - m) / n)
}

/// WiSE-FT's interpolation ([`crate::TrainConfig::interpolate_start`]): every tensor
/// `(1 − alpha) · start + alpha · end`, in f64 and rounded once to f32, of two weights of one
/// network.
pub fn interpolate<W: AveragedWeights>(start: &W, end: &W, alpha: f64) -> Result<W, TrainError> {
    const WHAT: &str = "interpolate_start";
    if !start.same_network(end) {
        return Err(TrainError::Config(format!(
            "{WHAT}: init_weights and the run's weights are different networks"
        )));
    }
    let mut out = end.clone();
    combine(out.tensors_mut(), start.tensors(), WHAT, |e, s| {
        (1.0 - alpha) * s + alpha * e
    })?;
    Ok(out)
}

/// `into[i] = f(into[i], other[i])` for every element of every tensor, in f64 and rounded once
/// to f32; the two must hold the same tensors with the same shapes (the error starts with
/// `what`).
fn combine(
    into: &mut Tensors,
    other: &Tensors,
    what: &str,
    f: impl Fn(f64, f64) -> f64,
) -> Result<(), TrainError> {
    if other.len() != into.len() {
        return Err(TrainError::Config(format!(
            "{what}: {} tensors against {}",
            other.len(),
            into.len()
        )));
    }
    for (name, (shape, m)) in into.iter_mut() {
        let (s, d) = other
            .get(name)
            .ok_or_else(|| TrainError::Config(format!("{what}: no tensor {name:?}")))?;
        if s != shape {
            return Err(TrainError::Config(format!(
                "{what}: tensor {name:?} has shape {s:?} against {shape:?}"
            )));
        }
        for (m, &x) in m.iter_mut().zip(d) {
            *m = f(*m as f64, x as f64) as f32;
        }
    }
    Ok(())
}

/// A fresh run's output folder holds no average (or interpolation) of an earlier run's:
/// removes `files` (the derived weights and their validation) where they are.
pub(crate) fn remove_stale(out: &Path, files: &[&str]) -> Result<(), TrainError> {
    for f in files {
        let p = out.join(f);
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| TrainError::io(&p, e))?;
        }
    }
    Ok(())
}

/// Writes `{"step", ["averaged",] "metrics"}` atomically to `path` (a run's
/// `validation.json`, or with `averaged` its `validation_average.json`).
pub(crate) fn write_validation(
    path: &Path,
    step: u64,
    averaged: Option<u64>,
    metrics: &impl serde::Serialize,
) -> Result<(), TrainError> {
    let mut v = serde_json::json!({"step": step, "metrics": metrics});
    if let Some(n) = averaged {
        v["averaged"] = n.into();
    }
    let json = serde_json::to_string_pretty(&v).expect("metrics serialise");
    dpod_mesh::write_atomic(path, json.as_bytes()).map_err(|e| TrainError::io(path, e))
}
