//! The crate's error type.
use crate::linalg::MAX_COORDINATE;
use thiserror::Error;

/// Errors returned by every fallible function of the crate (bad input never panics).
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GeomError {
    /// Two inputs that must have the same length do not.
    #[error("length mismatch: {what} ({a} vs {b})")]
    LengthMismatch {
        /// What was compared.
        what: &'static str,
        /// First length.
        a: usize,
        /// Second length.
        b: usize,
    },
    /// Fewer points than the method needs.
    #[error("not enough points: need at least {needed}, got {got}")]
    NotEnoughPoints {
        /// Minimum number required.
        needed: usize,
        /// Number given.
        got: usize,
    },
    /// A NaN or infinite value in the input.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// Degenerate configuration (collinear or coincident points, singular system, …).
    #[error("degenerate configuration: {0}")]
    Degenerate(&'static str),
    /// RANSAC found no model with enough inliers.
    #[error("no model found with at least {needed} inliers (best had {best})")]
    NotEnoughInliers {
        /// The `min_inliers` option.
        needed: usize,
        /// Inliers of the best model found.
        best: usize,
    },
    /// An option is out of range.
    #[error("invalid option: {0}")]
    InvalidOption(&'static str),
    /// A finite value so large (beyond [`crate::MAX_COORDINATE`]) that the solver's products
    /// could overflow; no real scene comes near it.
    #[error("value out of range in {0} (magnitudes above 1e9 are refused)")]
    OutOfRange(&'static str),
    /// An iterative routine (a decomposition, a root finder) did not converge within its
    /// iteration cap.
    #[error("no convergence: {0}")]
    NoConvergence(&'static str),
}

/// Shorthand result type.
pub type Result<T> = std::result::Result<T, GeomError>;

pub(crate) fn check_len(what: &'static str, a: usize, b: usize) -> Result<()> {
    if a != b {
        return Err(GeomError::LengthMismatch { what, a, b });
    }
    Ok(())
}

/// Finite, and every coordinate within ±[`crate::MAX_COORDINATE`].
pub(crate) fn check_finite3(what: &'static str, p: &[glam::DVec3]) -> Result<()> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(GeomError::NonFinite(what));
    }
    if !p.iter().all(|v| v.abs().max_element() <= MAX_COORDINATE) {
        return Err(GeomError::OutOfRange(what));
    }
    Ok(())
}

/// Finite, and every coordinate within ±[`crate::MAX_COORDINATE`].
pub(crate) fn check_finite2(what: &'static str, p: &[glam::DVec2]) -> Result<()> {
    if !p.iter().all(|v| v.is_finite()) {
        return Err(GeomError::NonFinite(what));
    }
    if !p.iter().all(|v| v.abs().max_element() <= MAX_COORDINATE) {
        return Err(GeomError::OutOfRange(what));
    }
    Ok(())
}

/// A pose usable as a starting point: finite, translation within ±[`crate::MAX_COORDINATE`],
/// and a rotation matrix to within 1.5e-2 (the tolerance of the BOP readers: real ground truth
/// such as LM-O's is up to ~1e-2 from orthonormal), returned as is when it is one to within
/// 1e-9, else re-orthonormalised (det +1).
pub(crate) fn check_init_pose(p: &crate::Pose) -> Result<crate::Pose> {
    if !p.is_finite() {
        return Err(GeomError::NonFinite("initial pose"));
    }
    if p.t.abs().max_element() > MAX_COORDINATE {
        return Err(GeomError::OutOfRange("initial pose translation"));
    }
    let r = p.r;
    if !(orthonormality_defect(&r) < 1.5e-2 && r.determinant() > 0.0) {
        return Err(GeomError::InvalidOption(
            "initial pose: R is not a rotation matrix",
        ));
    }
    if is_rotation(&r, 1e-9) {
        return Ok(*p);
    }
    let r = crate::pose::nearest_rotation(&r);
    if !r.is_finite() {
        return Err(GeomError::NoConvergence(
            "re-orthonormalising the initial rotation",
        ));
    }
    Ok(crate::Pose::new(r, p.t))
}

/// Whether `r` is a proper rotation: finite, orthonormal and det +1 within `tol`.
pub(crate) fn is_rotation(r: &glam::DMat3, tol: f64) -> bool {
    r.is_finite() && orthonormality_defect(r) < tol && (r.determinant() - 1.0).abs() < tol
}

/// max |RᵀR − I| over the entries.
fn orthonormality_defect(r: &glam::DMat3) -> f64 {
    (r.transpose() * *r - glam::DMat3::IDENTITY)
        .to_cols_array()
        .iter()
        .fold(0.0f64, |a, v| a.max(v.abs()))
}
