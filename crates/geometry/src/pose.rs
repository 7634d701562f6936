//! Rigid poses (model → camera, millimetres) and rotation helpers.
use crate::error::{GeomError, Result};
use glam::{DMat3, DVec3};

/// A rigid transform `x_cam = R x_model + t` (BOP convention, t in mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Rotation (orthonormal, det +1).
    pub r: DMat3,
    /// Translation (mm).
    pub t: DVec3,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        r: DMat3::IDENTITY,
        t: DVec3::ZERO,
    };

    /// From rotation and translation.
    pub fn new(r: DMat3, t: DVec3) -> Self {
        Self { r, t }
    }

    /// From BOP's row-major `cam_R_m2c` (9 numbers) and `cam_t_m2c` (mm).
    pub fn from_row_major(r: &[f64; 9], t: &[f64; 3]) -> Self {
        Self {
            r: mat_from_row_major(r),
            t: DVec3::from_array(*t),
        }
    }

    /// Rotation as 9 numbers, row-major (the inverse of [`Pose::from_row_major`]).
    pub fn r_row_major(&self) -> [f64; 9] {
        mat_to_row_major(&self.r)
    }

    /// Applies the transform to a point.
    #[inline]
    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.r * p + self.t
    }

    /// Applies only the rotation (for directions and normals).
    #[inline]
    pub fn transform_vector(&self, v: DVec3) -> DVec3 {
        self.r * v
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            r: self.r * other.r,
            t: self.r * other.t + self.t,
        }
    }

    /// The inverse transform (`R^T`, `-R^T t`).
    pub fn inverse(&self) -> Pose {
        let rt = self.r.transpose();
        Pose {
            r: rt,
            t: -(rt * self.t),
        }
    }

    /// Camera centre in model coordinates, `-R^T t`.
    pub fn camera_center_in_model(&self) -> DVec3 {
        -(self.r.transpose() * self.t)
    }

    /// True when every entry is finite.
    pub fn is_finite(&self) -> bool {
        self.r.is_finite() && self.t.is_finite()
    }

    /// Continuous 6D rotation representation (Zhou et al., CVPR 2019): the first two
    /// columns of `R`, `[r00, r10, r20, r01, r11, r21]`.
    pub fn rotation_to_6d(r: &DMat3) -> [f64; 6] {
        [
            r.x_axis.x, r.x_axis.y, r.x_axis.z, r.y_axis.x, r.y_axis.y, r.y_axis.z,
        ]
    }

    /// Back from the 6D representation by Gram–Schmidt (Zhou et al., eq. 16): `b1 = a1/|a1|`,
    /// `b2 = normalise(a2 − (b1·a2) b1)`, `b3 = b1 × b2`. Fails on non-finite or
    /// (nearly) parallel input columns.
    pub fn rotation_from_6d(v: &[f64; 6]) -> Result<DMat3> {
        if v.iter().any(|x| !x.is_finite()) {
            return Err(GeomError::NonFinite("6D rotation"));
        }
        let a1 = DVec3::new(v[0], v[1], v[2]);
        let a2 = DVec3::new(v[3], v[4], v[5]);
        let n1 = a1.length();
        if n1 < 1e-12 {
            return Err(GeomError::Degenerate("6D rotation: zero first column"));
        }
        let b1 = a1 / n1;
        let u2 = a2 - b1.dot(a2) * b1;
        let n2 = u2.length();
        if n2 < 1e-12 * a2.length().max(1e-300) || n2 == 0.0 {
            return Err(GeomError::Degenerate("6D rotation: parallel columns"));
        }
        let b2 = u2 / n2;
        Ok(DMat3::from_cols(b1, b2, b1.cross(b2)))
    }
}

/// Row-major 9 numbers → matrix.
pub fn mat_from_row_major(r: &[f64; 9]) -> DMat3 {
    DMat3::from_cols_array(r).transpose()
}

/// Matrix → row-major 9 numbers.
pub fn mat_to_row_major(m: &DMat3) -> [f64; 9] {
    m.transpose().to_cols_array()
}

/// Rotation from an axis-angle vector (Rodrigues; `|w|` is the angle in radians).
pub fn exp_so3(w: DVec3) -> DMat3 {
    let th = w.length();
    if th < 1e-12 {
        // First order: I + [w]x, then re-orthonormalised implicitly by the tiny angle.
        return DMat3::IDENTITY + skew(w);
    }
    DMat3::from_axis_angle(w / th, th)
}

/// The skew-symmetric cross-product matrix `[w]×`.
pub fn skew(w: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, w.z, -w.y),
        DVec3::new(-w.z, 0.0, w.x),
        DVec3::new(w.y, -w.x, 0.0),
    )
}

/// Angle (radians) of the relative rotation `a b^T`, as in bop_toolkit's `re`.
pub fn rotation_angle_between(a: &DMat3, b: &DMat3) -> f64 {
    let m = *a * b.transpose();
    let c = 0.5 * (m.x_axis.x + m.y_axis.y + m.z_axis.z - 1.0);
    c.clamp(-1.0, 1.0).acos()
}

/// Nearest rotation (Frobenius) to an arbitrary 3×3 matrix, via SVD with the
/// reflection fixed (det +1). A non-finite `m` (or one whose iteration-capped SVD does not
/// converge) gives a NaN matrix, so callers must check [`DMat3::is_finite`].
pub fn nearest_rotation(m: &DMat3) -> DMat3 {
    let Some((u, _, vt)) = crate::linalg::svd3(&to_na(m)) else {
        return DMat3::NAN;
    };
    let mut d = nalgebra::Matrix3::<f64>::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    from_na(&(u * d * vt))
}

pub(crate) fn to_na(m: &DMat3) -> nalgebra::Matrix3<f64> {
    let c = m.to_cols_array();
    nalgebra::Matrix3::from_column_slice(&c)
}

pub(crate) fn from_na(m: &nalgebra::Matrix3<f64>) -> DMat3 {
    let mut a = [0.0; 9];
    a.copy_from_slice(m.as_slice());
    DMat3::from_cols_array(&a)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn some_pose() -> Pose {
        Pose::new(
            DMat3::from_axis_angle(DVec3::new(0.3, -0.5, 0.8).normalize(), 1.1),
            DVec3::new(10.0, -20.0, 700.0),
        )
    }

    #[test]
    fn compose_inverse_is_identity() {
        let p = some_pose();
        let i = p.compose(&p.inverse());
        assert!((i.r - DMat3::IDENTITY)
            .abs()
            .to_cols_array()
            .iter()
            .all(|v| *v < 1e-12));
        assert!(i.t.length() < 1e-9);
        let x = DVec3::new(1.0, 2.0, 3.0);
        let q = Pose::new(DMat3::from_rotation_z(0.4), DVec3::new(1.0, 0.0, 5.0));
        let a = p.compose(&q).transform_point(x);
        let b = p.transform_point(q.transform_point(x));
        assert!((a - b).length() < 1e-9);
    }

    #[test]
    fn row_major_roundtrip() {
        let p = some_pose();
        let rm = p.r_row_major();
        // Row-major: element (0,1) is the second number.
        assert!((rm[1] - p.r.y_axis.x).abs() < 1e-15);
        let q = Pose::from_row_major(&rm, &p.t.to_array());
        assert_eq!(p, q);
    }

    #[test]
    fn six_d_roundtrip_and_gram_schmidt() {
        let p = some_pose();
        let v = Pose::rotation_to_6d(&p.r);
        let r = Pose::rotation_from_6d(&v).unwrap();
        assert!(rotation_angle_between(&r, &p.r) < 1e-9);
        // Perturbed, unnormalised columns still give a rotation.
        let r2 = Pose::rotation_from_6d(&[2.0, 0.1, 0.0, 0.3, 3.0, 0.2]).unwrap();
        assert!((r2.determinant() - 1.0).abs() < 1e-12);
        assert!((r2.transpose() * r2 - DMat3::IDENTITY)
            .abs()
            .to_cols_array()
            .iter()
            .all(|x| *x < 1e-12));
        assert!(Pose::rotation_from_6d(&[1.0, 0.0, 0.0, 2.0, 0.0, 0.0]).is_err());
        assert!(Pose::rotation_from_6d(&[f64::NAN, 0.0, 0.0, 2.0, 0.0, 0.0]).is_err());
    }

    #[test]
    fn nearest_rotation_fixes_noise_and_reflection() {
        let r = some_pose().r;
        let noisy = r + DMat3::from_cols_array(&[1e-3, 0.0, 2e-3, 0.0, -1e-3, 0.0, 0.0, 1e-3, 0.0]);
        let n = nearest_rotation(&noisy);
        assert!((n.determinant() - 1.0).abs() < 1e-12);
        assert!(rotation_angle_between(&n, &r) < 5e-3);
        assert!(
            rotation_angle_between(
                &exp_so3(DVec3::new(0.0, 0.0, 0.5)),
                &DMat3::from_rotation_z(0.5)
            ) < 1e-9
        );
    }
}
