//! The integration tests of `dpod-eval`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-eval --test integration MODULE` runs one file's tests.
mod lmo_eval;
mod results_csv;
