//! The integration tests of `dpod-tests`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-tests --test integration MODULE` runs one file's tests.
mod crop_mesh_tolerance;
mod detector_lmo;
mod icp_lmo_real_depth;
mod icp_ycbv_real;
mod kabsch_ycbv;
mod pipeline_cenet_demo;
mod pipeline_lmo_real;
mod pipeline_rendered_nocs;
mod refine_demo_sequence;
mod refine_lmo_real;
mod refine_multiview;
mod render_real_data;
mod symmetry_render;
mod synth_dataset;
mod train_cenet;
mod train_detector;
