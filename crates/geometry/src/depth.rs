//! Depth images: back-projection (depth + K + mask → camera-frame points) and per-pixel
//! normals from the depth image's neighbourhood.
use crate::camera::Camera;
use crate::error::{check_len, GeomError, Result};
use glam::{DMat3, DVec2, DVec3};

/// A depth image in millimetres (camera z), row-major, `0` or non-finite = missing.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    /// Width (px).
    pub width: usize,
    /// Height (px).
    pub height: usize,
    /// `width × height` depths (mm).
    pub data: Vec<f32>,
}

impl DepthImage {
    /// From depths in mm. Errors when the length is not `width × height`.
    pub fn new(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        check_len("depth data vs width*height", data.len(), width * height)?;
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// From raw 16-bit values and BOP's `depth_scale` (value × scale = mm).
    pub fn from_u16(width: usize, height: usize, raw: &[u16], depth_scale: f64) -> Result<Self> {
        check_len("depth data vs width*height", raw.len(), width * height)?;
        if !(depth_scale.is_finite() && depth_scale > 0.0) {
            return Err(GeomError::InvalidOption("depth_scale must be positive"));
        }
        Ok(Self {
            width,
            height,
            data: raw
                .iter()
                .map(|&v| (v as f64 * depth_scale) as f32)
                .collect(),
        })
    }

    /// Depth at pixel `(u, v)` if valid.
    #[inline]
    pub fn get(&self, u: usize, v: usize) -> Option<f64> {
        let d = self.data[v * self.width + u];
        (d.is_finite() && d > 0.0).then_some(d as f64)
    }
}

/// Back-projected points with their pixels.
#[derive(Debug, Clone, Default)]
pub struct BackProjected {
    /// Camera-frame points (mm).
    pub points: Vec<DVec3>,
    /// Pixel `(u, v)` of each point.
    pub pixels: Vec<[u32; 2]>,
}

fn check_mask(depth: &DepthImage, mask: Option<&[bool]>) -> Result<()> {
    if let Some(m) = mask {
        check_len("mask vs depth image", m.len(), depth.data.len())?;
    }
    Ok(())
}

/// Back-projects every valid pixel (inside `mask` when given): pixel `(u, v)` with depth
/// `z` ↦ `z K⁻¹ [u, v, 1]` (integer pixel coordinates as in bop_toolkit).
pub fn backproject(
    depth: &DepthImage,
    camera: &Camera,
    mask: Option<&[bool]>,
) -> Result<BackProjected> {
    check_mask(depth, mask)?;
    let mut out = BackProjected::default();
    for v in 0..depth.height {
        for u in 0..depth.width {
            let i = v * depth.width + u;
            if mask.is_some_and(|m| !m[i]) {
                continue;
            }
            if let Some(z) = depth.get(u, v) {
                out.points
                    .push(camera.unproject(DVec2::new(u as f64, v as f64), z));
                out.pixels.push([u as u32, v as u32]);
            }
        }
    }
    Ok(out)
}

/// Normals of the back-projected points: PCA of the valid neighbours within `radius`
/// pixels whose depth differs by less than `max_jump` mm (the smallest-eigenvalue
/// direction), oriented towards the camera. Pixels with fewer than 3 usable
/// neighbours get the direction towards the camera. Returns one normal per point of
/// [`backproject`] with the same mask.
pub fn normals_from_depth(
    depth: &DepthImage,
    camera: &Camera,
    mask: Option<&[bool]>,
    radius: usize,
    max_jump: f64,
) -> Result<Vec<DVec3>> {
    check_mask(depth, mask)?;
    let bp = backproject(depth, camera, mask)?;
    let r = radius.max(1) as isize;
    let mut normals = Vec::with_capacity(bp.points.len());
    for (p, px) in bp.points.iter().zip(&bp.pixels) {
        let (u0, v0) = (px[0] as isize, px[1] as isize);
        let mut mean = DVec3::ZERO;
        let mut nb = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
        for dv in -r..=r {
            for du in -r..=r {
                let (u, v) = (u0 + du, v0 + dv);
                if u < 0 || v < 0 || u >= depth.width as isize || v >= depth.height as isize {
                    continue;
                }
                if let Some(z) = depth.get(u as usize, v as usize) {
                    if (z - p.z).abs() <= max_jump {
                        let q = camera.unproject(DVec2::new(u as f64, v as f64), z);
                        mean += q;
                        nb.push(q);
                    }
                }
            }
        }
        let towards = -p.normalize_or_zero();
        if nb.len() < 3 {
            normals.push(towards);
            continue;
        }
        mean /= nb.len() as f64;
        let mut cov = DMat3::ZERO;
        for q in &nb {
            let d = *q - mean;
            cov += DMat3::from_cols(d * d.x, d * d.y, d * d.z);
        }
        let Some(e) = crate::linalg::symmetric_eigen3(&crate::pose::to_na(&cov)) else {
            normals.push(towards);
            continue;
        };
        let k = (0..3)
            .min_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]))
            .unwrap_or(0);
        let c = e.eigenvectors.column(k);
        let mut n = DVec3::new(c[0], c[1], c[2]).normalize_or_zero();
        if n == DVec3::ZERO || !n.is_finite() {
            n = towards;
        }
        if n.dot(*p) > 0.0 {
            n = -n;
        }
        normals.push(n);
    }
    Ok(normals)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_backprojection_and_normals() {
        // Plane z = 500 + 0.5 x (camera frame), rendered analytically.
        let cam = Camera::new(500.0, 500.0, 32.0, 24.0);
        let (w, h) = (64, 48);
        let mut data = vec![0.0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                // z = 500 + 0.5 * x, x = z (u - cx)/fx  →  z = 500 / (1 − 0.5 (u − cx)/fx)
                let a = (u as f64 - cam.cx) / cam.fx;
                data[v * w + u] = (500.0 / (1.0 - 0.5 * a)) as f32;
            }
        }
        data[0] = 0.0; // a hole
        let d = DepthImage::new(w, h, data).unwrap();
        let mut mask = vec![true; w * h];
        mask[1] = false;
        let bp = backproject(&d, &cam, Some(&mask)).unwrap();
        assert_eq!(bp.points.len(), w * h - 2);
        for p in &bp.points {
            assert!((p.z - (500.0 + 0.5 * p.x)).abs() < 1e-2);
        }
        let n = normals_from_depth(&d, &cam, Some(&mask), 2, 50.0).unwrap();
        assert_eq!(n.len(), bp.points.len());
        let expected = DVec3::new(0.5, 0.0, -1.0).normalize();
        for ni in &n {
            assert!(ni.dot(expected) > 0.999, "{ni}");
        }
        assert!(DepthImage::new(3, 3, vec![0.0; 8]).is_err());
        assert!(backproject(&d, &cam, Some(&[true; 3])).is_err());
    }
}
