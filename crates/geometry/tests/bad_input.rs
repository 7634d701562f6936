//! Bad input never panics and never loops forever: it returns an error value.
use dpod_geometry::*;

fn cloud(n: usize) -> Vec<DVec3> {
    (0..n)
        .map(|i| {
            let f = i as f64 + 0.5;
            DVec3::new(
                (f * 1.37).sin() * 50.0,
                (f * 0.77).cos() * 40.0,
                (f * 2.31).sin() * 30.0,
            )
        })
        .collect()
}

fn pose() -> Pose {
    Pose::new(DMat3::from_rotation_x(0.3), DVec3::new(0.0, 0.0, 700.0))
}

#[test]
fn pnp_ransac_bad_input() {
    let cam = Camera::lmo();
    let pw = cloud(100);
    let uv: Vec<DVec2> = pw
        .iter()
        .map(|p| cam.project(pose().transform_point(*p)))
        .collect();
    let o = PnpRansacOptions {
        max_iterations: 200,
        ..Default::default()
    };
    let e = |r: Result<RansacResult<Pose>>| r.expect_err("must be an error");
    assert!(matches!(
        e(pnp_ransac(&cam, &uv, &pw[..99], &o)),
        GeomError::LengthMismatch { .. }
    ));
    assert!(matches!(
        e(pnp_ransac(&cam, &uv[..3], &pw[..3], &o)),
        GeomError::NotEnoughPoints { .. }
    ));
    assert!(matches!(
        e(pnp_ransac(&cam, &[], &[], &o)),
        GeomError::NotEnoughPoints { .. }
    ));
    let mut bad = uv.clone();
    bad[7] = DVec2::new(f64::INFINITY, 0.0);
    assert!(matches!(
        e(pnp_ransac(&cam, &bad, &pw, &o)),
        GeomError::NonFinite(_)
    ));
    let mut bad = pw.clone();
    bad[9].z = f64::NAN;
    assert!(matches!(
        e(pnp_ransac(&cam, &uv, &bad, &o)),
        GeomError::NonFinite(_)
    ));
    // All model points equal, or collinear: degenerate, every sample fails.
    let same = vec![DVec3::new(1.0, 2.0, 3.0); 100];
    e(pnp_ransac(&cam, &uv, &same, &o));
    let line: Vec<DVec3> = (0..100)
        .map(|i| DVec3::new(i as f64, 2.0 * i as f64, -(i as f64)))
        .collect();
    let uvl: Vec<DVec2> = line
        .iter()
        .map(|p| cam.project(pose().transform_point(*p)))
        .collect();
    e(pnp_ransac(&cam, &uvl, &line, &o));
    // Options.
    for bad in [
        PnpRansacOptions {
            threshold: 0.0,
            ..o
        },
        PnpRansacOptions {
            threshold: f64::NAN,
            ..o
        },
        PnpRansacOptions {
            confidence: 1.5,
            ..o
        },
        PnpRansacOptions {
            max_iterations: 0,
            ..o
        },
        PnpRansacOptions {
            solver: MinimalSolver::Epnp(3),
            ..o
        },
    ] {
        e(pnp_ransac(&cam, &uv, &pw, &bad));
    }
    let badcam = Camera::new(f64::NAN, 500.0, 1.0, 1.0);
    e(pnp_ransac(&badcam, &uv, &pw, &o));
    // Pure noise with a huge iteration cap still terminates (cap respected).
    let noise: Vec<DVec2> = (0..100)
        .map(|i| DVec2::new((i * 37 % 640) as f64, (i * 91 % 480) as f64))
        .collect();
    let r = pnp_ransac(
        &cam,
        &noise,
        &pw,
        &PnpRansacOptions {
            max_iterations: 300,
            min_inliers: 50,
            ..o
        },
    );
    assert!(r.is_err() || r.unwrap().iterations <= 300);
}

#[test]
fn kabsch_icp_metrics_bad_input() {
    let pw = cloud(50);
    let o = KabschRansacOptions {
        max_iterations: 200,
        ..Default::default()
    };
    assert!(kabsch_ransac(&pw, &pw[..49], &o).is_err());
    assert!(kabsch_ransac(&pw[..2], &pw[..2], &o).is_err());
    let mut bad = pw.clone();
    bad[0].x = f64::NAN;
    assert!(kabsch_ransac(&bad, &pw, &o).is_err());
    let same = vec![DVec3::ONE; 50];
    assert!(kabsch_ransac(&same, &same, &o).is_err());
    assert!(kabsch_ransac(
        &pw,
        &pw,
        &KabschRansacOptions {
            threshold: -1.0,
            ..o
        }
    )
    .is_err());
    assert!(kabsch_weighted(&pw, &pw, &[1.0; 3]).is_err());
    assert!(kabsch_weighted(&pw, &pw, &vec![f64::NAN; 50]).is_err());

    // ICP: identical scene points (KD-tree with duplicates), NaN pose, bad options.
    let scene = IcpTarget::new(vec![DVec3::new(0.0, 0.0, 500.0); 200], None).unwrap();
    let r = icp(&pw, &scene, &pose(), &IcpOptions::default());
    if let Ok(r) = r {
        assert!(r.pose.is_finite());
    }
    let target = IcpTarget::new(
        pw.iter().map(|p| pose().transform_point(*p)).collect(),
        None,
    )
    .unwrap();
    let nan_pose = Pose::new(DMat3::IDENTITY, DVec3::NAN);
    assert!(icp(&pw, &target, &nan_pose, &IcpOptions::default()).is_err());
    let bad_opts = IcpOptions {
        max_correspondence_distance: 0.0,
        ..Default::default()
    };
    assert!(icp(&pw, &target, &pose(), &bad_opts).is_err());
    assert!(IcpTarget::new(pw.clone(), Some(vec![DVec3::Z; 3])).is_err());
    assert!(icp(&[DVec3::NAN; 5], &target, &pose(), &IcpOptions::default()).is_err());

    // Metrics.
    assert!(PointSet::new(vec![]).is_err());
    assert!(PointSet::new(vec![DVec3::NAN]).is_err());
    let dup = PointSet::new(vec![DVec3::ONE; 1000]).unwrap();
    assert!(adds(&pose(), &pose(), &dup).unwrap() < 1e-9);
    assert!(correspondence_error(&pw, &pw[..3], &[]).is_err());
    assert!(mspd(
        &pose(),
        &pose(),
        &[],
        &[SymTransform::IDENTITY],
        &Camera::lmo()
    )
    .is_err());

    // Depth.
    assert!(DepthImage::from_u16(2, 2, &[1, 2, 3], 1.0).is_err());
    assert!(DepthImage::from_u16(2, 2, &[1, 2, 3, 4], 0.0).is_err());
    let d = DepthImage::from_u16(2, 2, &[0, 0, 0, 0], 1.0).unwrap();
    assert!(backproject(&d, &Camera::lmo(), None)
        .unwrap()
        .points
        .is_empty());
    assert!(IcpTarget::from_depth(&d, &Camera::lmo(), None).is_err());
    assert!(epnp(&Camera::lmo(), &[DVec2::ZERO; 4], &[DVec3::ZERO; 4]).is_err());
    assert!(NocsFrame::new(DVec3::ZERO, DVec3::new(1.0, 0.0, 1.0)).is_err());
}

// ---------------------------------------------------------------------------------------------
// Issue 18: hostile input ends quickly (iteration caps, range checks) with an error or a valid
// answer; an accepted pose is always finite with a proper rotation.

use std::time::{Duration, Instant};

/// Generous bound for one call on hostile input (each takes well under a millisecond).
const QUICK: Duration = Duration::from_secs(5);

fn assert_valid_pose(p: &Pose) {
    assert!(p.is_finite(), "{p:?}");
    let d = p.r.transpose() * p.r - DMat3::IDENTITY;
    assert!(d.to_cols_array().iter().all(|v| v.abs() < 1e-6), "{p:?}");
    assert!((p.r.determinant() - 1.0).abs() < 1e-6, "{p:?}");
}

/// Runs `f`, asserting it returns within [`QUICK`]; an `Ok` pose must be valid.
fn quick<T>(what: &str, f: impl FnOnce() -> Result<T>, pose_of: impl Fn(&T) -> Pose) -> bool {
    let t = Instant::now();
    let r = f();
    assert!(t.elapsed() < QUICK, "{what}: took {:?}", t.elapsed());
    match r {
        Ok(v) => {
            assert_valid_pose(&pose_of(&v));
            true
        }
        Err(_) => false,
    }
}

/// Sets of hostile model points (and matching 2D points) for every solver.
fn hostile_sets() -> Vec<(&'static str, Vec<DVec2>, Vec<DVec3>)> {
    let cam = Camera::lmo();
    let pw = cloud(20);
    let uv: Vec<DVec2> = pw
        .iter()
        .map(|p| cam.project(pose().transform_point(*p)))
        .collect();
    let mut v = Vec::new();
    // The overflowing case of the issue: coordinates 1e154 … 1e300 (products overflow).
    for s in [1e154, 1e200, 1e300, -1e300, f64::MAX] {
        v.push((
            "overflowing 3D",
            uv.clone(),
            pw.iter().map(|p| *p * s).collect(),
        ));
        v.push((
            "overflowing 2D",
            uv.iter().map(|p| *p * s).collect(),
            pw.clone(),
        ));
        v.push((
            "overflowing both",
            uv.iter().map(|p| *p * s).collect(),
            pw.iter().map(|p| *p * s).collect(),
        ));
    }
    // Tiny and subnormal coordinates.
    for s in [1e-300, f64::MIN_POSITIVE / 4.0] {
        v.push((
            "tiny both",
            uv.iter().map(|p| *p * s).collect(),
            pw.iter().map(|p| *p * s).collect(),
        ));
    }
    v.push((
        "just over 1e9",
        uv.clone(),
        pw.iter().map(|p| *p * 1e8).collect(),
    ));
    v.push(("NaN 3D", uv.clone(), vec![DVec3::NAN; 20]));
    v.push(("inf 2D", vec![DVec2::INFINITY; 20], pw.clone()));
    v.push((
        "identical 3D",
        uv.clone(),
        vec![DVec3::new(1.0, 2.0, 3.0); 20],
    ));
    v.push((
        "identical 2D",
        vec![DVec2::new(300.0, 200.0); 20],
        pw.clone(),
    ));
    v.push((
        "collinear 3D",
        uv.clone(),
        (0..20).map(|i| DVec3::X * i as f64).collect(),
    ));
    v.push(("duplicated", vec![uv[0]; 20], vec![pw[0]; 20]));
    v.push(("3 points", uv[..3].to_vec(), pw[..3].to_vec()));
    v.push(("4 points", uv[..4].to_vec(), pw[..4].to_vec()));
    v.push(("empty", vec![], vec![]));
    v
}

#[test]
fn pnp_solvers_end_quickly_on_hostile_input() {
    let cams = [
        Camera::lmo(),
        Camera::new(1e-300, 1e-300, 0.0, 0.0),
        Camera::new(1e300, 1e300, 1e300, 1e300),
        Camera::new(f64::NAN, 500.0, 320.0, 240.0),
    ];
    let o = PnpRansacOptions {
        max_iterations: 200,
        ..Default::default()
    };
    for (what, uv, pw) in hostile_sets() {
        for cam in &cams {
            for solver in [MinimalSolver::P3p, MinimalSolver::Epnp(5)] {
                let o = PnpRansacOptions { solver, ..o };
                quick(what, || pnp_ransac(cam, &uv, &pw, &o), |r| r.model);
            }
            quick(what, || epnp(cam, &uv, &pw), |p| *p);
            if uv.len() >= 3 {
                let (a, b) = ([uv[0], uv[1], uv[2]], [pw[0], pw[1], pw[2]]);
                quick(
                    what,
                    || p3p_solutions(cam, &a, &b),
                    |s: &Vec<Pose>| s.first().copied().unwrap_or_default(),
                );
            }
            quick(
                what,
                || refine_pnp_lm(cam, &uv, &pw, None, &pose(), 100_000),
                |p| *p,
            );
        }
    }
    // Hostile options: the hypothesis count is capped even when asked for usize::MAX.
    let (_, uv, pw) = &hostile_sets()[0];
    let noise: Vec<DVec2> = (0..20)
        .map(|i| DVec2::new((i * 37 % 640) as f64, (i * 91 % 480) as f64))
        .collect();
    let t = Instant::now();
    let r = pnp_ransac(
        &Camera::lmo(),
        &noise,
        &cloud(20),
        &PnpRansacOptions {
            max_iterations: 20_000,
            min_inliers: 20,
            lm_iterations: usize::MAX,
            ..o
        },
    );
    assert!(r.is_err() && t.elapsed() < QUICK * 4, "{:?}", t.elapsed());
    assert!(pnp_ransac(&Camera::lmo(), uv, pw, &o).is_err());
    // Sample sizes as large as the data: bounded sampling.
    let pw = cloud(500);
    let uv: Vec<DVec2> = pw
        .iter()
        .map(|p| Camera::lmo().project(pose().transform_point(*p)))
        .collect();
    let r = quick(
        "EPnP sample of every point",
        || {
            pnp_ransac(
                &Camera::lmo(),
                &uv,
                &pw,
                &PnpRansacOptions {
                    solver: MinimalSolver::Epnp(500),
                    max_iterations: 20,
                    ..o
                },
            )
        },
        |r| r.model,
    );
    assert!(
        r,
        "exact data with an EPnP sample of all points must be solved"
    );
    // LM from a starting pose that is not a rotation, NaN, or huge.
    for init in [
        Pose::new(DMat3::ZERO, DVec3::new(0.0, 0.0, 700.0)),
        Pose::new(DMat3::IDENTITY * 2.0, DVec3::new(0.0, 0.0, 700.0)),
        Pose::new(-DMat3::IDENTITY, DVec3::new(0.0, 0.0, 700.0)),
        Pose::new(DMat3::IDENTITY, DVec3::splat(1e300)),
        Pose::new(DMat3::IDENTITY, DVec3::NAN),
    ] {
        assert!(!quick(
            "LM init",
            || refine_pnp_lm(&Camera::lmo(), &uv, &pw, None, &init, 50),
            |p| *p
        ));
    }
}

#[test]
fn overflowing_pnp_case_from_the_issue_is_refused() {
    // A `dpod solve pnp` case with coordinates ~1e154: P3P's companion-matrix eigenvalues
    // (nalgebra's uncapped Schur iteration) spun for ever on the overflowing coefficients.
    let cam = Camera::lmo();
    let pw: Vec<DVec3> = (0..12)
        .map(|i| {
            let f = i as f64;
            DVec3::new(f.sin(), (2.0 * f).cos(), f * 0.1) * 1e154
        })
        .collect();
    let uv: Vec<DVec2> = (0..12)
        .map(|i| DVec2::new(1e154 * (i as f64).cos(), 320.0))
        .collect();
    let t = Instant::now();
    let e = pnp_ransac(&cam, &uv, &pw, &PnpRansacOptions::default()).unwrap_err();
    assert!(matches!(e, GeomError::OutOfRange(_)), "{e}");
    assert!(t.elapsed() < QUICK);
    // Just inside the range (1e9), finite: no hang either.
    let pw: Vec<DVec3> = cloud(30).iter().map(|p| *p * 2e7).collect();
    let uv: Vec<DVec2> = pw
        .iter()
        .map(|p| {
            cam.project(Pose::new(DMat3::IDENTITY, DVec3::new(0.0, 0.0, 9e8)).transform_point(*p))
        })
        .collect();
    quick(
        "1e9 range",
        || pnp_ransac(&cam, &uv, &pw, &PnpRansacOptions::default()),
        |r| r.model,
    );
}

#[test]
fn rigid_solvers_end_quickly_on_hostile_input() {
    let o = KabschRansacOptions {
        max_iterations: 200,
        ..Default::default()
    };
    for (what, _, pw) in hostile_sets() {
        let moved: Vec<DVec3> = pw.iter().map(|p| pose().transform_point(*p)).collect();
        for (a, b) in [(&pw, &moved), (&pw, &pw), (&moved, &pw)] {
            quick(what, || kabsch(a, b), |p| *p);
            quick(what, || kabsch_ransac(a, b, &o), |r| r.model);
            let w = vec![1.0; a.len()];
            quick(what, || kabsch_weighted(a, b, &w), |p| *p);
        }
        let w = vec![1e300; pw.len()];
        assert!(kabsch_weighted(&pw, &pw, &w).is_err() || pw.len() < 3);
        // ICP: hostile model points against a sane scene, and a hostile scene.
        let good = cloud(50);
        let scene = IcpTarget::new(
            good.iter().map(|p| pose().transform_point(*p)).collect(),
            None,
        )
        .unwrap();
        quick(
            what,
            || icp(&pw, &scene, &pose(), &IcpOptions::default()),
            |r| r.pose,
        );
        let t = Instant::now();
        if let Ok(target) = IcpTarget::new(moved.clone(), None) {
            assert!(target.normals().iter().all(|n| n.is_finite()));
            for method in [IcpMethod::PointToPlane, IcpMethod::PointToPoint] {
                let opts = IcpOptions {
                    method,
                    max_iterations: usize::MAX,
                    ..Default::default()
                };
                quick(what, || icp(&good, &target, &pose(), &opts), |r| r.pose);
            }
        }
        assert!(t.elapsed() < QUICK, "{what}: IcpTarget {:?}", t.elapsed());
    }
    // ICP: hostile starting poses and options.
    let good = cloud(50);
    let scene = IcpTarget::new(
        good.iter().map(|p| pose().transform_point(*p)).collect(),
        None,
    )
    .unwrap();
    for init in [
        Pose::new(DMat3::ZERO, DVec3::new(0.0, 0.0, 700.0)),
        Pose::new(DMat3::IDENTITY * 1e300, DVec3::new(0.0, 0.0, 700.0)),
        Pose::new(DMat3::IDENTITY, DVec3::splat(1e300)),
    ] {
        assert!(!quick(
            "ICP init",
            || icp(&good, &scene, &init, &IcpOptions::default()),
            |r| r.pose
        ));
    }
    for opts in [
        IcpOptions {
            max_correspondence_distance: f64::MAX,
            ..Default::default()
        },
        IcpOptions {
            kernel: RobustKernel::Huber(f64::NAN),
            ..Default::default()
        },
        IcpOptions {
            kernel: RobustKernel::Tukey(-1.0),
            ..Default::default()
        },
        IcpOptions {
            relative_fitness: f64::NAN,
            ..Default::default()
        },
    ] {
        assert!(!quick(
            "ICP options",
            || icp(&good, &scene, &pose(), &opts),
            |r| r.pose
        ));
    }
    // The iteration cap holds for a huge max_iterations with criteria that never stop.
    let opts = IcpOptions {
        max_iterations: usize::MAX,
        relative_fitness: 0.0,
        relative_rmse: 0.0,
        ..Default::default()
    };
    quick("ICP cap", || icp(&good, &scene, &pose(), &opts), |r| r.pose);
}

#[test]
fn helpers_end_quickly_on_hostile_input() {
    let t = Instant::now();
    for m in [
        DMat3::from_cols_array(&[f64::NAN; 9]),
        DMat3::from_cols_array(&[1e300; 9]),
        DMat3::from_cols_array(&[f64::MAX; 9]),
        DMat3::from_cols_array(&[1e-310; 9]),
        DMat3::ZERO,
    ] {
        let r = pose::nearest_rotation(&m);
        if r.is_finite() {
            assert_valid_pose(&Pose::new(r, DVec3::ZERO));
        }
    }
    let r = pose::nearest_rotation(&DMat3::from_cols_array(&[
        1e300, 0.0, 0.0, 0.0, 2e300, 0.0, 0.0, 0.0, 3e300,
    ]));
    assert_valid_pose(&Pose::new(r, DVec3::ZERO));
    // A continuous symmetry discretised with a subnormal step: capped, not 1e308 rotations.
    let s = Symmetries::from_bop(&[], &[([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])]).unwrap();
    let n = s.transformations(f64::MIN_POSITIVE).len();
    assert!(n <= symmetry::MAX_CONTINUOUS_STEPS, "{n}");
    // Depth normals from a depth image with huge values.
    let d = DepthImage::new(4, 4, vec![3e38; 16]).unwrap();
    if let Ok(n) = normals_from_depth(&d, &Camera::lmo(), None, 2, f64::INFINITY) {
        assert!(n.iter().all(|v| v.is_finite()));
    }
    assert!(t.elapsed() < QUICK);
}
