//! The integration tests of `dpod-gpu`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-gpu --test integration MODULE` runs one file's tests.
mod runtime;
mod shaders_validate;
