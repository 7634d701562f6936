//! Pose refinement, the paper's fourth stage: the multi-view refiner on the soft rasterizer
//! ([`MultiViewRefiner`], eq. 5–7), the depth variants' ICP behind the same view type
//! ([`refine_icp`]), and view-sampling helpers for choosing refinement sets from a sequence
//! (supplementary: closest, random, furthest).
mod multiview;
pub mod robust;
mod sampling;

pub use multiview::{
    MultiViewRefiner, RefineConfig, RefineResult, RefineView, DEFAULT_MESH_TOLERANCE,
};
pub use sampling::{sample_views, ViewSampling};

use dpod_geometry::{icp, IcpOptions, IcpTarget, Pose};
use glam::DVec3;

/// Errors of refinement.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    #[error("refine: {0}")]
    Input(String),
    #[error(transparent)]
    Render(#[from] dpod_render::RenderError),
    #[error(transparent)]
    Geometry(#[from] dpod_geometry::GeomError),
}

/// Point-to-plane ICP of the model's points against one view's depth points (camera frame),
/// from `initial` (the depth variants' refinement; `dpod-geometry`'s ICP).
pub fn refine_icp(
    model_points: &[DVec3],
    target: &IcpTarget,
    initial: &Pose,
    opts: &IcpOptions,
) -> Result<Pose, RefineError> {
    Ok(icp(model_points, target, initial, opts)?.pose)
}
