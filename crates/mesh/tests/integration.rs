//! The integration tests of `dpod-mesh`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-mesh --test integration MODULE` runs one file's tests.
mod common;
mod gltf;
mod mesh;
mod models_info;
mod obj;
mod ply;
mod real_data;
