//! Soft rasterizer timings: forward and forward + backward for demo_object at 128×128 with
//! 1, 2 and 4 views, and a 20k-triangle sphere at 640×480. `cargo bench -p dpod-render --bench
//! soft`.
use std::time::Instant;

use dpod_gpu::GpuContext;
use dpod_mesh::{primitives, Mesh};
use dpod_render::{mesh_nocs_frame, Intrinsics, SoftParams, SoftRasterizer, SoftView};

fn rot_y(a: f64) -> [f64; 9] {
    let (s, c) = a.sin_cos();
    [c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c]
}

fn bench(soft: &mut SoftRasterizer, name: &str, mesh: &Mesh, views: &[SoftView], reps: usize) {
    let gm = soft.upload(mesh, mesh_nocs_frame(mesh)).unwrap();
    let p = SoftParams::default();
    let ga: Vec<Vec<f32>> = views
        .iter()
        .map(|v| vec![0.5; (v.width * v.height) as usize])
        .collect();
    let gi: Vec<Vec<[f32; 3]>> = views
        .iter()
        .map(|v| vec![[0.1, -0.2, 0.3]; (v.width * v.height) as usize])
        .collect();
    soft.forward(&gm, views, &p).unwrap();
    soft.backward(&gm, views, &p, &ga, &gi).unwrap();
    let t = Instant::now();
    for _ in 0..reps {
        soft.forward(&gm, views, &p).unwrap();
    }
    let fwd = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
    let t = Instant::now();
    for _ in 0..reps {
        soft.backward(&gm, views, &p, &ga, &gi).unwrap();
    }
    let bwd = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
    println!(
        "{name}: {} triangles, {} view(s) {}x{}: forward {fwd:.2} ms, forward+backward {bwd:.2} ms",
        mesh.triangles.len(),
        views.len(),
        views[0].width,
        views[0].height
    );
}

fn main() {
    let ctx = GpuContext::shared().expect("a GPU adapter");
    println!("adapter: {}", ctx.adapter);
    let mut soft = SoftRasterizer::new(ctx);
    let demo = primitives::demo_object();
    let k = Intrinsics {
        fx: 400.0,
        fy: 400.0,
        cx: 64.0,
        cy: 64.0,
    };
    let views: Vec<SoftView> = (0..4)
        .map(|i| SoftView {
            intrinsics: k,
            width: 128,
            height: 128,
            rotation: rot_y(0.7 * i as f64 + 0.3),
            translation: [0.0, 0.0, 500.0],
        })
        .collect();
    for n in [1, 2, 4] {
        bench(&mut soft, "demo_object", &demo, &views[..n], 10);
    }
    let sphere = primitives::sphere([0.0; 3], 80.0, 100, 100, [1.0; 3]);
    let big = SoftView {
        intrinsics: Intrinsics {
            fx: 800.0,
            fy: 800.0,
            cx: 320.0,
            cy: 240.0,
        },
        width: 640,
        height: 480,
        rotation: rot_y(0.4),
        translation: [0.0, 0.0, 500.0],
    };
    bench(&mut soft, "sphere", &sphere, &[big], 3);
}
