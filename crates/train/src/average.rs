//! The running mean of a run's weights along its tail ([`crate::WeightAverage`]).
use std::collections::BTreeMap;

use dpod_cenet::CenetWeights;

use crate::TrainError;

/// The mean of `count` weights of one network, every tensor (batch-norm statistics included).
#[derive(Clone, Debug)]
pub struct WeightMean {
    pub count: u64,
    pub mean: CenetWeights,
}

impl WeightMean {
    /// The mean of one set of weights: the weights.
    pub fn new(first: CenetWeights) -> Self {
        Self {
            count: 1,
            mean: first,
        }
    }

    /// Adds `w` to the mean: `mean += (w - mean) / count`, in f64 and rounded once to f32, so
    /// the result depends only on the weights added and their order (a resumed run's mean is an
    /// unbroken run's, bit for bit).
    pub fn add(&mut self, w: &CenetWeights) -> Result<(), TrainError> {
        if w.config != self.mean.config {
            return Err(TrainError::Config(
                "weight averaging: the weights added are of another network".into(),
            ));
        }
        self.count += 1;
        add_to_mean(&mut self.mean.tensors, &w.tensors, self.count)
    }
}

/// Named tensors: name → (shape, row-major data), as CENet and detector weights hold them.
pub(crate) type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Makes `mean`, the mean of `count - 1` sets of tensors, the mean of `count` with `w`:
/// `mean += (w - mean) / count`, in f64 and rounded once to f32, so the result depends only
/// on the tensors added and their order (a resumed run's mean is an unbroken run's, bit for
/// bit).
pub(crate) fn add_to_mean(mean: &mut Tensors, w: &Tensors, count: u64) -> Result<(), TrainError> {
    if w.len() != mean.len() {
        return Err(TrainError::Config(format!(
            "weight averaging: {} tensors added to a mean of {}",
            w.len(),
            mean.len()
        )));
    }
    let n = count as f64;
    for (name, (shape, m)) in mean.iter_mut() {
        let (s, d) = w.get(name).ok_or_else(|| {
            TrainError::Config(format!("weight averaging: no tensor {name:?} to add"))
        })?;
        if s != shape {
            return Err(TrainError::Config(format!(
                "weight averaging: tensor {name:?} has shape {s:?}, the mean {shape:?}"
            )));
        }
        for (m, &x) in m.iter_mut().zip(d) {
            let m64 = *m as f64;
            *m = (m64 + (x as f64 - m64) / n) as f32;
        }
    }
    Ok(())
}
