//! Training CENet from CAD models alone (paper, "Data Preparation" and "Implementation
//! Details"): synthetic crops rendered on the GPU by `dpod-synth` stream into
//! [`dpod_cenet::TrainableCenet`] steps (loss of eq. 4, Adam, step schedule); a fixed
//! synthetic validation set is scored every N steps (mask IoU, median correspondence error in
//! mm, ADD(-S) recall with PnP-RANSAC); checkpoints hold weights, Adam moments and the step and
//! are written atomically, so a killed run resumes to bit-identical weights.
//!
//! **One CENet per object.** The paper's networks are per object; a shared network with
//! per-object heads would run all crops of an image in one batch. Measured with the shipped
//! LM-O network (`cargo bench -p dpod-cenet --bench cenet_forward -- 5 MobilenetV2/64`, 2-core
//! development machine, lavapipe): 183 ms per crop at batch 1, 41 ms per crop at batch 8, so on
//! LM-O's images (7.7 objects each, one crop per object and network) a shared network would
//! cut CENet time about fourfold (1.75 s per image with per-object networks). Training is what
//! decided: on the 2-core CPU its time is per sample either way, per-object runs can be
//! scheduled independently (and in parallel on a GPU), a run's failure or retraining touches
//! one object, and adding an object never disturbs the others' weights.
//!
//! Output folder of a run: `config.json` (the resolved config), `checkpoint.safetensors`,
//! `log.csv` (one row per step; validation columns filled where validated), `curves.png`,
//! `validation.json` (the latest metrics) and `model.safetensors` (the final weights, which
//! `dpod_cenet::CenetWeights::load` reads); with `average` in the config also
//! `model_average.safetensors` (the mean of the tail's weights) and its `validation_average.json`.
mod average;
mod checkpoint;
mod config;
mod data;
mod detect;
mod log;
mod trainer;
mod validate;

pub use average::{interpolate, AveragedWeights, Tensors, WeightMean};
pub use checkpoint::{checkpoint_step, Checkpoint};
pub use config::{
    CameraConfig, CropTableConfig, FramingConfig, RotationConfig, SamplerConfig, TrainConfig,
    WeightAverage,
};
pub use data::{load_synth_models, sampler_config, CropBatch};
pub use detect::{
    scene_sampler, train_detector, validate_detector, ClutterConfig, DetectNetwork, DetectSummary,
    DetectTrainConfig, DetectorCheckpoint, SceneConfig, TableConfig,
};
pub use log::{LogRow, TrainLog};
pub use trainer::{
    initial_weights, run_models, run_network, run_sampler, train, TrainOptions, TrainSummary,
};
pub use validate::{validate, ValidationMetrics};

use std::path::Path;

/// Errors of a training run; each names the file or setting at fault.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("config: {0}")]
    Config(String),
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error(transparent)]
    Net(#[from] dpod_cenet::NetError),
    #[error(transparent)]
    Synth(#[from] dpod_synth::SynthError),
    #[error(transparent)]
    Gpu(#[from] dpod_gpu::GpuError),
}

impl TrainError {
    pub(crate) fn io(path: &Path, e: impl std::fmt::Display) -> Self {
        TrainError::File {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }
}
