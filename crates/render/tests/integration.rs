//! The integration tests of `dpod-render`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-render --test integration MODULE` runs one file's tests.
mod errors_and_stats;
mod gpu_vs_reference;
mod soft;
