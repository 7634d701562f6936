//! Multi-view refiner speed (issue 17): one LM-O object, refined to convergence over 4 views
//! of 128×128 crops with the default settings, from per-view initial errors of 10° and 20 mm,
//! with the hard rasterizer's NOCS and masks as the predictions (as `refine_multiview.rs`).
//! Prints, per trial and as medians: the time of one refinement, its iterations, the time per
//! iteration, and the rotation / translation error of view 0 before and after.
//!
//! `cargo bench -p dpod-tests --bench refine_lmo` (`DPOD_DATA` selects the data folder;
//! `DPOD_BENCH_OBJ` the object, default 1; `DPOD_BENCH_MODELS` the mesh folder, default
//! `models`, the full-resolution meshes `dpod refine` uses; `DPOD_BENCH_TRIALS`, default 5;
//! `DPOD_BENCH_VIEWS`, default 4; `DPOD_BENCH_MAX_ITERATIONS` caps the iterations, for a quick
//! per-iteration figure or a `DPOD_GPU_PROFILE=1` run).
use std::time::Instant;

use dpod::render::{MeshStore, Renderer};
use dpod_refine::RefineConfig;
use dpod_tests::multiview_scene::{errors, load, scene, CROP};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    std::env::var(key)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let data = dpod_tests::data_dir().expect("the shared data folder (DPOD_DATA)");
    let id: u32 = env_or("DPOD_BENCH_OBJ", 1);
    let models: String = env_or("DPOD_BENCH_MODELS", "models".to_string());
    let trials: usize = env_or("DPOD_BENCH_TRIALS", 5);
    let n_views: usize = env_or("DPOD_BENCH_VIEWS", 4);
    let defaults = RefineConfig::default();
    let cfg = RefineConfig {
        max_iterations: env_or("DPOD_BENCH_MAX_ITERATIONS", defaults.max_iterations),
        ..defaults
    };
    let ctx = dpod_tests::gpu();
    println!("adapter: {}", ctx.adapter);
    let o = load(&data, &models, id);
    let mut renderer = Renderer::new(ctx.clone());
    let store = MeshStore::new(&ctx, &[&o.mesh]).unwrap();
    let t = Instant::now();
    let mut refiner = o.refiner(&ctx);
    println!(
        "object {id} ({models}/, {} triangles, {} rendered), {n_views} views of {CROP}x{CROP}; \
         refiner set up in {:.0} ms",
        o.mesh.triangles.len(),
        refiner.triangle_counts().1,
        t.elapsed().as_secs_f64() * 1e3
    );
    let mut rng = ChaCha8Rng::seed_from_u64(2017);
    // Warm-up (pipeline compilation): one iteration on a scene of its own.
    let s = scene(&mut renderer, &store, &o, n_views, &mut rng, false);
    let warm = RefineConfig {
        max_iterations: 1,
        ..cfg.clone()
    };
    refiner.refine(&s.views, &warm).unwrap();
    let (mut per_refine, mut per_iter, mut iters) = (Vec::new(), Vec::new(), Vec::new());
    for trial in 0..trials {
        let s = scene(&mut renderer, &store, &o, n_views, &mut rng, false);
        let t = Instant::now();
        let r = refiner.refine(&s.views, &cfg).unwrap();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let (re0, te0) = errors(&o, s.views[0].initial.as_ref().unwrap(), &s.gt[0]);
        let (re, te) = errors(&o, &r.poses[0], &s.gt[0]);
        println!(
            "trial {trial}: {ms:.0} ms, {} iterations ({:.1} ms each); view 0: {re0:.2}° \
             {te0:.1} mm -> {re:.2}° {te:.2} mm",
            r.iterations,
            ms / r.iterations as f64
        );
        per_refine.push(ms);
        per_iter.push(ms / r.iterations as f64);
        iters.push(r.iterations as f64);
    }
    println!(
        "median: {:.0} ms per refinement, {:.0} iterations, {:.1} ms per iteration",
        median(per_refine),
        median(iters),
        median(per_iter)
    );
}
