//! Fixed cost of one compute dispatch on the default adapter: `N` dispatches of the runtime's
//! `axpy` self-test kernel recorded into one [`dpod_gpu::Batch`] and submitted together, for a
//! few element counts (one workgroup of 64 invocations up to many), wall time per dispatch,
//! median of 5 runs. The LM-O training step records ~834 dispatches (issue 15;
//! `DPOD_GPU_PROFILE=1`), so this cost times their number is what fusing dispatches can save.
//!
//! `cargo bench -p dpod-gpu --bench dispatch [-- N]` (default 400).
use std::time::Instant;

use dpod_gpu::{GpuBuffer, GpuContext, UniformBuffer};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    n: u32,
    a: f32,
}

fn main() {
    let count: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(400)
        .max(1);
    let ctx = GpuContext::shared().expect("a GPU adapter");
    println!(
        "adapter {}, {count} dispatches per submission",
        ctx.adapter.name
    );
    for n in [64usize, 1024, 16384, 262144] {
        let x = GpuBuffer::from_vec(&ctx, "x", &vec![1.0f32; n]).unwrap();
        let y = GpuBuffer::from_vec(&ctx, "y", &vec![0.0f32; n]).unwrap();
        let params = UniformBuffer::new(
            &ctx,
            "params",
            &Params {
                n: n as u32,
                a: 0.5,
            },
        );
        let mut times = Vec::new();
        for run in 0..6 {
            let t = Instant::now();
            let mut batch = ctx.batch("dispatch bench");
            for _ in 0..count {
                batch
                    .dispatch(
                        "gpu/selftest.wgsl",
                        "axpy",
                        &[x.binding(), y.binding(), params.binding()],
                        ctx.grid_1d(n as u64, 64),
                    )
                    .unwrap();
            }
            let recorded = t.elapsed().as_secs_f64();
            batch.submit();
            ctx.wait_idle().unwrap();
            if run > 0 {
                times.push((recorded, t.elapsed().as_secs_f64()));
            }
        }
        times.sort_by(|a, b| a.1.total_cmp(&b.1));
        let (rec, all) = times[times.len() / 2];
        println!(
            "{n:7} elements ({:5} workgroups): {:7.1} µs per dispatch ({:5.1} µs of it recording)",
            n.div_ceil(64),
            all * 1e6 / count as f64,
            rec * 1e6 / count as f64
        );
    }
}
