//! The integration tests of `dpod-geometry`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-geometry --test integration MODULE` runs one file's tests.
mod bad_input;
mod common;
mod icp_lmo;
mod kabsch_trials;
mod metrics_lmo;
mod planar_target;
mod pnp_trials;
