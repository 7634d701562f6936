//! PnP refinement in object space, for correspondences whose error is in the 3D points.
//!
//! CENet's correspondences (paper, "Inference with the Correspondence Estimation Network")
//! pair exact pixel centres with predicted model points: the noise is in the 3D side. The
//! reprojection error then measures each point's noise divided by its depth, so a pose farther
//! from the camera shrinks every residual, and both RANSAC's pixel threshold and the
//! least-squares refit favour it (errors in the regressor: the fitted scale `f / z` is diluted
//! by the points' noise, `z` comes out too large). Measured on 600 points of a 150 mm box at
//! 0.7–1.1 m with 30 % outliers and isotropic noise of σ = 5 / 10 / 20 mm on the model points:
//! median `t_z` ratio 1.03 / 1.10 / 1.31 after [`crate::pnp_ransac`] (see the test below).
//!
//! The object-space residual of a correspondence is the offset, in mm, between the camera-frame
//! point `c = R m + t` and the pixel's line of sight on the plane of the point's depth:
//! `e = (x c_z − c_x, y c_z − c_y)` with `(x, y)` the pixel's normalised coordinates (the
//! reprojection error times `c_z / f`; Lu, Hager and Mjolsness's object-space collinearity
//! error measured on that plane). It is linear in the point's noise and does not shrink with
//! depth, so neither the inlier test nor the fit prefers a farther pose.
use crate::camera::Camera;
use crate::error::{check_finite2, check_finite3, check_init_pose, check_len, GeomError, Result};
use crate::lm::{lm_loop, Acc, NormalEquations};
use crate::pose::Pose;
use glam::{DVec2, DVec3};

/// Options of [`refine_pnp_object_space`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectSpaceOptions {
    /// Inlier threshold on the object-space residual (mm).
    pub threshold: f64,
    /// Rounds of (choose inliers, refit); stops early once the inliers stop changing.
    pub rounds: usize,
    /// Levenberg–Marquardt iterations per round.
    pub iterations: usize,
    /// Fewer inliers than this (at least 3) is an error.
    pub min_inliers: usize,
}

/// A pose refined by [`refine_pnp_object_space`] and its object-space inliers.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpaceFit {
    /// The refined pose.
    pub pose: Pose,
    /// Object-space inliers at `pose`.
    pub inlier_mask: Vec<bool>,
    /// Their number.
    pub num_inliers: usize,
}

/// Object-space residual of `m` at pose `p` for the normalised pixel `n`; `None` behind the
/// camera.
#[inline]
fn residual(p: &Pose, n: DVec2, m: DVec3) -> Option<(DVec3, DVec2)> {
    let c = p.transform_point(m);
    (c.z > 0.0).then(|| (c, DVec2::new(n.x * c.z - c.x, n.y * c.z - c.y)))
}

fn normal_equations(
    p: &Pose,
    norm: &[DVec2],
    pw: &[DVec3],
    idx: &[usize],
    jac: bool,
) -> NormalEquations {
    let mut acc = Acc::ZERO;
    for &i in idx {
        let Some((c, r)) = residual(p, norm[i], pw[i]) else {
            acc.cost += 1e12;
            continue;
        };
        acc.cost += r.length_squared();
        if jac {
            // de/dc rows, and dc/dω = −[c]×, dc/dδ = I  →  row = [c × d, d].
            let du = DVec3::new(-1.0, 0.0, norm[i].x);
            let dv = DVec3::new(0.0, -1.0, norm[i].y);
            let (wu, wv) = (c.cross(du), c.cross(dv));
            acc.push_rows(
                &[wu.x, wu.y, wu.z, du.x, du.y, du.z],
                r.x,
                &[wv.x, wv.y, wv.z, dv.x, dv.y, dv.z],
                r.y,
            );
        }
    }
    acc.normal_equations()
}

/// The correspondences whose object-space residual at `p` is below `threshold` (mm).
fn inliers(p: &Pose, norm: &[DVec2], pw: &[DVec3], threshold: f64) -> Vec<bool> {
    let th2 = threshold * threshold;
    norm.iter()
        .zip(pw)
        .map(|(&n, &m)| residual(p, n, m).is_some_and(|(_, r)| r.length_squared() < th2))
        .collect()
}

/// Refines `init` by minimising the object-space residuals (module docs) of its inliers,
/// re-choosing the inliers (residual below `opts.threshold` mm, point in front of the camera)
/// at each round's pose. Errors: mismatched lengths, non-finite values, an invalid camera,
/// initial pose or option, or fewer than `opts.min_inliers` inliers in a round.
pub fn refine_pnp_object_space(
    camera: &Camera,
    points_2d: &[DVec2],
    points_3d: &[DVec3],
    init: &Pose,
    opts: &ObjectSpaceOptions,
) -> Result<ObjectSpaceFit> {
    check_len("points_2d vs points_3d", points_2d.len(), points_3d.len())?;
    check_finite2("points_2d", points_2d)?;
    check_finite3("points_3d", points_3d)?;
    camera.check()?;
    if !(opts.threshold.is_finite() && opts.threshold > 0.0) {
        return Err(GeomError::InvalidOption(
            "the object-space threshold must be a positive number of mm",
        ));
    }
    let pose = check_init_pose(init)?;
    let norm: Vec<DVec2> = points_2d.iter().map(|&p| camera.normalize(p)).collect();
    refine_normalized(&norm, points_3d, pose, opts)
}

/// [`refine_pnp_object_space`] on checked input: normalised pixels `norm`, model points `pw`,
/// a valid initial pose and a positive finite threshold (`pnp_ransac` has all of them).
pub(crate) fn refine_normalized(
    norm: &[DVec2],
    pw: &[DVec3],
    mut pose: Pose,
    opts: &ObjectSpaceOptions,
) -> Result<ObjectSpaceFit> {
    let min_inliers = opts.min_inliers.max(3);
    let mut mask = inliers(&pose, norm, pw, opts.threshold);
    for _ in 0..opts.rounds.max(1) {
        let idx: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
        if idx.len() < min_inliers {
            return Err(GeomError::NotEnoughInliers {
                needed: min_inliers,
                best: idx.len(),
            });
        }
        let next = lm_loop(&pose, opts.iterations.max(1), |p, jac| {
            normal_equations(p, norm, pw, &idx, jac)
        });
        if !(next.is_finite() && crate::error::is_rotation(&next.r, 1e-6)) {
            return Err(GeomError::NoConvergence("object-space Levenberg–Marquardt"));
        }
        pose = next;
        let m = inliers(&pose, norm, pw, opts.threshold);
        let same = m == mask;
        mask = m;
        if same {
            break;
        }
    }
    let num_inliers = mask.iter().filter(|&&b| b).count();
    if num_inliers < min_inliers {
        return Err(GeomError::NotEnoughInliers {
            needed: min_inliers,
            best: num_inliers,
        });
    }
    Ok(ObjectSpaceFit {
        pose,
        inlier_mask: mask,
        num_inliers,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_between;
    use crate::{pnp_ransac, PnpRansacOptions, PnpRefit};
    use glam::DMat3;
    use rand::{Rng, SeedableRng};

    /// A standard normal sample (Box–Muller).
    fn gauss(rng: &mut impl Rng) -> f64 {
        let (a, b): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }

    /// `n` correspondences of points in a 150 × 100 × 80 mm box at `pose`: exact pixels, the
    /// model points with isotropic Gaussian noise `sigma` (mm), a fraction `outliers` replaced
    /// by uniform points of the box.
    fn scene(
        rng: &mut impl Rng,
        cam: &Camera,
        pose: &Pose,
        n: usize,
        sigma: f64,
        outliers: f64,
    ) -> (Vec<DVec2>, Vec<DVec3>) {
        let boxed = |rng: &mut dyn rand::RngCore| {
            DVec3::new(
                rng.random_range(-75.0..75.0),
                rng.random_range(-50.0..50.0),
                rng.random_range(-40.0..40.0),
            )
        };
        (0..n)
            .map(|_| {
                let m = boxed(rng);
                let uv = cam.project(pose.transform_point(m));
                let noisy = if rng.random::<f64>() < outliers {
                    boxed(rng)
                } else {
                    m + sigma * DVec3::new(gauss(rng), gauss(rng), gauss(rng))
                };
                (uv, noisy)
            })
            .unzip()
    }

    fn random_pose(rng: &mut impl Rng) -> Pose {
        let axis = DVec3::new(gauss(rng), gauss(rng), gauss(rng)).normalize();
        Pose::new(
            DMat3::from_axis_angle(axis, rng.random_range(0.0..3.0)),
            DVec3::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
                rng.random_range(700.0..1100.0),
            ),
        )
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    /// With noise in the model points, PnP-RANSAC's depth comes out too large, and its
    /// object-space refit (`PnpRefit::ObjectSpace`, factor 2) removes at least two thirds of
    /// that bias (measured: 1.092 → 1.016).
    #[test]
    fn object_space_refit_removes_the_depth_bias_of_noisy_model_points() {
        let cam = Camera::lmo();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut ransac, mut refit) = (Vec::new(), Vec::new());
        let refit_opts = PnpRansacOptions {
            refit: PnpRefit::ObjectSpace { factor: 2.0 },
            ..Default::default()
        };
        for _ in 0..30 {
            let gt = random_pose(&mut rng);
            let (p2, p3) = scene(&mut rng, &cam, &gt, 500, 10.0, 0.3);
            let r = pnp_ransac(&cam, &p2, &p3, &PnpRansacOptions::default()).unwrap();
            let f = pnp_ransac(&cam, &p2, &p3, &refit_opts).unwrap();
            // The result's inliers are the reprojection inliers of its pose.
            assert_eq!(f.num_inliers, f.inlier_mask.iter().filter(|&&b| b).count());
            assert!(f.num_inliers >= 6);
            ransac.push(r.model.t.z / gt.t.z);
            refit.push(f.model.t.z / gt.t.z);
        }
        let (a, b) = (median(ransac), median(refit));
        eprintln!("median t_z ratio: PnP-RANSAC {a:.4}, with the object-space refit {b:.4}");
        assert!(a > 1.03, "the bias this refit is for: {a}");
        assert!(
            (b - 1.0).abs() < (a - 1.0) / 3.0,
            "the refit leaves more than a third of the bias: {b} against {a}"
        );
        let bad = PnpRansacOptions {
            refit: PnpRefit::ObjectSpace { factor: 0.0 },
            ..Default::default()
        };
        let gt = random_pose(&mut rng);
        let (p2, p3) = scene(&mut rng, &cam, &gt, 50, 0.0, 0.0);
        assert!(matches!(
            pnp_ransac(&cam, &p2, &p3, &bad),
            Err(GeomError::InvalidOption(_))
        ));
    }

    #[test]
    fn object_space_refit_converges_to_the_exact_pose() {
        let cam = Camera::lmo();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let gt = random_pose(&mut rng);
        let (p2, p3) = scene(&mut rng, &cam, &gt, 200, 0.0, 0.0);
        let init = Pose::new(
            DMat3::from_rotation_y(0.05) * gt.r,
            gt.t + DVec3::new(5.0, -4.0, 40.0),
        );
        let opts = ObjectSpaceOptions {
            threshold: 100.0,
            rounds: 3,
            iterations: 50,
            min_inliers: 6,
        };
        let f = refine_pnp_object_space(&cam, &p2, &p3, &init, &opts).unwrap();
        assert!(rotation_angle_between(&f.pose.r, &gt.r) < 1e-8);
        assert!((f.pose.t - gt.t).length() < 1e-5, "{:?}", f.pose.t - gt.t);
        assert_eq!(f.num_inliers, 200);
    }

    #[test]
    fn object_space_refit_rejects_bad_input() {
        let cam = Camera::lmo();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let gt = random_pose(&mut rng);
        let (p2, p3) = scene(&mut rng, &cam, &gt, 20, 0.0, 0.0);
        let opts = ObjectSpaceOptions {
            threshold: 10.0,
            rounds: 3,
            iterations: 10,
            min_inliers: 6,
        };
        let ok = |p2: &[DVec2], p3: &[DVec3], o: &ObjectSpaceOptions| {
            refine_pnp_object_space(&cam, p2, p3, &gt, o)
        };
        assert!(ok(&p2, &p3, &opts).is_ok());
        assert!(matches!(
            ok(&p2[..5], &p3, &opts),
            Err(GeomError::LengthMismatch { .. })
        ));
        let mut nan = p3.clone();
        nan[3].y = f64::NAN;
        assert!(matches!(ok(&p2, &nan, &opts), Err(GeomError::NonFinite(_))));
        for threshold in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let o = ObjectSpaceOptions { threshold, ..opts };
            assert!(matches!(ok(&p2, &p3, &o), Err(GeomError::InvalidOption(_))));
        }
        // Too few points within the threshold.
        let o = ObjectSpaceOptions {
            min_inliers: 21,
            ..opts
        };
        assert!(matches!(
            ok(&p2, &p3, &o),
            Err(GeomError::NotEnoughInliers {
                needed: 21,
                best: 20
            })
        ));
        // Everything behind the camera.
        let behind = Pose::new(gt.r, -gt.t);
        assert!(matches!(
            refine_pnp_object_space(&cam, &p2, &p3, &behind, &opts),
            Err(GeomError::NotEnoughInliers { best: 0, .. })
        ));
    }
}
