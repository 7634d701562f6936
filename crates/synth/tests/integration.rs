//! The integration tests of `dpod-synth`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-synth --test integration MODULE` runs one file's tests.
mod common;
mod crops;
mod scenes;
