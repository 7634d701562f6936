//! PnP + RANSAC on dense 2D–3D correspondences (paper, third stage): a minimal solver
//! on random samples (P3P + a 4th point by default, or EPnP on small samples), MSAC scoring of the reprojection error, adaptive iteration
//! count, local optimisation and a final Levenberg–Marquardt refinement on the inliers.
use crate::camera::Camera;
use crate::epnp::epnp_normalized;
use crate::error::{check_finite2, check_finite3, check_len, GeomError, Result};
use crate::lm::lm_unchecked;
use crate::object_space::{refine_normalized, ObjectSpaceOptions};
use crate::p3p::{check_normalized, p3p_disambiguated};
use crate::pose::Pose;
use crate::ransac::{consensus, Estimator, RansacOptions, RansacResult, Score};
use glam::{DVec2, DVec3};

/// Minimal solver used on the random samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MinimalSolver {
    /// EPnP with Gauss–Newton on a sample of the given size (≥ 4).
    Epnp(usize),
    /// Grunert's P3P on 3 points, the 4th point choosing among its solutions.
    P3p,
}

impl Default for MinimalSolver {
    /// P3P + a 4th point. Measured (bench `success_rates`, 100 trials, 60 % outliers,
    /// 1 px noise) against EPnP on 4, 5 and 6 points: all reach 100 % success with the
    /// same median error, 4-point samples need 2.5× (vs 5) / 6× (vs 6) fewer hypotheses,
    /// and P3P is about 2× cheaper per hypothesis than EPnP on 4 points.
    fn default() -> Self {
        MinimalSolver::P3p
    }
}

/// Options of [`pnp_ransac`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpRansacOptions {
    /// Inlier threshold on the reprojection error (px).
    pub threshold: f64,
    /// RANSAC confidence.
    pub confidence: f64,
    /// Maximum number of hypotheses.
    pub max_iterations: usize,
    /// Fewer inliers than this is an error (at least the sample size).
    pub min_inliers: usize,
    /// Sampler seed.
    pub seed: u64,
    /// Minimal solver.
    pub solver: MinimalSolver,
    /// Levenberg–Marquardt iterations for local optimisation and the final refit.
    pub lm_iterations: usize,
    /// What the consensus pose is refined on at the end.
    pub refit: PnpRefit,
}

/// The last refinement of [`pnp_ransac`]'s pose.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum PnpRefit {
    /// None beyond RANSAC's own: local optimisation and the final Levenberg–Marquardt on the
    /// reprojection error of the inliers (right when the noise is in the pixels).
    #[default]
    Reprojection,
    /// Then [`crate::refine_pnp_object_space`] from that pose, for noise in the 3D points
    /// (dense predicted coordinates): inliers re-chosen by an object-space residual below
    /// `factor` × the pixel threshold × `t_z / f` of the consensus pose (mm), 5 rounds. Where
    /// it fails (too few inliers) the consensus pose stands. The result's inliers are the
    /// reprojection inliers of the refined pose.
    ObjectSpace {
        /// The object-space threshold over the pixel threshold's size at the pose's depth.
        factor: f64,
    },
}

impl Default for PnpRansacOptions {
    fn default() -> Self {
        Self {
            threshold: 4.0,
            confidence: 0.999,
            max_iterations: 10_000,
            min_inliers: 6,
            seed: 0,
            solver: MinimalSolver::default(),
            lm_iterations: 10,
            refit: PnpRefit::default(),
        }
    }
}

/// Inliers used by one local-optimisation step.
const LO_MAX_POINTS: usize = 1000;

/// Structure-of-arrays data so that the scoring loop vectorises.
struct PnpEstimator {
    cam: Camera,
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    pw: Vec<DVec3>,
    /// Corners of the bounding box of `pw`.
    corners: [DVec3; 8],
    px: Vec<DVec2>,
    norm: Vec<DVec2>,
    sample: usize,
    solver: MinimalSolver,
    lm_iterations: usize,
}

impl PnpEstimator {
    /// Whether `p` puts every 3D point in front of the camera (checked on the corners of their
    /// bounding box, which contains them). A pose with the object partly or wholly behind the
    /// camera can still project a few points (those that land just in front) onto their
    /// pixels when the correspondences are poor; no real object is seen that way.
    fn in_front(&self, p: &Pose) -> bool {
        self.corners.iter().all(|&c| p.transform_point(c).z > 0.0)
    }

    /// Rows of `P = K [R | t]`.
    fn projection(&self, p: &Pose) -> [[f64; 4]; 3] {
        let c = &self.cam;
        let r = p.r.transpose(); // rows of R as columns
        let (r0, r1, r2) = (r.x_axis, r.y_axis, r.z_axis);
        let p0 = r0 * c.fx + r1 * c.skew + r2 * c.cx;
        let t0 = p.t.x * c.fx + p.t.y * c.skew + p.t.z * c.cx;
        let p1 = r1 * c.fy + r2 * c.cy;
        let t1 = p.t.y * c.fy + p.t.z * c.cy;
        [
            [p0.x, p0.y, p0.z, t0],
            [p1.x, p1.y, p1.z, t1],
            [r2.x, r2.y, r2.z, p.t.z],
        ]
    }
}

/// Lanes of the MSAC sum in [`PnpEstimator::score_bounded`]: fixed, so that every build sums
/// in the same order.
const L: usize = 8;

/// The correspondence columns of a score, a multiple of [`L`] long.
struct Columns<'a> {
    x: &'a [f64],
    y: &'a [f64],
    z: &'a [f64],
    u: &'a [f64],
    v: &'a [f64],
}

/// `lane_sums_portable` compiled for a CPU feature (the body is inlined into the function).
macro_rules! wide_build {
    ($name:ident, $feature:literal) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        fn $name(
            &self,
            proj: [[f64; 4]; 3],
            th2: f64,
            bound: f64,
            cost: &mut [f64; L],
            cnt: &mut [f64; L],
        ) -> bool {
            self.lane_sums_portable(proj, th2, bound, cost, cnt)
        }
    };
}

impl Columns<'_> {
    /// Adds each lane's truncated squared reprojection errors and inlier counts to `cost` and
    /// `cnt`; false as soon as a partial cost exceeds `bound`. The same arithmetic in the same
    /// order on every CPU (Rust never contracts `a * b + c` into an FMA), compiled for the widest
    /// vectors the CPU has: the baseline x86-64 build has 2-lane SSE2 only.
    fn lane_sums(
        &self,
        proj: [[f64; 4]; 3],
        th2: f64,
        bound: f64,
        cost: &mut [f64; L],
        cnt: &mut [f64; L],
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU has the features the function is compiled for.
                return unsafe { self.lane_sums_avx512(proj, th2, bound, cost, cnt) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: as above.
                return unsafe { self.lane_sums_avx2(proj, th2, bound, cost, cnt) };
            }
        }
        self.lane_sums_portable(proj, th2, bound, cost, cnt)
    }

    wide_build!(lane_sums_avx512, "avx512f");
    wide_build!(lane_sums_avx2, "avx2");

    #[inline(always)]
    fn lane_sums_portable(
        &self,
        [a, b, c]: [[f64; 4]; 3],
        th2: f64,
        bound: f64,
        cost: &mut [f64; L],
        cnt: &mut [f64; L],
    ) -> bool {
        for (j, ((((x, y), z), u), v)) in self
            .x
            .chunks_exact(L)
            .zip(self.y.chunks_exact(L))
            .zip(self.z.chunks_exact(L))
            .zip(self.u.chunks_exact(L))
            .zip(self.v.chunks_exact(L))
            .enumerate()
        {
            // Every 256 points: the terms are >= 0, so a partial cost above the bound is
            // already a final cost above it (the sum below adds to the same lanes).
            if j % 32 == 31 && cost.iter().sum::<f64>() > bound {
                return false;
            }
            for k in 0..L {
                let w = c[0] * x[k] + c[1] * y[k] + c[2] * z[k] + c[3];
                let iw = 1.0 / w;
                let du = (a[0] * x[k] + a[1] * y[k] + a[2] * z[k] + a[3]) * iw - u[k];
                let dv = (b[0] * x[k] + b[1] * y[k] + b[2] * z[k] + b[3]) * iw - v[k];
                let e = du * du + dv * dv;
                let inl = w > 0.0 && e < th2;
                cost[k] += if inl { e } else { th2 };
                cnt[k] += if inl { 1.0 } else { 0.0 };
            }
        }
        true
    }
}

impl Estimator for PnpEstimator {
    type Model = Pose;
    fn sample_size(&self) -> usize {
        self.sample
    }
    fn num_points(&self) -> usize {
        self.x.len()
    }
    fn estimate(&self, s: &[usize]) -> Vec<Pose> {
        let pw: Vec<DVec3> = s.iter().map(|&i| self.pw[i]).collect();
        let uv: Vec<DVec2> = s.iter().map(|&i| self.norm[i]).collect();
        let poses: Vec<Pose> = match self.solver {
            MinimalSolver::Epnp(_) => epnp_normalized(&uv, &pw).into_iter().collect(),
            MinimalSolver::P3p => p3p_disambiguated(&uv, &pw).into_iter().collect(),
        };
        poses.into_iter().filter(|p| self.in_front(p)).collect()
    }
    fn score(&self, p: &Pose, th2: f64) -> Score {
        self.score_bounded(p, th2, f64::INFINITY)
            .expect("no cost exceeds an infinite bound")
    }
    fn score_bounded(&self, p: &Pose, th2: f64, bound: f64) -> Option<Score> {
        let [a, b, c] = self.projection(p);
        // Branch-free body over fixed-width lanes with per-lane accumulators, so that the
        // compiler vectorises it (a single scalar accumulator would serialise the sum).
        let mut cost = [0.0f64; L];
        let mut cnt = [0.0f64; L];
        let n = self.x.len();
        let full = n / L * L;
        let lane = |i: usize| -> (f64, f64) {
            let (x, y, z) = (self.x[i], self.y[i], self.z[i]);
            let w = c[0] * x + c[1] * y + c[2] * z + c[3];
            let iw = 1.0 / w;
            let du = (a[0] * x + a[1] * y + a[2] * z + a[3]) * iw - self.u[i];
            let dv = (b[0] * x + b[1] * y + b[2] * z + b[3]) * iw - self.v[i];
            let e = du * du + dv * dv;
            let inl = w > 0.0 && e < th2;
            (if inl { e } else { th2 }, if inl { 1.0 } else { 0.0 })
        };
        let cols = Columns {
            x: &self.x[..full],
            y: &self.y[..full],
            z: &self.z[..full],
            u: &self.u[..full],
            v: &self.v[..full],
        };
        if !cols.lane_sums([a, b, c], th2, bound, &mut cost, &mut cnt) {
            return None;
        }
        let mut total = cost.iter().sum::<f64>();
        let mut inl = cnt.iter().sum::<f64>();
        for i in full..n {
            let (e, k) = lane(i);
            total += e;
            inl += k;
        }
        (total <= bound).then_some(Score {
            cost: total,
            inliers: inl as usize,
        })
    }
    fn inliers(&self, p: &Pose, th2: f64) -> Vec<bool> {
        let [a, b, c] = self.projection(p);
        (0..self.x.len())
            .map(|i| {
                let (x, y, z) = (self.x[i], self.y[i], self.z[i]);
                let w = c[0] * x + c[1] * y + c[2] * z + c[3];
                let du = (a[0] * x + a[1] * y + a[2] * z + a[3]) / w - self.u[i];
                let dv = (b[0] * x + b[1] * y + b[2] * z + b[3]) / w - self.v[i];
                w > 0.0 && du * du + dv * dv < th2
            })
            .collect()
    }
    fn refit(&self, p: &Pose, idx: &[usize], is_final: bool) -> Option<Pose> {
        // Local optimisation runs on at most LO_MAX_POINTS evenly spread inliers; the
        // final refinement uses all of them.
        let sub: Vec<usize>;
        let idx = if !is_final && idx.len() > LO_MAX_POINTS {
            let step = idx.len() as f64 / LO_MAX_POINTS as f64;
            sub = (0..LO_MAX_POINTS)
                .map(|k| idx[(k as f64 * step) as usize])
                .collect();
            &sub[..]
        } else {
            idx
        };
        let q = lm_unchecked(
            &self.cam,
            &self.px,
            &self.pw,
            Some(idx),
            p,
            self.lm_iterations,
        );
        (q.is_finite() && self.in_front(&q)).then_some(q)
    }
}

/// The 8 corners of the axis-aligned bounding box of `points` (not empty).
fn box_corners(points: &[DVec3]) -> [DVec3; 8] {
    let lo = points.iter().copied().fold(DVec3::INFINITY, DVec3::min);
    let hi = points.iter().copied().fold(DVec3::NEG_INFINITY, DVec3::max);
    std::array::from_fn(|k| {
        DVec3::new(
            if k & 1 == 0 { lo.x } else { hi.x },
            if k & 2 == 0 { lo.y } else { hi.y },
            if k & 4 == 0 { lo.z } else { hi.z },
        )
    })
}

/// Robust pose from 2D–3D correspondences (pixels, model mm). Deterministic for a given
/// seed. Errors: mismatched lengths, fewer points than the sample, non-finite values,
/// invalid options, or no model with `min_inliers` inliers (e.g. degenerate data).
pub fn pnp_ransac(
    camera: &Camera,
    points_2d: &[DVec2],
    points_3d: &[DVec3],
    opts: &PnpRansacOptions,
) -> Result<RansacResult<Pose>> {
    check_len("points_2d vs points_3d", points_2d.len(), points_3d.len())?;
    let sample = match opts.solver {
        MinimalSolver::Epnp(n) => n,
        MinimalSolver::P3p => 4,
    };
    if sample < 4 {
        return Err(GeomError::InvalidOption(
            "EPnP sample size must be at least 4",
        ));
    }
    if points_3d.len() < sample {
        return Err(GeomError::NotEnoughPoints {
            needed: sample,
            got: points_3d.len(),
        });
    }
    check_finite2("points_2d", points_2d)?;
    check_finite3("points_3d", points_3d)?;
    camera.check()?;
    if let PnpRefit::ObjectSpace { factor } = opts.refit {
        if !(factor.is_finite() && factor > 0.0) {
            return Err(GeomError::InvalidOption(
                "the object-space refit factor must be positive",
            ));
        }
    }
    let norm: Vec<DVec2> = points_2d.iter().map(|p| camera.normalize(*p)).collect();
    check_normalized(&norm)?;
    let est = estimator(camera, points_2d, points_3d, norm, opts, sample);
    let ro = RansacOptions {
        threshold: opts.threshold,
        confidence: opts.confidence,
        max_iterations: opts.max_iterations,
        min_inliers: opts.min_inliers.max(sample),
        seed: opts.seed,
        ..Default::default()
    };
    let mut r = consensus(&est, &ro)?;
    if !(r.model.is_finite() && crate::error::is_rotation(&r.model.r, 1e-6)) {
        return Err(GeomError::Degenerate("PnP-RANSAC: no valid pose"));
    }
    if let PnpRefit::ObjectSpace { factor } = opts.refit {
        let f = 0.5 * (camera.fx + camera.fy);
        let os = ObjectSpaceOptions {
            threshold: factor * opts.threshold * r.model.t.z / f,
            rounds: 5,
            iterations: est.lm_iterations.max(10),
            min_inliers: ro.min_inliers,
        };
        // The consensus pose is a checked rotation in front of the camera (above), and the
        // threshold is positive: `factor` was checked before RANSAC ran. One that overflows
        // to infinity keeps the consensus pose.
        let fit = os
            .threshold
            .is_finite()
            .then(|| refine_normalized(&est.norm, &est.pw, r.model, &os).ok())
            .flatten();
        if let Some(fit) = fit {
            if est.in_front(&fit.pose) {
                r.model = fit.pose;
                r.inlier_mask = est.inliers(&fit.pose, opts.threshold * opts.threshold);
                r.num_inliers = r.inlier_mask.iter().filter(|&&b| b).count();
            }
        }
    }
    Ok(r)
}

fn estimator(
    camera: &Camera,
    points_2d: &[DVec2],
    points_3d: &[DVec3],
    norm: Vec<DVec2>,
    opts: &PnpRansacOptions,
    sample: usize,
) -> PnpEstimator {
    PnpEstimator {
        cam: *camera,
        x: points_3d.iter().map(|p| p.x).collect(),
        y: points_3d.iter().map(|p| p.y).collect(),
        z: points_3d.iter().map(|p| p.z).collect(),
        u: points_2d.iter().map(|p| p.x).collect(),
        v: points_2d.iter().map(|p| p.y).collect(),
        corners: box_corners(points_3d),
        pw: points_3d.to_vec(),
        px: points_2d.to_vec(),
        norm,
        sample,
        solver: opts.solver,
        lm_iterations: opts.lm_iterations.max(1),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ransac::Score;
    use glam::DMat3;
    use rand::{Rng, SeedableRng};

    /// `PnpEstimator` with the trait's plain `score_bounded` (full sums, no early exit).
    struct Unbounded<'a>(&'a PnpEstimator);
    impl Estimator for Unbounded<'_> {
        type Model = Pose;
        fn sample_size(&self) -> usize {
            self.0.sample_size()
        }
        fn num_points(&self) -> usize {
            self.0.num_points()
        }
        fn estimate(&self, s: &[usize]) -> Vec<Pose> {
            self.0.estimate(s)
        }
        fn score(&self, p: &Pose, th2: f64) -> Score {
            self.0.score(p, th2)
        }
        fn inliers(&self, p: &Pose, th2: f64) -> Vec<bool> {
            self.0.inliers(p, th2)
        }
        fn refit(&self, p: &Pose, idx: &[usize], is_final: bool) -> Option<Pose> {
            self.0.refit(p, idx, is_final)
        }
    }

    /// 1,003 correspondences of a pose, 60 % outliers, pixel noise.
    fn problem(seed: u64) -> (Camera, PnpEstimator, Pose) {
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let cam = Camera::new(572.4, 573.6, 325.3, 242.0);
        let rot = DMat3::from_euler(glam::EulerRot::XYZ, 0.4, -0.7, 1.1);
        let truth = Pose::new(rot, DVec3::new(30.0, -20.0, 700.0));
        let (mut p2, mut p3) = (Vec::new(), Vec::new());
        for i in 0..1003 {
            let x = DVec3::new(
                r.random_range(-50.0..50.0),
                r.random_range(-50.0..50.0),
                r.random_range(-50.0..50.0),
            );
            let c = truth.transform_point(x);
            let mut uv = DVec2::new(cam.fx * c.x / c.z + cam.cx, cam.fy * c.y / c.z + cam.cy);
            uv += DVec2::new(r.random_range(-1.0..1.0), r.random_range(-1.0..1.0));
            if i % 5 < 3 {
                uv = DVec2::new(r.random_range(250.0..400.0), r.random_range(170.0..320.0));
            }
            p2.push(uv);
            p3.push(x);
        }
        let opts = PnpRansacOptions::default();
        let norm = p2.iter().map(|p| cam.normalize(*p)).collect();
        let est = estimator(&cam, &p2, &p3, norm, &opts, 4);
        (cam, est, truth)
    }

    #[test]
    fn wide_lane_sums_equal_the_baseline_build_bit_for_bit() {
        // `lane_sums` runs the AVX-512 / AVX2 build where the CPU has it; called from here,
        // `lane_sums_portable` is the baseline (SSE2) build of the same code.
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for chunks in [1usize, 7, 32, 33, 125] {
            let n = chunks * L;
            let mut col =
                |lo: f64, hi: f64| -> Vec<f64> { (0..n).map(|_| r.random_range(lo..hi)).collect() };
            let (x, y, z) = (col(-60.0, 60.0), col(-60.0, 60.0), col(-60.0, 60.0));
            let (u, v) = (col(0.0, 640.0), col(0.0, 480.0));
            let cols = Columns {
                x: &x,
                y: &y,
                z: &z,
                u: &u,
                v: &v,
            };
            let proj: [[f64; 4]; 3] = std::array::from_fn(|i| {
                std::array::from_fn(|j| {
                    if i == 2 && j == 3 {
                        r.random_range(-30.0..700.0)
                    } else {
                        r.random_range(-600.0..600.0)
                    }
                })
            });
            for (th2, bound) in [(64.0, f64::INFINITY), (400.0, 1e4), (1e9, 1e6)] {
                let (mut c1, mut k1) = ([0.0; L], [0.0; L]);
                let (mut c2, mut k2) = ([0.0; L], [0.0; L]);
                let a = cols.lane_sums(proj, th2, bound, &mut c1, &mut k1);
                let b = cols.lane_sums_portable(proj, th2, bound, &mut c2, &mut k2);
                assert_eq!(a, b, "{n} points, th2 {th2}: early exit differs");
                let bits = |s: &[f64; L]| s.map(f64::to_bits);
                assert_eq!(bits(&c1), bits(&c2), "{n} points, th2 {th2}: costs differ");
                assert_eq!(bits(&k1), bits(&k2), "{n} points, th2 {th2}: counts differ");
            }
        }
    }

    #[test]
    fn bounded_scores_are_the_scores_or_none_above_the_bound() {
        let (_, est, truth) = problem(3);
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let th2 = 64.0;
        for _ in 0..200 {
            let d = DMat3::from_euler(
                glam::EulerRot::XYZ,
                r.random_range(-0.1..0.1),
                r.random_range(-0.1..0.1),
                r.random_range(-0.1..0.1),
            );
            let p = Pose::new(
                d * truth.r,
                truth.t + DVec3::new(0.0, 0.0, r.random_range(-40.0..40.0)),
            );
            let full = est.score(&p, th2);
            let bound = full.cost * r.random_range(0.3..1.7);
            match est.score_bounded(&p, th2, bound) {
                Some(s) => assert_eq!(s, full, "bounded score differs"),
                None => assert!(full.cost > bound, "{} <= bound {bound} refused", full.cost),
            }
            assert_eq!(est.score_bounded(&p, th2, full.cost), Some(full));
        }
    }

    #[test]
    fn bounded_scoring_picks_the_same_model() {
        for seed in 0..4 {
            let (_, est, truth) = problem(seed);
            let ro = RansacOptions {
                threshold: 8.0,
                seed,
                ..Default::default()
            };
            let a = consensus(&est, &ro).unwrap();
            let b = consensus(&Unbounded(&est), &ro).unwrap();
            assert_eq!(a.model, b.model, "seed {seed}");
            assert_eq!(a.inlier_mask, b.inlier_mask);
            assert_eq!(a.iterations, b.iterations);
            assert!(
                (a.model.t - truth.t).length() < 20.0,
                "seed {seed}: {:?}",
                a.model.t
            );
        }
    }
}
