//! Iteration-capped wrappers of nalgebra's iterative decompositions (issue 18).
//!
//! nalgebra's convenience calls (`svd`, `SymmetricEigen::new`, `complex_eigenvalues`) iterate
//! without a cap, and on NaN / infinite entries (or entries whose products overflow) they never
//! converge: the thread spins forever. Every decomposition of the crate goes through these
//! wrappers instead; they refuse non-finite input and give up after [`MAX_NITER`] sweeps.
#[cfg(test)]
use nalgebra::{Complex, Matrix4, Schur, Vector4};
use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector3, SVD};

/// Iteration cap of every decomposition (QR / Jacobi sweeps). Well-scaled 3×3 … 12×12
/// matrices converge in a few dozen; the cap only matters for hostile input.
pub(crate) const MAX_NITER: usize = 1000;

/// Largest magnitude accepted for coordinates, intrinsics and pose translations: products of
/// a few such values stay far from `f64` overflow (1e308), and no real scene in millimetres
/// or pixels comes near it.
pub const MAX_COORDINATE: f64 = 1e9;

fn finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// SVD of a 3×3 matrix: `(U, σ, Vᵀ)`, `None` for non-finite input or no convergence.
pub(crate) fn svd3(m: &Matrix3<f64>) -> Option<(Matrix3<f64>, Vector3<f64>, Matrix3<f64>)> {
    if !finite(m) {
        return None;
    }
    // nalgebra's 3×3 SVD goes through `mᵀm`: scale to a unit maximum first so that neither
    // huge entries overflow nor tiny (subnormal) ones vanish.
    let amax = m.amax();
    if amax == 0.0 {
        return Some((Matrix3::identity(), Vector3::zeros(), Matrix3::identity()));
    }
    let s = SVD::try_new(m / amax, true, true, f64::EPSILON, MAX_NITER)?;
    let (u, vt) = (s.u?, s.v_t?);
    let sv = s.singular_values * amax;
    (finite(&u) && finite(&vt) && finite(&sv)).then_some((u, sv, vt))
}

macro_rules! symmetric_eigen_fn {
    ($name:ident, $d:literal) => {
        /// Symmetric eigendecomposition (eigenvalues unsorted), `None` for non-finite input
        /// or no convergence within [`MAX_NITER`] sweeps.
        pub(crate) fn $name(
            m: &SMatrix<f64, $d, $d>,
        ) -> Option<SymmetricEigen<f64, nalgebra::Const<$d>>> {
            if !finite(m) {
                return None;
            }
            let e = SymmetricEigen::try_new(*m, f64::EPSILON, MAX_NITER)?;
            (finite(&e.eigenvalues) && finite(&e.eigenvectors)).then_some(e)
        }
    };
}

symmetric_eigen_fn!(symmetric_eigen3, 3);
symmetric_eigen_fn!(symmetric_eigen12, 12);

/// Complex eigenvalues of a 4×4 matrix (the quartic's companion matrix) by a capped Schur
/// decomposition, `None` for non-finite input or no convergence (the reference of the P3P
/// quartic solver's tests).
#[cfg(test)]
pub(crate) fn complex_eigenvalues4(m: &Matrix4<f64>) -> Option<Vector4<Complex<f64>>> {
    if !finite(m) {
        return None;
    }
    let s = Schur::try_new(*m, f64::EPSILON, MAX_NITER)?;
    let ev = s.complex_eigenvalues();
    ev.iter()
        .all(|z| z.re.is_finite() && z.im.is_finite())
        .then_some(ev)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hostile_matrices_give_none_quickly() {
        let t = std::time::Instant::now();
        let mut m = Matrix4::<f64>::zeros();
        m[(0, 0)] = f64::NAN;
        assert!(complex_eigenvalues4(&m).is_none());
        let big = Matrix4::from_element(1e300);
        let _ = complex_eigenvalues4(&big);
        let m3 = Matrix3::from_element(f64::INFINITY);
        assert!(svd3(&m3).is_none());
        assert!(symmetric_eigen3(&m3).is_none());
        let _ = svd3(&Matrix3::from_element(1e300));
        let _ = symmetric_eigen3(&Matrix3::from_element(-1e300));
        assert!(t.elapsed().as_secs_f64() < 1.0);
        let ev = complex_eigenvalues4(&Matrix4::new(
            0.0, 0.0, 0.0, -24.0, 1.0, 0.0, 0.0, 50.0, 0.0, 1.0, 0.0, -35.0, 0.0, 0.0, 1.0, 10.0,
        ))
        .unwrap();
        let mut re: Vec<f64> = ev.iter().map(|z| z.re).collect();
        re.sort_by(f64::total_cmp);
        for (a, b) in re.iter().zip([1.0, 2.0, 3.0, 4.0]) {
            assert!((a - b).abs() < 1e-9, "{re:?}");
        }
    }
}
