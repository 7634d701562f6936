//! Shared helpers for dpod's cross-crate and end-to-end tests (`tests/tests/*.rs`).
use std::path::PathBuf;
use std::sync::Arc;

/// The shared data folder: `DPOD_DATA`, else `../shared/data` beside the repository. `None`
/// (with a loud note) when it is missing, unless `DPOD_REQUIRE_DATA=1`, which makes a missing
/// folder a test failure (CI sets it).
pub fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("DPOD_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"))
        });
    if dir.join("DATA.md").exists() {
        return Some(dir);
    }
    if std::env::var("DPOD_REQUIRE_DATA").as_deref() == Ok("1") {
        panic!(
            "DPOD_REQUIRE_DATA=1 but the data folder {} is missing",
            dir.display()
        );
    }
    eprintln!(
        "SKIPPED (no data): {} not found; set DPOD_DATA",
        dir.display()
    );
    None
}

/// The GPU context; the tests need one (lavapipe in CI) and fail without it.
pub fn gpu() -> Arc<dpod_gpu::GpuContext> {
    dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required")
}

/// Loads the models of a BOP dataset's `models/` folder for the given ids.
pub fn load_models(root: &std::path::Path, ids: &[u32]) -> Vec<dpod_mesh::Mesh> {
    ids.iter()
        .map(|id| {
            let path = root.join("models").join(format!("obj_{id:06}.ply"));
            dpod_mesh::load_ply(&path).unwrap_or_else(|e| panic!("{e}"))
        })
        .collect()
}
pub mod multiview_scene;
