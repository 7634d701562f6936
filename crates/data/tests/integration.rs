//! The integration tests of `dpod-data`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-data --test integration MODULE` runs one file's tests.
mod common;
mod images;
mod json_files;
mod real_data;
