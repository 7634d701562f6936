//! `cargo bench -p dpod-geometry`: PnP-RANSAC (1k / 5k / 20k correspondences at 30 % /
//! 60 % outliers, 1 px noise), Kabsch-RANSAC (2 mm noise) and ICP (10k model points) on
//! LM-O models in random poses; before the timings, the success rate (rotation < 2°,
//! translation < 2 % of the distance) over 100 seeded trials per configuration at 60 %
//! outliers, for each minimal solver size. Each timing is the median (and the fastest) of 20
//! timed calls (10 for ICP) after half a second of warm-up (`time_calls`); PnP and Kabsch
//! cycle through 8 cases.
#[path = "../tests/common/mod.rs"]
mod common;
use common::*;
use dpod_geometry::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};

fn models() -> Vec<Vec<DVec3>> {
    match data_dir() {
        Some(d) => LMO_OBJECTS
            .iter()
            .map(|&o| load_model(&d, o).vertices)
            .collect(),
        None => {
            // Synthetic stand-in: an ellipsoid-ish blob of 5k points.
            let mut rng = ChaCha8Rng::seed_from_u64(0);
            vec![(0..5000)
                .map(|_| {
                    DVec3::new(
                        gauss(&mut rng) * 40.0,
                        gauss(&mut rng) * 30.0,
                        gauss(&mut rng) * 20.0,
                    )
                })
                .collect()]
        }
    }
}

fn pnp_case(
    rng: &mut ChaCha8Rng,
    verts: &[DVec3],
    n: usize,
    outlier: f64,
) -> (Pose, Vec<DVec2>, Vec<DVec3>) {
    let cam = Camera::lmo();
    let gt = random_pose(rng, &cam);
    let mut p2 = Vec::with_capacity(n);
    let mut p3 = Vec::with_capacity(n);
    for _ in 0..n {
        let x = verts[rng.random_range(0..verts.len())];
        p2.push(cam.project(gt.transform_point(x)) + DVec2::new(gauss(rng), gauss(rng)));
        p3.push(if rng.random::<f64>() < outlier {
            verts[rng.random_range(0..verts.len())]
        } else {
            x
        });
    }
    (gt, p2, p3)
}

fn kabsch_case(
    rng: &mut ChaCha8Rng,
    verts: &[DVec3],
    n: usize,
    outlier: f64,
) -> (Pose, Vec<DVec3>, Vec<DVec3>) {
    let gt = random_pose(rng, &Camera::lmo());
    let mut pm = Vec::with_capacity(n);
    let mut pc = Vec::with_capacity(n);
    for _ in 0..n {
        let x = verts[rng.random_range(0..verts.len())];
        pc.push(gt.transform_point(x) + DVec3::new(gauss(rng), gauss(rng), gauss(rng)) * 2.0);
        pm.push(if rng.random::<f64>() < outlier {
            verts[rng.random_range(0..verts.len())]
        } else {
            x
        });
    }
    (gt, pm, pc)
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn success(gt: &Pose, p: &Pose) -> bool {
    rotation_error_deg(&p.r, &gt.r) < 2.0 && (p.t - gt.t).length() < 0.02 * gt.t.length()
}

fn success_rates() {
    let models = models();
    let cam = Camera::lmo();
    println!(
        "\n== success rate over 100 trials, 60 % outliers, 1 px noise (PnP) / 2 mm (Kabsch) =="
    );
    for n in [1000usize, 5000, 20000] {
        for solver in [
            MinimalSolver::P3p,
            MinimalSolver::Epnp(4),
            MinimalSolver::Epnp(5),
            MinimalSolver::Epnp(6),
        ] {
            if n == 20000 && solver == MinimalSolver::Epnp(6) {
                continue; // slow and no better
            }
            let mut rng = ChaCha8Rng::seed_from_u64(100 + n as u64);
            let (mut ok, mut t, mut it) = (0, Duration::ZERO, 0);
            let (mut res, mut tes): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
            for k in 0..100 {
                let (gt, p2, p3) = pnp_case(&mut rng, &models[k % models.len()], n, 0.6);
                let o = PnpRansacOptions {
                    seed: k as u64,
                    solver,
                    ..Default::default()
                };
                let t0 = Instant::now();
                let r = pnp_ransac(&cam, &p2, &p3, &o);
                t += t0.elapsed();
                if let Ok(r) = r {
                    it += r.iterations;
                    ok += success(&gt, &r.model) as usize;
                    res.push(rotation_error_deg(&r.model.r, &gt.r));
                    tes.push((r.model.t - gt.t).length());
                }
            }
            println!(
                "pnp_ransac n={n:>5} {:<8} : {ok:>3}/100 ok, mean {:>7.2} ms, mean iterations {:>4}, median error {:.3} deg / {:.2} mm",
                format!("{solver:?}"),
                t.as_secs_f64() * 10.0,
                it / 100,
                median(&mut res),
                median(&mut tes)
            );
        }
        let mut rng = ChaCha8Rng::seed_from_u64(200 + n as u64);
        let (mut ok, mut t) = (0, Duration::ZERO);
        let (mut res, mut tes): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
        for k in 0..100 {
            let (gt, pm, pc) = kabsch_case(&mut rng, &models[k % models.len()], n, 0.6);
            let o = KabschRansacOptions {
                threshold: 7.5,
                seed: k as u64,
                ..Default::default()
            };
            let t0 = Instant::now();
            let r = kabsch_ransac(&pm, &pc, &o);
            t += t0.elapsed();
            if let Ok(r) = r {
                ok += success(&gt, &r.model) as usize;
                res.push(rotation_error_deg(&r.model.r, &gt.r));
                tes.push((r.model.t - gt.t).length());
            }
        }
        println!(
            "kabsch_ransac n={n:>5}      : {ok:>3}/100 ok, mean {:>7.2} ms, median error {:.3} deg / {:.2} mm",
            t.as_secs_f64() * 10.0,
            median(&mut res),
            median(&mut tes)
        );
    }
    println!();
}

/// Calls `f` for about half a second to warm up, then `samples` times timed one by one, and
/// prints the median and the fastest call.
fn time_calls<R>(group: &str, name: &str, samples: usize, mut f: impl FnMut() -> R) {
    let warm = Instant::now();
    while warm.elapsed() < Duration::from_millis(500) {
        std::hint::black_box(f());
    }
    let mut t: Vec<f64> = (0..samples)
        .map(|_| {
            let s = Instant::now();
            std::hint::black_box(f());
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    let fastest = t.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "{group}/{name}: median {:.3} ms, fastest {fastest:.3} ms ({samples} calls)",
        median(&mut t)
    );
}

fn bench_pnp() {
    let models = models();
    let cam = Camera::lmo();
    for n in [1000usize, 5000, 20000] {
        for out in [0.3, 0.6] {
            // 8 different cases (one per model), cycled.
            let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
            let cases: Vec<_> = (0..8)
                .map(|k| pnp_case(&mut rng, &models[k % models.len()], n, out))
                .collect();
            let mut k = 0;
            let name = format!("{}pct/{n}", (out * 100.0) as u32);
            time_calls("pnp_ransac", &name, 20, || {
                let (_, p2, p3) = &cases[k % cases.len()];
                k += 1;
                pnp_ransac(&cam, p2, p3, &PnpRansacOptions::default()).ok()
            });
        }
    }
}

fn bench_kabsch() {
    let models = models();
    for n in [1000usize, 20000] {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let cases: Vec<_> = (0..8)
            .map(|k| kabsch_case(&mut rng, &models[k % models.len()], n, 0.6))
            .collect();
        let mut k = 0;
        time_calls("kabsch_ransac", &format!("60pct/{n}"), 20, || {
            let (_, pm, pc) = &cases[k % cases.len()];
            k += 1;
            let o = KabschRansacOptions {
                threshold: 7.5,
                ..Default::default()
            };
            kabsch_ransac(pm, pc, &o).ok()
        });
    }
}

fn bench_icp() {
    let Some(dir) = data_dir() else { return };
    let cam = Camera::lmo();
    let mesh = load_model(&dir, 8); // driller
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let gt = Pose::new(random_rotation(&mut rng), DVec3::new(20.0, -10.0, 700.0));
    let depth = DepthImage::new(640, 480, render_depth(&mesh, &gt, &cam, 640, 480)).unwrap();
    let target = IcpTarget::from_depth(&depth, &cam, None).unwrap();
    let init = perturb(&mut rng, &gt, 5.0, 10.0);
    // 10k model points facing the camera at the initial pose (drawn with replacement).
    let front = front_facing_points(&mesh.vertices, &mesh.normals, &init).unwrap();
    let pts: Vec<DVec3> = (0..10_000)
        .map(|_| front[rng.random_range(0..front.len())])
        .collect();
    let o = IcpOptions::default();
    let r = icp(&pts, &target, &init, &o).unwrap();
    println!(
        "icp: {} scene points, {} model points; from {:.1} deg / {:.1} mm to {:.3} deg / {:.3} mm in {} iterations",
        target.points().len(),
        pts.len(),
        rotation_error_deg(&init.r, &gt.r),
        (init.t - gt.t).length(),
        rotation_error_deg(&r.pose.r, &gt.r),
        (r.pose.t - gt.t).length(),
        r.iterations
    );
    for (name, method) in [
        ("point_to_plane", IcpMethod::PointToPlane),
        ("point_to_point", IcpMethod::PointToPoint),
    ] {
        let o = IcpOptions {
            method,
            ..Default::default()
        };
        time_calls("icp", &format!("{name}/10000"), 10, || {
            icp(&pts, &target, &init, &o).ok()
        });
    }
}

fn main() {
    // DPOD_BENCH_SUCCESS=0 skips the success-rate table (timings only).
    if std::env::var("DPOD_BENCH_SUCCESS").as_deref() != Ok("0") {
        success_rates();
    }
    bench_pnp();
    bench_kabsch();
    bench_icp();
}
