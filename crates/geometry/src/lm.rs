//! Levenberg–Marquardt refinement of the reprojection error (pose in SE(3), left
//! perturbation `exp(ω)·(R, t) + δ` in the camera frame).
use crate::camera::Camera;
use crate::error::{
    check_finite2, check_finite3, check_init_pose, check_len, is_rotation, GeomError, Result,
};
use crate::pose::{exp_so3, Pose};
use glam::{DVec2, DVec3};
use nalgebra::{SMatrix, SVector};
use rayon::prelude::*;

/// Accumulated cost `Σ|r|²`, upper triangle of `JᵀJ` and `Jᵀr`.
#[derive(Clone, Copy)]
pub(crate) struct Acc {
    pub(crate) cost: f64,
    h: [f64; 21],
    g: [f64; 6],
}

impl Acc {
    pub(crate) const ZERO: Acc = Acc {
        cost: 0.0,
        h: [0.0; 21],
        g: [0.0; 6],
    };

    pub(crate) fn add(mut self, o: Acc) -> Acc {
        self.cost += o.cost;
        self.h.iter_mut().zip(o.h).for_each(|(a, b)| *a += b);
        self.g.iter_mut().zip(o.g).for_each(|(a, b)| *a += b);
        self
    }

    /// Adds a 2-vector residual `(ru, rv)` with Jacobian rows `ju`, `jv` to `JᵀJ` and `Jᵀr`
    /// (not to the cost).
    pub(crate) fn push_rows(&mut self, ju: &[f64; 6], ru: f64, jv: &[f64; 6], rv: f64) {
        let mut k = 0;
        for a in 0..6 {
            self.g[a] += ju[a] * ru + jv[a] * rv;
            for b in a..6 {
                self.h[k] += ju[a] * ju[b] + jv[a] * jv[b];
                k += 1;
            }
        }
    }

    pub(crate) fn normal_equations(&self) -> NormalEquations {
        let mut h = SMatrix::<f64, 6, 6>::zeros();
        let mut k = 0;
        for a in 0..6 {
            for b in a..6 {
                h[(a, b)] = self.h[k];
                h[(b, a)] = self.h[k];
                k += 1;
            }
        }
        (self.cost, h, SVector::<f64, 6>::from_column_slice(&self.g))
    }
}

fn accumulate(
    cam: &Camera,
    p: &Pose,
    uv: &[DVec2],
    pw: &[DVec3],
    ids: impl Iterator<Item = usize>,
    with_jac: bool,
) -> Acc {
    let mut acc = Acc::ZERO;
    for i in ids {
        let xc = p.transform_point(pw[i]);
        if xc.z <= 1e-9 {
            acc.cost += 1e12;
            continue;
        }
        let iz = 1.0 / xc.z;
        let r = cam.project(xc) - uv[i];
        acc.cost += r.length_squared();
        if with_jac {
            // d(u,v)/dXc, and dXc/dω = −[Xc]×, dXc/dδ = I  →  row = [Xc × d, d].
            let du = DVec3::new(
                cam.fx * iz,
                cam.skew * iz,
                -(cam.fx * xc.x + cam.skew * xc.y) * iz * iz,
            );
            let dv = DVec3::new(0.0, cam.fy * iz, -cam.fy * xc.y * iz * iz);
            let wu = xc.cross(du);
            let wv = xc.cross(dv);
            acc.push_rows(
                &[wu.x, wu.y, wu.z, du.x, du.y, du.z],
                r.x,
                &[wv.x, wv.y, wv.z, dv.x, dv.y, dv.z],
                r.y,
            );
        }
    }
    acc
}

/// Chunk size above which the accumulation runs in parallel (rayon). The per-chunk sums
/// are added in chunk order, so the result does not depend on the thread count.
const PAR_CHUNK: usize = 2048;

fn cost_and_normal_eq(
    cam: &Camera,
    p: &Pose,
    uv: &[DVec2],
    pw: &[DVec3],
    idx: Option<&[usize]>,
    with_jac: bool,
) -> NormalEquations {
    let acc = match idx {
        Some(ix) if ix.len() > PAR_CHUNK => ix
            .par_chunks(PAR_CHUNK)
            .map(|c| accumulate(cam, p, uv, pw, c.iter().copied(), with_jac))
            .collect::<Vec<_>>()
            .into_iter()
            .fold(Acc::ZERO, Acc::add),
        Some(ix) => accumulate(cam, p, uv, pw, ix.iter().copied(), with_jac),
        None if pw.len() > PAR_CHUNK => (0..pw.len().div_ceil(PAR_CHUNK))
            .into_par_iter()
            .map(|c| {
                accumulate(
                    cam,
                    p,
                    uv,
                    pw,
                    c * PAR_CHUNK..((c + 1) * PAR_CHUNK).min(pw.len()),
                    with_jac,
                )
            })
            .collect::<Vec<_>>()
            .into_iter()
            .fold(Acc::ZERO, Acc::add),
        None => accumulate(cam, p, uv, pw, 0..pw.len(), with_jac),
    };
    acc.normal_equations()
}

/// Minimises `Σ |project(R X_i + t) − x_i|²` over the pose, from `init`, by
/// Levenberg–Marquardt (at most `max_iterations`, stopping on a relative decrease below
/// 1e-10). `indices` restricts the sum to a subset (e.g. RANSAC inliers).
pub fn refine_pnp_lm(
    camera: &Camera,
    points_2d: &[DVec2],
    points_3d: &[DVec3],
    indices: Option<&[usize]>,
    init: &Pose,
    max_iterations: usize,
) -> Result<Pose> {
    check_len("points_2d vs points_3d", points_2d.len(), points_3d.len())?;
    check_finite2("points_2d", points_2d)?;
    check_finite3("points_3d", points_3d)?;
    if let Some(ix) = indices {
        if ix.iter().any(|&i| i >= points_3d.len()) {
            return Err(GeomError::InvalidOption("index out of range"));
        }
    }
    let n = indices.map_or(points_3d.len(), |i| i.len());
    if n < 3 {
        return Err(GeomError::NotEnoughPoints { needed: 3, got: n });
    }
    camera.check()?;
    let init = check_init_pose(init)?;
    let pose = lm_unchecked(camera, points_2d, points_3d, indices, &init, max_iterations);
    if !(pose.is_finite() && is_rotation(&pose.r, 1e-6)) {
        return Err(GeomError::NoConvergence("Levenberg–Marquardt"));
    }
    Ok(pose)
}

/// Hard cap on Levenberg–Marquardt iterations, whatever the caller asks for.
pub(crate) const MAX_LM_ITERATIONS: usize = 1000;

pub(crate) fn lm_unchecked(
    cam: &Camera,
    uv: &[DVec2],
    pw: &[DVec3],
    idx: Option<&[usize]>,
    init: &Pose,
    max_iterations: usize,
) -> Pose {
    lm_loop(init, max_iterations, |p, with_jac| {
        cost_and_normal_eq(cam, p, uv, pw, idx, with_jac)
    })
}

/// The normal equations of a least-squares cost at a pose: `(Σ|r|², JᵀJ, Jᵀr)` for the
/// left perturbation `exp(ω)·(R, t) + δ`, parameters `(ω, δ)`.
pub(crate) type NormalEquations = (f64, SMatrix<f64, 6, 6>, SVector<f64, 6>);

/// Levenberg–Marquardt over SE(3) on any cost given by its normal equations (`with_jac`
/// false: only the cost is needed), from `init`, at most `max_iterations` (capped at
/// [`MAX_LM_ITERATIONS`]), stopping on a relative decrease below 1e-10.
pub(crate) fn lm_loop(
    init: &Pose,
    max_iterations: usize,
    normal_equations: impl Fn(&Pose, bool) -> NormalEquations,
) -> Pose {
    let mut pose = *init;
    let mut lambda = 1e-4;
    let (mut cost, mut h, mut g) = normal_equations(&pose, true);
    for _ in 0..max_iterations.min(MAX_LM_ITERATIONS) {
        let mut a = h;
        for d in 0..6 {
            a[(d, d)] += lambda * h[(d, d)].max(1e-9);
        }
        let Some(ch) = a.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
            continue;
        };
        let dx = -ch.solve(&g);
        let w = DVec3::new(dx[0], dx[1], dx[2]);
        let dt = DVec3::new(dx[3], dx[4], dx[5]);
        let er = exp_so3(w);
        let cand = Pose::new(
            crate::pose::nearest_rotation(&(er * pose.r)),
            er * pose.t + dt,
        );
        let c2 = if cand.is_finite() {
            normal_equations(&cand, false).0
        } else {
            f64::NAN
        };
        if c2.is_finite() && c2 < cost {
            let rel = (cost - c2) / cost.max(1e-300);
            pose = cand;
            (cost, h, g) = normal_equations(&pose, true);
            lambda = (lambda * 0.1).max(1e-12);
            if rel < 1e-10 {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                break;
            }
        }
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_between;
    use glam::DMat3;

    #[test]
    fn lm_converges_from_perturbation() {
        let cam = Camera::lmo();
        let gt = Pose::new(
            DMat3::from_euler(glam::EulerRot::XYZ, 0.2, 0.5, -0.3),
            DVec3::new(-10.0, 25.0, 900.0),
        );
        let pw: Vec<DVec3> = (0..100)
            .map(|i| {
                let f = i as f64;
                DVec3::new(
                    (f * 1.1).sin() * 60.0,
                    (f * 0.3).cos() * 40.0,
                    (f * 1.9).sin() * 35.0,
                )
            })
            .collect();
        let uv: Vec<DVec2> = pw
            .iter()
            .map(|p| cam.project(gt.transform_point(*p)))
            .collect();
        let init = Pose::new(
            DMat3::from_rotation_y(0.08) * gt.r,
            gt.t + DVec3::new(8.0, -5.0, 30.0),
        );
        let p = refine_pnp_lm(&cam, &uv, &pw, None, &init, 50).unwrap();
        assert!(rotation_angle_between(&p.r, &gt.r) < 1e-8);
        assert!((p.t - gt.t).length() < 1e-5);
        assert!(refine_pnp_lm(&cam, &uv, &pw, Some(&[0, 1]), &init, 5).is_err());
        assert!(refine_pnp_lm(&cam, &uv, &pw, Some(&[0, 1, 1000]), &init, 5).is_err());
    }
}
