//! Rendering for dpod: the hard NOCS rasterizer (WGSL compute shaders, no render pipeline) and
//! its plain CPU reference.
//!
//! The rasterizer draws batches of views (each with its own camera, size and instances) in one
//! submission and produces per pixel: depth (camera z, mm), instance and triangle index, the
//! NOCS coordinate of the surface point (paper eq. 2: the model's bounding box mapped to
//! [0, 1]³), the camera-facing surface normal and a Lambert-shaded colour; and per pixel a
//! bitmask of the instances whose silhouette covers it, unoccluded.
//!
//! [`soft`] is a differentiable soft rasterizer (silhouette and NOCS of one mesh in several
//! views, with gradients), [`soft_reference`] its f64 CPU reference.
//!
//! Conventions: OpenCV camera (x right, y down, z forward), millimetres, poses map model to
//! camera coordinates (`x_cam = R x_model + t`, as in BOP). The centre of pixel (px, py) is at
//! image coordinates (px, py), where `u = fx x / z + cx`. A pixel is covered by a triangle whose
//! closed projection contains its centre.
mod error;
mod gpu_types;
mod output;
mod raster;
pub mod reference;
mod scene;
pub mod soft;
pub mod soft_reference;
mod store;

pub use error::RenderError;
pub use output::{InstanceStats, RenderedView, NO_HIT};
pub use raster::{gt_info, RenderTargets, Renderer};
pub use scene::{Intrinsics, Light, NocsFrame, RenderInstance, RenderOptions, View};
pub use soft::{SoftFrame, SoftMesh, SoftOutput, SoftParams, SoftRasterizer, SoftView};
pub use store::{mesh_nocs_frame, MeshStore};

/// Most instances one view may hold (the per-pixel coverage bitmask has 4 words).
pub const MAX_INSTANCES_PER_VIEW: usize = 128;
/// Side of the square screen tiles triangles are binned into.
pub const TILE: u32 = 8;
