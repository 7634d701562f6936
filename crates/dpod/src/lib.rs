//! dpod: DPODv2 6-DoF object pose estimation on wgpu. This crate is the facade over the stage
//! crates and holds the `dpod` command line's building blocks.
pub mod crop_quality;
pub mod demo;
pub mod detections;
pub mod estimate;
pub mod estimate_journal;
pub mod icp_refine;
pub mod models;
pub mod multiview;
pub mod outputs;
pub mod overlay;
pub mod pipeline;
pub mod progress;
pub mod render_image;
pub mod synth;

pub use dpod_cenet as cenet;
pub use dpod_data as data;
pub use dpod_detect as detect;
pub use dpod_eval as eval;
pub use dpod_geometry as geometry;
pub use dpod_gpu as gpu;
pub use dpod_mesh as mesh;
pub use dpod_render as render;
pub use dpod_synth as synth_crops;
