//! What the GPU tests of every crate share: the context (a test fails without an adapter —
//! lavapipe in CI — rather than skipping) and the seed of its fresh random inputs.
use std::sync::Arc;

use crate::GpuContext;

/// The shared context, or a panic saying that the GPU tests need an adapter.
pub fn test_context() -> Arc<GpuContext> {
    GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required for this test")
}

/// A fresh seed per run (`DPOD_TEST_SEED` when set), printed so that a failure can be
/// reproduced.
pub fn test_seed() -> u64 {
    let seed = std::env::var("DPOD_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos() as u64);
            // splitmix64 of the clock and the thread, so parallel tests differ.
            let id = format!("{:?}", std::thread::current().id());
            let mut z = t ^ id
                .bytes()
                .fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        });
    eprintln!("DPOD_TEST_SEED={seed}");
    seed
}
