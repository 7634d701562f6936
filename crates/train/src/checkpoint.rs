//! Checkpoints: weights (with BatchNorm running statistics), Adam moments and the step, in one
//! safetensors file written atomically. The data stream is a function of (seed, sample index),
//! so the step is the whole random state.
use std::collections::HashMap;
use std::path::Path;

use dpod_cenet::{CenetConfig, CenetWeights, CONFIG_METADATA_KEY};
use safetensors::{tensor::TensorView, Dtype, SafeTensors};

use crate::{TrainError, WeightMean};

const STEP_KEY: &str = "dpod_train_step";
const TRAIN_CONFIG_KEY: &str = "dpod_train_config";
const M_PREFIX: &str = "adam.m/";
const V_PREFIX: &str = "adam.v/";
const AVERAGE_PREFIX: &str = "average/";
const AVERAGE_COUNT_KEY: &str = "dpod_average_count";

/// The state of a run after `step` steps.
pub struct Checkpoint {
    pub step: u64,
    /// JSON of the run's [`crate::TrainConfig`] (a resume must use the same config).
    pub train_config: String,
    pub weights: CenetWeights,
    /// Adam moments `(parameter name, m, v)` in the layers' GPU layout.
    pub adam: Vec<(String, Vec<f32>, Vec<f32>)>,
    /// The running mean of the weights so far, where the config averages them
    /// ([`crate::WeightAverage`]) and its first step has passed.
    pub average: Option<WeightMean>,
}

/// The step a checkpoint (of a CENet or a detector run) holds, read from its header alone.
pub fn checkpoint_step(path: &Path) -> Result<u64, TrainError> {
    use std::io::Read;
    let mut f = std::fs::File::open(path).map_err(|e| TrainError::io(path, e))?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len)
        .map_err(|e| TrainError::io(path, format!("not a safetensors file: {e}")))?;
    let len = u64::from_le_bytes(len);
    if len > 100_000_000 {
        return Err(TrainError::io(
            path,
            format!("not a safetensors file (header of {len} bytes)"),
        ));
    }
    let mut header = vec![0u8; len as usize];
    f.read_exact(&mut header)
        .map_err(|e| TrainError::io(path, format!("not a safetensors file: {e}")))?;
    let json: serde_json::Value = serde_json::from_slice(&header)
        .map_err(|e| TrainError::io(path, format!("safetensors header: {e}")))?;
    json.get("__metadata__")
        .and_then(|m| m.get(STEP_KEY))
        .and_then(|s| s.as_str())
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| TrainError::io(path, format!("no {STEP_KEY:?} in the metadata")))
}

/// Whether a run configured by `cfg_json` may resume from a checkpoint written under
/// `ckpt_json`: the same config, or one that differs only in `steps` (extending or shortening a
/// run; the caller checks that the new `steps` is not below the checkpoint's step).
pub(crate) fn same_config_but_steps(ckpt_json: &str, cfg_json: &str) -> bool {
    if ckpt_json == cfg_json {
        return true;
    }
    let parse = |s: &str| -> Option<serde_json::Value> {
        let mut v: serde_json::Value = serde_json::from_str(s).ok()?;
        v.as_object_mut()?.remove("steps")?;
        Some(v)
    };
    match (parse(ckpt_json), parse(cfg_json)) {
        (Some(a), Some(b)) => a == b,
        _ => false,
    }
}

/// Puts `data` into tensor `name` of `weights`, which must have that shape.
fn fill(
    weights: &mut CenetWeights,
    name: &str,
    shape: &[usize],
    data: Vec<f32>,
    path: &Path,
) -> Result<(), TrainError> {
    let slot = weights.tensors.get_mut(name).ok_or_else(|| {
        TrainError::io(path, format!("tensor {name:?} is not part of the network"))
    })?;
    if slot.0 != shape {
        return Err(TrainError::io(
            path,
            format!("tensor {name:?} has shape {shape:?}, expected {:?}", slot.0),
        ));
    }
    slot.1 = data;
    Ok(())
}

fn f32_bytes(d: &[f32]) -> Vec<u8> {
    d.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl Checkpoint {
    /// Writes the checkpoint to `path` atomically (temporary file + rename).
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (n, (s, d)) in &self.weights.tensors {
            owned.push((n.clone(), s.clone(), f32_bytes(d)));
        }
        for (n, m, v) in &self.adam {
            owned.push((format!("{M_PREFIX}{n}"), vec![m.len()], f32_bytes(m)));
            owned.push((format!("{V_PREFIX}{n}"), vec![v.len()], f32_bytes(v)));
        }
        if let Some(a) = &self.average {
            for (n, (s, d)) in &a.mean.tensors {
                owned.push((format!("{AVERAGE_PREFIX}{n}"), s.clone(), f32_bytes(d)));
            }
        }
        let mut views = Vec::new();
        for (n, s, b) in &owned {
            let v =
                TensorView::new(Dtype::F32, s.clone(), b).map_err(|e| TrainError::io(path, e))?;
            views.push((n.clone(), v));
        }
        let mut meta = HashMap::from([
            (
                CONFIG_METADATA_KEY.to_string(),
                self.weights.config.to_json(),
            ),
            (STEP_KEY.to_string(), self.step.to_string()),
            (TRAIN_CONFIG_KEY.to_string(), self.train_config.clone()),
        ]);
        if let Some(a) = &self.average {
            meta.insert(AVERAGE_COUNT_KEY.to_string(), a.count.to_string());
        }
        let bytes =
            safetensors::serialize(views, Some(meta)).map_err(|e| TrainError::io(path, e))?;
        dpod_mesh::write_atomic(path, &bytes).map_err(|e| TrainError::io(path, e))
    }

    /// Reads a checkpoint written by [`Checkpoint::save`].
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(|e| TrainError::io(path, e))?;
        let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| TrainError::io(path, e))?;
        let meta = meta.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| TrainError::io(path, format!("no {k:?} in the metadata")))
        };
        let config = CenetConfig::from_json(&get(CONFIG_METADATA_KEY)?)?;
        let step: u64 = get(STEP_KEY)?
            .parse()
            .map_err(|e| TrainError::io(path, format!("{STEP_KEY}: {e}")))?;
        let train_config = get(TRAIN_CONFIG_KEY)?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| TrainError::io(path, e))?;
        let mut weights = CenetWeights::init(&config, 0, dpod_cenet::InitMode::Kaiming)?;
        let average_count: Option<u64> = match meta.get(AVERAGE_COUNT_KEY) {
            Some(c) => match c.parse() {
                Ok(n) if n >= 1 => Some(n),
                _ => {
                    return Err(TrainError::io(
                        path,
                        format!("{AVERAGE_COUNT_KEY} {c:?} is not a count of at least 1"),
                    ))
                }
            },
            None => None,
        };
        let mut average = average_count.map(|count| WeightMean {
            count,
            mean: weights.clone(),
        });
        let mut average_seen = 0;
        let mut m: HashMap<String, Vec<f32>> = HashMap::new();
        let mut v: HashMap<String, Vec<f32>> = HashMap::new();
        let mut seen = 0;
        for (name, view) in st.tensors() {
            if view.dtype() != Dtype::F32 {
                return Err(TrainError::io(path, format!("tensor {name:?} is not F32")));
            }
            let data: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            if let Some(p) = name.strip_prefix(M_PREFIX) {
                m.insert(p.to_string(), data);
            } else if let Some(p) = name.strip_prefix(V_PREFIX) {
                v.insert(p.to_string(), data);
            } else if let Some(p) = name.strip_prefix(AVERAGE_PREFIX) {
                let a = average.as_mut().ok_or_else(|| {
                    TrainError::io(path, format!("tensor {name:?} without {AVERAGE_COUNT_KEY}"))
                })?;
                fill(&mut a.mean, p, view.shape(), data, path)?;
                average_seen += 1;
            } else {
                fill(&mut weights, &name, view.shape(), data, path)?;
                seen += 1;
            }
        }
        if seen != weights.tensors.len() {
            return Err(TrainError::io(
                path,
                format!(
                    "{seen} of the network's {} tensors present",
                    weights.tensors.len()
                ),
            ));
        }
        if average.is_some() && average_seen != weights.tensors.len() {
            return Err(TrainError::io(
                path,
                format!(
                    "{average_seen} of the network's {} averaged tensors present",
                    weights.tensors.len()
                ),
            ));
        }
        let mut adam = Vec::new();
        let mut names: Vec<&String> = m.keys().collect();
        names.sort();
        for n in names {
            let vv = v
                .remove(n)
                .ok_or_else(|| TrainError::io(path, format!("no second moment for {n:?}")))?;
            adam.push((n.clone(), m[n].clone(), vv));
        }
        Ok(Self {
            step,
            train_config,
            weights,
            adam,
            average,
        })
    }
}
