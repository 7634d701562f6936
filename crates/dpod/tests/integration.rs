//! The integration tests of `dpod`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod --test integration MODULE` runs one file's tests.
mod cli_bad_input;
mod cli_estimate_truth;
mod cli_synth_train;
mod pipeline_crop_sizes;
