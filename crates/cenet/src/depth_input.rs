//! The depth input of CENet (paper, "Depth Data Preparation", eq. 8): holes filled by nearest
//! neighbour, then every value replaced by its difference to the mean of its neighbourhood.
use std::collections::VecDeque;

use glam::DVec2;

use crate::{CenetError, CropTransform};

/// Fills zero (missing) depth values with the value of the nearest valid pixel, nearest in
/// steps of the 4-neighbourhood (a breadth-first flood from all valid pixels at once; ties go to
/// the neighbour reached first, scanning left, right, up, down). Errors when no pixel is valid.
pub fn fill_holes_nearest(
    depth: &mut [f32],
    width: usize,
    height: usize,
) -> Result<(), CenetError> {
    if depth.len() != width * height {
        return Err(CenetError::ImageSize {
            width,
            height,
            len: depth.len(),
            expected: width * height,
        });
    }
    let mut queue: VecDeque<usize> = (0..depth.len()).filter(|&i| depth[i] > 0.0).collect();
    if queue.is_empty() {
        return Err(CenetError::Prediction(
            "depth crop has no valid pixel".into(),
        ));
    }
    let mut done: Vec<bool> = depth.iter().map(|&d| d > 0.0).collect();
    while let Some(i) = queue.pop_front() {
        let (x, y) = (i % width, i / width);
        let mut visit = |j: usize| {
            if !done[j] {
                done[j] = true;
                depth[j] = depth[i];
                queue.push_back(j);
            }
        };
        if x > 0 {
            visit(i - 1);
        }
        if x + 1 < width {
            visit(i + 1);
        }
        if y > 0 {
            visit(i - width);
        }
        if y + 1 < height {
            visit(i + width);
        }
    }
    Ok(())
}

/// Eq. 8: `I(i, j) − mean of I over the (2T + 1)² window around (i, j)`; at the borders the
/// mean is over the part of the window inside the image. Summed-area table in f64.
pub fn local_mean_subtract(depth: &[f32], width: usize, height: usize, t: usize) -> Vec<f32> {
    let mut sat = vec![0.0f64; (width + 1) * (height + 1)];
    for y in 0..height {
        let mut row = 0.0;
        for x in 0..width {
            row += depth[y * width + x] as f64;
            sat[(y + 1) * (width + 1) + x + 1] = sat[y * (width + 1) + x + 1] + row;
        }
    }
    let mut out = vec![0.0f32; width * height];
    for y in 0..height {
        let (y0, y1) = (y.saturating_sub(t), (y + t + 1).min(height));
        for x in 0..width {
            let (x0, x1) = (x.saturating_sub(t), (x + t + 1).min(width));
            let s = sat[y1 * (width + 1) + x1]
                - sat[y0 * (width + 1) + x1]
                - sat[y1 * (width + 1) + x0]
                + sat[y0 * (width + 1) + x0];
            let mean = s / ((y1 - y0) * (x1 - x0)) as f64;
            out[y * width + x] = (depth[y * width + x] as f64 - mean) as f32;
        }
    }
    out
}

/// The network input of one depth crop (`size × size`, mm): nearest-pixel sampling of the depth
/// image through the crop transform (depth is not interpolated across edges), holes and
/// outside-image pixels filled by nearest neighbour, then eq. 8 with radius `t` (paper: 5).
pub fn prepare_depth_crop(
    depth_mm: &[f32],
    width: usize,
    height: usize,
    transform: &CropTransform,
    t: usize,
) -> Result<Vec<f32>, CenetError> {
    if depth_mm.len() != width * height {
        return Err(CenetError::ImageSize {
            width,
            height,
            len: depth_mm.len(),
            expected: width * height,
        });
    }
    transform.check()?;
    let n = transform.size;
    let mut crop = vec![0.0f32; n * n];
    for j in 0..n {
        for i in 0..n {
            let p = transform.to_image(DVec2::new(i as f64, j as f64)).round();
            if p.x >= 0.0 && p.y >= 0.0 && (p.x as usize) < width && (p.y as usize) < height {
                let d = depth_mm[p.y as usize * width + p.x as usize];
                crop[j * n + i] = if d.is_finite() && d > 0.0 { d } else { 0.0 };
            }
        }
    }
    fill_holes_nearest(&mut crop, n, n)?;
    Ok(local_mean_subtract(&crop, n, n, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn holes_take_the_nearest_valid_value() {
        let (w, h) = (7, 5);
        let mut d = vec![0.0f32; w * h];
        d[0] = 100.0; // top-left
        d[w * h - 1] = 900.0; // bottom-right
        fill_holes_nearest(&mut d, w, h).unwrap();
        for y in 0..h {
            for x in 0..w {
                let to_a = x + y;
                let to_b = (w - 1 - x) + (h - 1 - y);
                let v = d[y * w + x];
                if to_a < to_b {
                    assert_eq!(v, 100.0, "{x},{y}");
                } else if to_b < to_a {
                    assert_eq!(v, 900.0, "{x},{y}");
                }
            }
        }
        assert!(fill_holes_nearest(&mut [0.0; 4], 2, 2).is_err());
        assert!(fill_holes_nearest(&mut [0.0; 3], 2, 2).is_err());
    }

    #[test]
    fn local_mean_matches_a_direct_sum() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (w, h, t) = (19, 13, 5);
        let d: Vec<f32> = (0..w * h)
            .map(|_| rng.random_range(300.0..1500.0))
            .collect();
        let out = local_mean_subtract(&d, w, h, t);
        for y in 0..h {
            for x in 0..w {
                let (mut s, mut c) = (0.0f64, 0usize);
                for yy in y.saturating_sub(t)..(y + t + 1).min(h) {
                    for xx in x.saturating_sub(t)..(x + t + 1).min(w) {
                        s += d[yy * w + xx] as f64;
                        c += 1;
                    }
                }
                let want = d[y * w + x] as f64 - s / c as f64;
                assert!((out[y * w + x] as f64 - want).abs() < 1e-3);
            }
        }
        // A constant (or any affine-in-a-window) depth maps to zero away from the borders.
        let flat = vec![777.0f32; w * h];
        assert!(local_mean_subtract(&flat, w, h, t)
            .iter()
            .all(|v| v.abs() < 1e-3));
    }

    #[test]
    fn depth_crop_fills_outside_and_normalises() {
        let (w, h) = (32, 24);
        let depth: Vec<f32> = (0..w * h)
            .map(|i| if i % 5 == 0 { 0.0 } else { 800.0 })
            .collect();
        let t = CropTransform::square(&[-10.0, 2.0, 20.0, 20.0], 16, 1.0).unwrap();
        let crop = prepare_depth_crop(&depth, w, h, &t, 5).unwrap();
        assert_eq!(crop.len(), 256);
        assert!(
            crop.iter().all(|v| v.abs() < 1e-3),
            "constant depth after filling"
        );
        let empty = vec![0.0f32; w * h];
        assert!(prepare_depth_crop(&empty, w, h, &t, 5).is_err());
    }
}
