//! The integration tests of `dpod-detect`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-detect --test integration MODULE` runs one file's tests.
mod anchors;
mod network;
mod nms;
mod targets_decode;
