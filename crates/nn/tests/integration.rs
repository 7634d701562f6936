//! The integration tests of `dpod-nn`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-nn --test integration MODULE` runs one file's tests.
mod grad_conv;
mod grad_elementwise;
mod grad_loss;
mod grad_norm;
mod kernels;
mod safetensors_io;
