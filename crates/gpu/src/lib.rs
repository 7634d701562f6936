//! The GPU runtime of dpod: one wgpu context for the program, typed buffers with a shape, a
//! compute-pipeline cache over the WGSL embedded from `shaders/`, and one place that records,
//! submits and synchronises dispatches.
//!
//! Conventions every kernel follows:
//! - Bind group 0 only; binding `i` is the `i`-th resource passed to [`Batch::dispatch`].
//! - One-dimensional work larger than the per-dimension workgroup limit is laid out by
//!   [`grid_1d`] over x and y; a kernel recovers its linear index as
//!   `gid.x + gid.y * num_workgroups.x * WORKGROUP_SIZE` and returns when it is past the end.
mod batch;
mod buffer;
mod context;
mod error;
pub mod shaders;
pub mod testing;

pub use batch::Batch;
pub use buffer::{BufferPool, GpuBuffer, UniformBuffer};
pub use context::{AdapterSummary, GpuContext};
pub use error::GpuError;
pub use wgpu;

/// Workgroup counts covering `n` invocations of `workgroup_size` threads, split over x and y so
/// that neither exceeds `max_per_dim` (the device's `max_compute_workgroups_per_dimension`).
pub fn grid_1d(n: u64, workgroup_size: u32, max_per_dim: u32) -> [u32; 3] {
    let groups = n.div_ceil(workgroup_size as u64).max(1);
    if groups <= max_per_dim as u64 {
        return [groups as u32, 1, 1];
    }
    let y = groups.div_ceil(max_per_dim as u64);
    let x = groups.div_ceil(y);
    [x as u32, y as u32, 1]
}

#[cfg(test)]
mod tests {
    use super::grid_1d;

    #[test]
    fn grid_covers_every_invocation_without_exceeding_limits() {
        for &(n, wg, max) in &[
            (0u64, 64u32, 65535u32),
            (1, 64, 65535),
            (64, 64, 65535),
            (65, 64, 65535),
            (65535 * 64, 64, 65535),
            (65535 * 64 + 1, 64, 65535),
            (10_000_000_007, 256, 65535),
            (40, 1, 7),
            (49, 1, 7),
        ] {
            let [x, y, z] = grid_1d(n, wg, max);
            assert!(x <= max && y <= max && z == 1, "{n} {wg} {max}: {x} {y}");
            assert!(x as u64 * y as u64 * wg as u64 >= n, "{n} not covered");
            assert!(x >= 1 && y >= 1);
        }
    }
}
