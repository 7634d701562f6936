//! The integration tests of `dpod`, one module per file, linked into one test binary
//! (one link instead of one per file; the GPU tests share one device and its compiled
//! pipelines).
//! `cargo test -p dpod --test integration MODULE` runs one file's tests.
mod cli_bad_input;
mod cli_estimate_truth;
mod cli_eval_compare;
mod cli_synth_train;
mod pipeline_crop_sizes;

use std::path::PathBuf;

/// `DPOD_DATA` (default `../shared/data`) when it holds the data (its `DATA.md`); without it,
/// `None` with a SKIPPED line, or a failure under `DPOD_REQUIRE_DATA=1`.
pub fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("DPOD_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data"))
        });
    if dir.join("DATA.md").exists() {
        return Some(dir);
    }
    assert_ne!(
        std::env::var("DPOD_REQUIRE_DATA").as_deref(),
        Ok("1"),
        "DPOD_REQUIRE_DATA=1 but the data folder {} is missing",
        dir.display()
    );
    eprintln!(
        "SKIPPED (no data): {} not found; set DPOD_DATA",
        dir.display()
    );
    None
}
