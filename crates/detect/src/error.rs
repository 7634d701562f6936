use dpod_gpu::GpuError;
use dpod_nn::NnError;
use thiserror::Error;

/// Errors of the detector; each names the setting, tensor or file at fault.
#[derive(Debug, Error)]
pub enum DetectError {
    #[error(transparent)]
    Gpu(#[from] GpuError),
    #[error(transparent)]
    Nn(#[from] NnError),
    #[error("detector config: {0}")]
    Config(String),
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error("detector input: {0}")]
    Input(String),
}

impl DetectError {
    pub(crate) fn file(path: &std::path::Path, e: impl std::fmt::Display) -> Self {
        DetectError::File {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }
}
