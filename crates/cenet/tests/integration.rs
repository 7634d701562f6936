//! The integration tests of `dpod-cenet`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod-cenet --test integration MODULE` runs one file's tests.
mod decode_round_trip;
mod golden;
mod weights;
