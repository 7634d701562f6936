//! EPnP (Lepetit, Moreno-Noguer, Fua: "EPnP: An Accurate O(n) Solution to the PnP
//! Problem", IJCV 2009), with the paper's Gauss–Newton refinement of the control-point
//! coefficients β (section 3.4) and selection of the best of the N = 1, 2, 3 solutions
//! by reprojection error.
use crate::camera::Camera;
use crate::error::{check_finite2, check_finite3, check_len, GeomError, Result};
use crate::kabsch::kabsch;
use crate::linalg::{symmetric_eigen12, symmetric_eigen3};
use crate::pose::Pose;
use glam::{DMat3, DVec2, DVec3};
use nalgebra::{DMatrix, DVector, SMatrix, SVector};

type M12 = SMatrix<f64, 12, 12>;

/// EPnP on ≥ 4 correspondences between pixels `points_2d` and model points `points_3d`.
/// Returns the pose with `points_2d ≈ project(R X + t)`. Errors on mismatched lengths,
/// fewer than 4 points, non-finite values or coincident / collinear model points.
pub fn epnp(camera: &Camera, points_2d: &[DVec2], points_3d: &[DVec3]) -> Result<Pose> {
    check_len("points_2d vs points_3d", points_2d.len(), points_3d.len())?;
    if points_3d.len() < 4 {
        return Err(GeomError::NotEnoughPoints {
            needed: 4,
            got: points_3d.len(),
        });
    }
    check_finite2("points_2d", points_2d)?;
    check_finite3("points_3d", points_3d)?;
    camera.check()?;
    let normalized: Vec<DVec2> = points_2d.iter().map(|p| camera.normalize(*p)).collect();
    crate::p3p::check_normalized(&normalized)?;
    epnp_normalized(&normalized, points_3d)
}

/// EPnP on normalised image coordinates (`K⁻¹ [u v 1]`), inputs assumed finite and ≥ 4.
pub(crate) fn epnp_normalized(uv: &[DVec2], pw: &[DVec3]) -> Result<Pose> {
    let n = pw.len();
    if n < 4 || uv.len() != n {
        return Err(GeomError::NotEnoughPoints { needed: 4, got: n });
    }
    // Control points: centroid plus principal directions (Lepetit's implementation).
    let c0 = pw.iter().copied().sum::<DVec3>() / n as f64;
    let mut cov = DMat3::ZERO;
    for p in pw {
        let d = *p - c0;
        cov += DMat3::from_cols(d * d.x, d * d.y, d * d.z);
    }
    let Some(eig) = symmetric_eigen3(&crate::pose::to_na(&cov)) else {
        return Err(GeomError::NoConvergence("EPnP: principal directions"));
    };
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let lmax = eig.eigenvalues[order[0]];
    if !(lmax > 1e-18) || !lmax.is_finite() {
        return Err(GeomError::Degenerate("all model points coincide"));
    }
    if !(eig.eigenvalues[order[1]] > 1e-10 * lmax) {
        return Err(GeomError::Degenerate("model points are collinear"));
    }
    let mut cw = [c0; 4];
    for k in 0..3 {
        let col = eig.eigenvectors.column(order[k]);
        let v = DVec3::new(col[0], col[1], col[2]);
        let lam = eig.eigenvalues[order[k]].max(1e-6 * lmax);
        cw[k + 1] = c0 + v * (lam / n as f64).sqrt();
    }
    let cc = DMat3::from_cols(cw[1] - c0, cw[2] - c0, cw[3] - c0);
    if !(cc.determinant().abs() > 0.0) {
        return Err(GeomError::Degenerate("EPnP: singular control points"));
    }
    let cci = cc.inverse();
    let alphas: Vec<[f64; 4]> = pw
        .iter()
        .map(|p| {
            let a = cci * (*p - c0);
            [1.0 - a.x - a.y - a.z, a.x, a.y, a.z]
        })
        .collect();

    // MᵀM, accumulated row pair by row pair.
    let mut mtm = [[0.0f64; 12]; 12];
    for (a, q) in alphas.iter().zip(uv) {
        let mut r1 = [0.0; 12];
        let mut r2 = [0.0; 12];
        for j in 0..4 {
            r1[3 * j] = a[j];
            r1[3 * j + 2] = -a[j] * q.x;
            r2[3 * j + 1] = a[j];
            r2[3 * j + 2] = -a[j] * q.y;
        }
        for i in 0..12 {
            if r1[i] != 0.0 {
                for k in i..12 {
                    mtm[i][k] += r1[i] * r1[k];
                }
            }
            if r2[i] != 0.0 {
                for k in i..12 {
                    mtm[i][k] += r2[i] * r2[k];
                }
            }
        }
    }
    let m = M12::from_fn(|i, k| if i <= k { mtm[i][k] } else { mtm[k][i] });
    if !m.iter().all(|v| v.is_finite()) {
        return Err(GeomError::NonFinite("EPnP system"));
    }
    let Some(eig) = symmetric_eigen12(&m) else {
        return Err(GeomError::NoConvergence("EPnP: null space of M"));
    };
    let mut idx: Vec<usize> = (0..12).collect();
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    // v[k]: eigenvector of the k-th smallest eigenvalue, as 4 control points.
    let v: [[DVec3; 4]; 4] = std::array::from_fn(|k| {
        let c = eig.eigenvectors.column(idx[k]);
        std::array::from_fn(|j| DVec3::new(c[3 * j], c[3 * j + 1], c[3 * j + 2]))
    });

    const PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];
    let mut l = SMatrix::<f64, 6, 10>::zeros();
    let mut rho = SVector::<f64, 6>::zeros();
    for (r, &(i, j)) in PAIRS.iter().enumerate() {
        let dv: [DVec3; 4] = std::array::from_fn(|k| v[k][i] - v[k][j]);
        let row = [
            dv[0].dot(dv[0]),
            2.0 * dv[0].dot(dv[1]),
            dv[1].dot(dv[1]),
            2.0 * dv[0].dot(dv[2]),
            2.0 * dv[1].dot(dv[2]),
            dv[2].dot(dv[2]),
            2.0 * dv[0].dot(dv[3]),
            2.0 * dv[1].dot(dv[3]),
            2.0 * dv[2].dot(dv[3]),
            dv[3].dot(dv[3]),
        ];
        for (c, x) in row.iter().enumerate() {
            l[(r, c)] = *x;
        }
        rho[r] = (cw[i] - cw[j]).length_squared();
    }

    let mut best: Option<(f64, Pose)> = None;
    for approx in 1..=3 {
        let Some(mut betas) = initial_betas(approx, &l, &rho) else {
            continue;
        };
        gauss_newton(&l, &rho, &mut betas);
        let Some(pose) = pose_from_betas(&betas, &v, &alphas, pw) else {
            continue;
        };
        let err = reprojection_error(&pose, uv, pw);
        if err.is_finite() && best.as_ref().is_none_or(|b| err < b.0) {
            best = Some((err, pose));
        }
    }
    best.map(|b| b.1)
        .filter(|p| p.is_finite() && crate::error::is_rotation(&p.r, 1e-9))
        .ok_or(GeomError::Degenerate("EPnP found no valid solution"))
}

/// Least squares `min |A x − b|` for a 6×C column-major system, by the normal equations
/// (C ≤ 5, well conditioned in practice; a tiny ridge guards rank deficiency).
fn lsq(a: &[f64], cols: usize, b: &SVector<f64, 6>) -> Option<Vec<f64>> {
    let mut ata = [[0.0f64; 5]; 5];
    let mut atb = [0.0f64; 5];
    for i in 0..cols {
        for j in i..cols {
            let s: f64 = (0..6).map(|r| a[i * 6 + r] * a[j * 6 + r]).sum();
            ata[i][j] = s;
            ata[j][i] = s;
        }
        atb[i] = (0..6).map(|r| a[i * 6 + r] * b[r]).sum();
    }
    let tr: f64 = (0..cols).map(|i| ata[i][i]).sum();
    let m = DMatrix::from_fn(cols, cols, |i, j| {
        ata[i][j] + if i == j { 1e-14 * tr } else { 0.0 }
    });
    let x = m
        .cholesky()?
        .solve(&DVector::from_column_slice(&atb[..cols]));
    x.iter()
        .all(|v| v.is_finite())
        .then(|| x.iter().copied().collect())
}

/// Initial β from the linearised distance constraints (Lepetit's approximations 1–3).
fn initial_betas(
    approx: usize,
    l: &SMatrix<f64, 6, 10>,
    rho: &SVector<f64, 6>,
) -> Option<[f64; 4]> {
    let pick = |cols: &[usize]| -> Vec<f64> {
        cols.iter()
            .flat_map(|&c| l.column(c).iter().copied().collect::<Vec<_>>())
            .collect()
    };
    match approx {
        1 => {
            let b = lsq(&pick(&[0, 1, 3, 6]), 4, rho)?;
            if b[0] < 0.0 {
                let b0 = (-b[0]).sqrt();
                (b0 > 0.0).then(|| [b0, -b[1] / b0, -b[2] / b0, -b[3] / b0])
            } else {
                let b0 = b[0].sqrt();
                (b0 > 0.0).then(|| [b0, b[1] / b0, b[2] / b0, b[3] / b0])
            }
        }
        2 => {
            let b = lsq(&pick(&[0, 1, 2]), 3, rho)?;
            let (mut b0, b1) = if b[0] < 0.0 {
                (
                    (-b[0]).sqrt(),
                    if b[2] < 0.0 { (-b[2]).sqrt() } else { 0.0 },
                )
            } else {
                (b[0].sqrt(), if b[2] > 0.0 { b[2].sqrt() } else { 0.0 })
            };
            if b[1] < 0.0 {
                b0 = -b0;
            }
            Some([b0, b1, 0.0, 0.0])
        }
        _ => {
            let b = lsq(&pick(&[0, 1, 2, 3, 4]), 5, rho)?;
            let (mut b0, b1) = if b[0] < 0.0 {
                (
                    (-b[0]).sqrt(),
                    if b[2] < 0.0 { (-b[2]).sqrt() } else { 0.0 },
                )
            } else {
                (b[0].sqrt(), if b[2] > 0.0 { b[2].sqrt() } else { 0.0 })
            };
            if b[1] < 0.0 {
                b0 = -b0;
            }
            if b0 == 0.0 {
                return None;
            }
            Some([b0, b1, b[3] / b0, 0.0])
        }
    }
}

/// Gauss–Newton on `Σ (|c_i(β) − c_j(β)|² − |c_i^w − c_j^w|²)²` (Lepetit 2009, eq. 15).
fn gauss_newton(l: &SMatrix<f64, 6, 10>, rho: &SVector<f64, 6>, b: &mut [f64; 4]) {
    for _ in 0..5 {
        let mut j = [0.0f64; 24];
        let mut r = SVector::<f64, 6>::zeros();
        for i in 0..6 {
            let lr: [f64; 10] = std::array::from_fn(|c| l[(i, c)]);
            j[i] = 2.0 * lr[0] * b[0] + lr[1] * b[1] + lr[3] * b[2] + lr[6] * b[3];
            j[6 + i] = lr[1] * b[0] + 2.0 * lr[2] * b[1] + lr[4] * b[2] + lr[7] * b[3];
            j[12 + i] = lr[3] * b[0] + lr[4] * b[1] + 2.0 * lr[5] * b[2] + lr[8] * b[3];
            j[18 + i] = lr[6] * b[0] + lr[7] * b[1] + lr[8] * b[2] + 2.0 * lr[9] * b[3];
            let f = lr[0] * b[0] * b[0]
                + lr[1] * b[0] * b[1]
                + lr[2] * b[1] * b[1]
                + lr[3] * b[0] * b[2]
                + lr[4] * b[1] * b[2]
                + lr[5] * b[2] * b[2]
                + lr[6] * b[0] * b[3]
                + lr[7] * b[1] * b[3]
                + lr[8] * b[2] * b[3]
                + lr[9] * b[3] * b[3];
            r[i] = rho[i] - f;
        }
        let Some(dx) = lsq(&j, 4, &r) else { return };
        for k in 0..4 {
            b[k] += dx[k];
        }
    }
}

fn pose_from_betas(
    b: &[f64; 4],
    v: &[[DVec3; 4]; 4],
    alphas: &[[f64; 4]],
    pw: &[DVec3],
) -> Option<Pose> {
    let mut ccs = [DVec3::ZERO; 4];
    for (k, vk) in v.iter().enumerate() {
        for j in 0..4 {
            ccs[j] += b[k] * vk[j];
        }
    }
    let mut pcs: Vec<DVec3> = alphas
        .iter()
        .map(|a| a[0] * ccs[0] + a[1] * ccs[1] + a[2] * ccs[2] + a[3] * ccs[3])
        .collect();
    let zsum: f64 = pcs.iter().map(|p| p.z.signum()).sum();
    if zsum < 0.0 {
        pcs.iter_mut().for_each(|p| *p = -*p);
    }
    let pose = kabsch(pw, &pcs).ok()?;
    pose.is_finite().then_some(pose)
}

/// Sum of reprojection distances in normalised coordinates.
fn reprojection_error(p: &Pose, uv: &[DVec2], pw: &[DVec3]) -> f64 {
    let mut e = 0.0;
    for (q, x) in uv.iter().zip(pw) {
        let c = p.transform_point(*x);
        if c.z <= 0.0 {
            return f64::INFINITY;
        }
        e += (DVec2::new(c.x / c.z, c.y / c.z) - *q).length();
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_between;

    fn setup(n: usize) -> (Camera, Pose, Vec<DVec3>, Vec<DVec2>) {
        let cam = Camera::lmo();
        let gt = Pose::new(
            DMat3::from_euler(glam::EulerRot::ZYX, 0.4, -0.9, 2.3),
            DVec3::new(30.0, -20.0, 800.0),
        );
        let pw: Vec<DVec3> = (0..n)
            .map(|i| {
                let f = i as f64 + 0.5;
                DVec3::new(
                    (f * 1.37).sin() * 50.0,
                    (f * 0.77).cos() * 40.0,
                    (f * 2.31).sin() * 30.0,
                )
            })
            .collect();
        let uv = pw
            .iter()
            .map(|p| cam.project(gt.transform_point(*p)))
            .collect();
        (cam, gt, pw, uv)
    }

    #[test]
    fn exact_data_is_recovered() {
        for n in [4, 5, 6, 10, 200] {
            let (cam, gt, pw, uv) = setup(n);
            let p = epnp(&cam, &uv, &pw).unwrap();
            let re = rotation_angle_between(&p.r, &gt.r).to_degrees();
            let te = (p.t - gt.t).length();
            assert!(re < 1e-3 && te < 1e-2, "n={n}: {re} deg, {te} mm");
        }
    }

    #[test]
    fn planar_points_work() {
        let (cam, gt, mut pw, _) = setup(30);
        pw.iter_mut().for_each(|p| p.z = 0.0);
        let uv: Vec<DVec2> = pw
            .iter()
            .map(|p| cam.project(gt.transform_point(*p)))
            .collect();
        let p = epnp(&cam, &uv, &pw).unwrap();
        assert!(rotation_angle_between(&p.r, &gt.r).to_degrees() < 0.5);
    }

    #[test]
    fn bad_input() {
        let (cam, _, pw, uv) = setup(10);
        assert!(matches!(
            epnp(&cam, &uv[..3], &pw[..3]),
            Err(GeomError::NotEnoughPoints { .. })
        ));
        assert!(matches!(
            epnp(&cam, &uv, &pw[..9]),
            Err(GeomError::LengthMismatch { .. })
        ));
        let mut bad = uv.clone();
        bad[2].x = f64::NAN;
        assert!(matches!(
            epnp(&cam, &bad, &pw),
            Err(GeomError::NonFinite(_))
        ));
        let same = vec![DVec3::ONE; 10];
        assert!(epnp(&cam, &uv, &same).is_err());
        let line: Vec<DVec3> = (0..10)
            .map(|i| DVec3::new(i as f64, 2.0 * i as f64, 0.0))
            .collect();
        assert!(epnp(&cam, &uv, &line).is_err());
    }
}
