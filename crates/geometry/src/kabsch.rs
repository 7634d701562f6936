//! Kabsch / Umeyama rigid alignment (rotation + translation, reflection-safe) and
//! Kabsch + RANSAC for 3D–3D correspondences (paper: RGB-D and depth modalities).
use crate::error::{check_finite3, check_len, GeomError, Result};
use crate::pose::{from_na, Pose};
use crate::ransac::{consensus, Estimator, RansacOptions, RansacResult, Score};
use glam::{DMat3, DVec3};
use nalgebra::Matrix3;

/// Least-squares rigid transform with `camera ≈ R model + t` (Kabsch 1976).
pub fn kabsch(model: &[DVec3], camera: &[DVec3]) -> Result<Pose> {
    kabsch_impl(model, camera, None)
}

/// Weighted Kabsch: minimises `Σ w_i |R m_i + t − c_i|²` (weights ≥ 0, not all zero).
pub fn kabsch_weighted(model: &[DVec3], camera: &[DVec3], weights: &[f64]) -> Result<Pose> {
    check_len("weights vs points", weights.len(), model.len())?;
    if weights.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return Err(GeomError::NonFinite(
            "weights (must be finite and non-negative)",
        ));
    }
    if weights.iter().any(|w| *w > crate::MAX_COORDINATE) {
        return Err(GeomError::OutOfRange("weights"));
    }
    kabsch_impl(model, camera, Some(weights))
}

fn kabsch_impl(model: &[DVec3], camera: &[DVec3], w: Option<&[f64]>) -> Result<Pose> {
    check_len("points_model vs points_camera", model.len(), camera.len())?;
    if model.len() < 3 {
        return Err(GeomError::NotEnoughPoints {
            needed: 3,
            got: model.len(),
        });
    }
    check_finite3("points_model", model)?;
    check_finite3("points_camera", camera)?;
    let wt = |i: usize| w.map_or(1.0, |w| w[i]);
    let mut sw = 0.0;
    let (mut pm, mut pc) = (DVec3::ZERO, DVec3::ZERO);
    for i in 0..model.len() {
        let wi = wt(i);
        sw += wi;
        pm += wi * model[i];
        pc += wi * camera[i];
    }
    if !(sw > 0.0) {
        return Err(GeomError::Degenerate("all weights are zero"));
    }
    pm /= sw;
    pc /= sw;
    let mut h = DMat3::ZERO;
    let mut scale = 0.0;
    for i in 0..model.len() {
        let wi = wt(i);
        let a = model[i] - pm;
        let b = camera[i] - pc;
        // H = Σ w a bᵀ (columns: a * b_j)
        h += DMat3::from_cols(a * (wi * b.x), a * (wi * b.y), a * (wi * b.z));
        scale += wi * (a.length_squared() + b.length_squared());
    }
    let hn = Matrix3::from_column_slice(&h.to_cols_array());
    let Some((u, s, vt)) = crate::linalg::svd3(&hn) else {
        return Err(GeomError::NoConvergence("Kabsch SVD"));
    };
    let (smax, smid) = (s.max(), {
        let mut v = [s[0], s[1], s[2]];
        v.sort_by(|a, b| b.total_cmp(a));
        v[1]
    });
    if !(scale > 0.0) || !(smax > 1e-12 * scale) || !(smid > 1e-9 * smax) {
        return Err(GeomError::Degenerate("points are coincident or collinear"));
    }
    let v = vt.transpose();
    let mut d = Matrix3::identity();
    if (v * u.transpose()).determinant() < 0.0 {
        // nalgebra sorts singular values in descending order: flip the smallest.
        let imin = (0..3).min_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap();
        d[(imin, imin)] = -1.0;
    }
    let r = from_na(&(v * d * u.transpose()));
    let t = pc - r * pm;
    let pose = Pose::new(r, t);
    if !pose.is_finite() || !crate::error::is_rotation(&pose.r, 1e-9) {
        return Err(GeomError::Degenerate("non-finite Kabsch solution"));
    }
    Ok(pose)
}

/// Options of [`kabsch_ransac`] (threshold in mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KabschRansacOptions {
    /// Inlier threshold on `|R m + t − c|` (mm).
    pub threshold: f64,
    /// RANSAC confidence.
    pub confidence: f64,
    /// Maximum number of hypotheses.
    pub max_iterations: usize,
    /// Minimum number of inliers for success.
    pub min_inliers: usize,
    /// Sampler seed.
    pub seed: u64,
}

impl Default for KabschRansacOptions {
    fn default() -> Self {
        Self {
            threshold: 10.0,
            confidence: 0.999,
            max_iterations: 10_000,
            min_inliers: 3,
            seed: 0,
        }
    }
}

struct KabschEstimator<'a> {
    model: &'a [DVec3],
    camera: &'a [DVec3],
}

impl KabschEstimator<'_> {
    #[inline]
    fn res2(&self, p: &Pose, i: usize) -> f64 {
        (p.r * self.model[i] + p.t - self.camera[i]).length_squared()
    }
}

impl Estimator for KabschEstimator<'_> {
    type Model = Pose;
    fn sample_size(&self) -> usize {
        3
    }
    fn num_points(&self) -> usize {
        self.model.len()
    }
    fn estimate(&self, s: &[usize]) -> Vec<Pose> {
        let m = [self.model[s[0]], self.model[s[1]], self.model[s[2]]];
        let c = [self.camera[s[0]], self.camera[s[1]], self.camera[s[2]]];
        // Reject samples whose model or camera triangles are inconsistent in size
        // (rigid transforms preserve distances) before solving.
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let dm = (m[a] - m[b]).length();
            let dc = (c[a] - c[b]).length();
            if (dm - dc).abs() > 0.2 * dm.max(dc) + 1e-9 {
                return vec![];
            }
        }
        kabsch(&m, &c).into_iter().collect()
    }
    fn score(&self, p: &Pose, th2: f64) -> Score {
        let mut cost = 0.0;
        let mut inl = 0usize;
        for (m, c) in self.model.iter().zip(self.camera) {
            let r2 = (p.r * *m + p.t - *c).length_squared();
            cost += r2.min(th2);
            inl += (r2 < th2) as usize;
        }
        Score { cost, inliers: inl }
    }
    fn inliers(&self, p: &Pose, th2: f64) -> Vec<bool> {
        (0..self.model.len())
            .map(|i| self.res2(p, i) < th2)
            .collect()
    }
    fn refit(&self, _p: &Pose, idx: &[usize], _is_final: bool) -> Option<Pose> {
        let m: Vec<DVec3> = idx.iter().map(|&i| self.model[i]).collect();
        let c: Vec<DVec3> = idx.iter().map(|&i| self.camera[i]).collect();
        kabsch(&m, &c).ok()
    }
}

/// Kabsch + RANSAC (3-point samples, MSAC score with a threshold in mm, local
/// optimisation on new best models, final Kabsch refit on all inliers).
pub fn kabsch_ransac(
    model: &[DVec3],
    camera: &[DVec3],
    opts: &KabschRansacOptions,
) -> Result<RansacResult<Pose>> {
    check_len("points_model vs points_camera", model.len(), camera.len())?;
    if model.len() < 3 {
        return Err(GeomError::NotEnoughPoints {
            needed: 3,
            got: model.len(),
        });
    }
    check_finite3("points_model", model)?;
    check_finite3("points_camera", camera)?;
    let est = KabschEstimator { model, camera };
    let ro = RansacOptions {
        threshold: opts.threshold,
        confidence: opts.confidence,
        max_iterations: opts.max_iterations,
        min_inliers: opts.min_inliers.max(3),
        seed: opts.seed,
        ..Default::default()
    };
    let r = consensus(&est, &ro)?;
    if !(r.model.is_finite() && crate::error::is_rotation(&r.model.r, 1e-6)) {
        return Err(GeomError::Degenerate("Kabsch-RANSAC: no valid pose"));
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_between;

    fn cloud() -> Vec<DVec3> {
        (0..50)
            .map(|i| {
                let f = i as f64;
                DVec3::new(
                    (f * 1.3).sin() * 40.0,
                    (f * 0.7).cos() * 30.0,
                    (f * 2.9).sin() * 20.0,
                )
            })
            .collect()
    }

    #[test]
    fn exact_recovery_and_reflection_safety() {
        let gt = Pose::new(
            DMat3::from_euler(glam::EulerRot::XYZ, 0.3, -1.2, 2.0),
            DVec3::new(5.0, -7.0, 600.0),
        );
        let m = cloud();
        let c: Vec<DVec3> = m.iter().map(|p| gt.transform_point(*p)).collect();
        let p = kabsch(&m, &c).unwrap();
        assert!(rotation_angle_between(&p.r, &gt.r) < 1e-10 && (p.t - gt.t).length() < 1e-8);
        // Mirrored target: the result must still be a proper rotation.
        let mirrored: Vec<DVec3> = c.iter().map(|p| DVec3::new(-p.x, p.y, p.z)).collect();
        let q = kabsch(&m, &mirrored).unwrap();
        assert!((q.r.determinant() - 1.0).abs() < 1e-9);
        // Planar points (exactly): still fine.
        let planar: Vec<DVec3> = m.iter().map(|p| DVec3::new(p.x, p.y, 0.0)).collect();
        let cp: Vec<DVec3> = planar.iter().map(|p| gt.transform_point(*p)).collect();
        let q = kabsch(&planar, &cp).unwrap();
        assert!(rotation_angle_between(&q.r, &gt.r) < 1e-9);
    }

    #[test]
    fn bad_input_is_error() {
        let m = cloud();
        assert!(matches!(
            kabsch(&m[..2], &m[..2]),
            Err(GeomError::NotEnoughPoints { .. })
        ));
        assert!(matches!(
            kabsch(&m, &m[..10]),
            Err(GeomError::LengthMismatch { .. })
        ));
        let same = vec![DVec3::ONE; 10];
        assert!(matches!(
            kabsch(&same, &same),
            Err(GeomError::Degenerate(_))
        ));
        let line: Vec<DVec3> = (0..10).map(|i| DVec3::X * i as f64).collect();
        assert!(matches!(
            kabsch(&line, &line),
            Err(GeomError::Degenerate(_))
        ));
        let mut bad = m.clone();
        bad[3].y = f64::INFINITY;
        assert!(matches!(kabsch(&bad, &m), Err(GeomError::NonFinite(_))));
        assert!(kabsch_ransac(
            &same,
            &same,
            &KabschRansacOptions {
                max_iterations: 100,
                ..Default::default()
            }
        )
        .is_err());
        assert!(kabsch_ransac(
            &line,
            &line,
            &KabschRansacOptions {
                max_iterations: 100,
                ..Default::default()
            }
        )
        .is_err());
        assert!(kabsch_weighted(&m, &m, &vec![0.0; m.len()]).is_err());
    }
}
