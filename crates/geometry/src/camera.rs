//! Pinhole camera (OpenCV convention, no distortion).
use crate::error::{GeomError, Result};
use glam::{DMat3, DVec2, DVec3};

/// Pinhole intrinsics `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` (skew `s` usually 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Focal length x (px).
    pub fx: f64,
    /// Focal length y (px).
    pub fy: f64,
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Skew (px), 0 for all BOP cameras.
    pub skew: f64,
}

impl Camera {
    /// Camera without skew.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            fx,
            fy,
            cx,
            cy,
            skew: 0.0,
        }
    }

    /// From a row-major 3×3 `K` (as in BOP `cam_K`). Fails on non-finite values,
    /// non-positive focal lengths or a last row other than `[0, 0, 1]`.
    pub fn from_k_row_major(k: &[f64; 9]) -> Result<Self> {
        if k.iter().any(|v| !v.is_finite()) {
            return Err(GeomError::NonFinite("K"));
        }
        if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-9 {
            return Err(GeomError::InvalidOption(
                "K must have the form [[fx,s,cx],[0,fy,cy],[0,0,1]]",
            ));
        }
        if k[0] <= 0.0 || k[4] <= 0.0 {
            return Err(GeomError::InvalidOption(
                "K must have positive focal lengths",
            ));
        }
        let c = Self {
            fx: k[0],
            fy: k[4],
            cx: k[2],
            cy: k[5],
            skew: k[1],
        };
        c.check()?;
        Ok(c)
    }

    /// Checks that the intrinsics are usable by the solvers: finite, within
    /// ±[`crate::MAX_COORDINATE`], and positive focal lengths.
    pub fn check(&self) -> Result<()> {
        let v = [self.fx, self.fy, self.cx, self.cy, self.skew];
        if !v.iter().all(|v| v.is_finite()) {
            return Err(GeomError::NonFinite("camera intrinsics"));
        }
        if !(self.fx > 0.0 && self.fy > 0.0) {
            return Err(GeomError::InvalidOption(
                "camera intrinsics: focal lengths must be positive",
            ));
        }
        if !v.iter().all(|v| v.abs() <= crate::MAX_COORDINATE) {
            return Err(GeomError::OutOfRange("camera intrinsics"));
        }
        Ok(())
    }

    /// The LM-O / Linemod camera (BOP `lmo/camera.json`).
    pub fn lmo() -> Self {
        Self::new(572.4114, 573.57043, 325.2611, 242.04899)
    }

    /// `K` as a glam matrix.
    pub fn k(&self) -> DMat3 {
        DMat3::from_cols(
            DVec3::new(self.fx, 0.0, 0.0),
            DVec3::new(self.skew, self.fy, 0.0),
            DVec3::new(self.cx, self.cy, 1.0),
        )
    }

    /// Projects a camera-frame point to pixels (`z` must be non-zero).
    #[inline]
    pub fn project(&self, p: DVec3) -> DVec2 {
        let iz = 1.0 / p.z;
        let x = p.x * iz;
        let y = p.y * iz;
        DVec2::new(self.fx * x + self.skew * y + self.cx, self.fy * y + self.cy)
    }

    /// Normalised image coordinates `K⁻¹ [u, v, 1]` (the ray direction with z = 1).
    #[inline]
    pub fn normalize(&self, uv: DVec2) -> DVec2 {
        let y = (uv.y - self.cy) / self.fy;
        let x = (uv.x - self.cx - self.skew * y) / self.fx;
        DVec2::new(x, y)
    }

    /// Back-projects a pixel at depth `z` (camera z, mm) to a camera-frame point.
    #[inline]
    pub fn unproject(&self, uv: DVec2, z: f64) -> DVec3 {
        let n = self.normalize(uv);
        DVec3::new(n.x * z, n.y * z, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_unproject_roundtrip() {
        let c = Camera {
            skew: 0.7,
            ..Camera::lmo()
        };
        let p = DVec3::new(12.0, -40.0, 800.0);
        let uv = c.project(p);
        let q = c.unproject(uv, p.z);
        assert!((p - q).length() < 1e-9);
        // Through K as a matrix.
        let h = c.k() * p;
        assert!((DVec2::new(h.x / h.z, h.y / h.z) - uv).length() < 1e-9);
    }

    #[test]
    fn bad_k_is_error() {
        assert!(Camera::from_k_row_major(&[1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0]).is_err());
        assert!(
            Camera::from_k_row_major(&[f64::NAN, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0]).is_err()
        );
        let c = Camera::from_k_row_major(&[500.0, 0.0, 320.0, 0.0, 501.0, 240.0, 0.0, 0.0, 1.0])
            .unwrap();
        assert_eq!(c, Camera::new(500.0, 501.0, 320.0, 240.0));
    }
}
