//! Synthetic images from CAD models alone (paper, "Data Preparation"): random rotations,
//! backgrounds (photos or procedural colour fields), photometric augmentation, and CENet
//! training crops rendered directly at the network's input size with their mask and
//! symmetry-consistent NOCS targets, and multi-object scenes with box labels for the detector.
mod augment;
mod backgrounds;
mod crops;
mod rotation;
mod scenes;

pub use augment::{camera_resolution, photometric, Photometric};
pub use backgrounds::{list_images, photo_background, procedural_background, Backgrounds};
pub use crops::{
    CropFraming, CropSample, CropSampler, CropSamplerConfig, CropTable, Modality, SynthModel,
    CROP_MESH_COLOR_TOLERANCE, DEFAULT_CROP_MESH_TOLERANCE,
};
pub use rotation::{random_rotation, view_sphere_rotation, RotationPrior};
pub use scenes::{SceneSample, SceneSampler, SceneSamplerConfig, TableLayout};

/// Errors of synthetic data generation.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{path}: {message}")]
    Background {
        path: std::path::PathBuf,
        message: String,
    },
    #[error(transparent)]
    Render(#[from] dpod_render::RenderError),
    #[error("{0}")]
    Config(String),
}
