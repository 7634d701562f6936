//! Square crops of a detection box (paper, "Implementation Details"): the shorter side of the
//! box is padded to the longer one around the box centre, and the square is resized to the
//! network's input size, preserving the aspect ratio.
use glam::DVec2;

use crate::CenetError;

/// ImageNet channel means and standard deviations (RGB in 0..1), used by torchvision's
/// pretrained encoders.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Largest magnitude of a box coordinate [`CropTransform::square`] accepts (px): far beyond
/// any image, and small enough that crop ↔ image arithmetic keeps sub-pixel precision.
pub const MAX_BOX_COORDINATE: f64 = 1e9;

/// Largest crop side (pixels) a transform may ask for.
pub const MAX_CROP_SIZE: usize = 4096;

/// Most sub-samples per crop pixel and axis in [`crop_rgb`]: beyond 16 image pixels per crop
/// pixel the `16 × 16` grid still averages the footprint, and the cost per crop stays bounded
/// however large the box (a 1e12 px box would otherwise ask for 1e20 samples per pixel).
pub const MAX_SUBSAMPLES: usize = 16;

/// A detection box in image pixels, BOP style: `[x, y, w, h]` with the box spanning
/// `x ..= x + w` and `y ..= y + h` in pixel-centre coordinates.
pub type CropBox = [f64; 4];

/// The affine map between crop pixels and image pixels: crop pixel centre `(i, j)` lies at
/// image coordinates `offset + scale · (i, j)` (pixel centres at integer coordinates, as in the
/// rest of dpod).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropTransform {
    pub scale: f64,
    pub offset: DVec2,
    /// Side of the square crop, pixels.
    pub size: usize,
}

impl CropTransform {
    /// The square crop of `size`² pixels centred on `bbox`, side `max(w, h)` (at least one
    /// pixel), optionally enlarged by `margin` (1.0 = none). Errors on a non-finite or
    /// negative box, a box coordinate beyond ±[`MAX_BOX_COORDINATE`] px, a margin that is not
    /// in `(0, 1e3]`, or a size of 0 or above [`MAX_CROP_SIZE`]. A zero-size box gives a
    /// one-pixel crop; a box partly or wholly outside the image is fine (see [`crop_rgb`]).
    pub fn square(bbox: &CropBox, size: usize, margin: f64) -> Result<Self, CenetError> {
        let [x, y, w, h] = *bbox;
        if !bbox
            .iter()
            .all(|v| v.is_finite() && v.abs() <= MAX_BOX_COORDINATE)
            || w < 0.0
            || h < 0.0
            || size == 0
            || size > MAX_CROP_SIZE
            || !(margin > 0.0 && margin <= 1e3)
        {
            return Err(CenetError::BadBox(*bbox));
        }
        let side = (w.max(h) + 1.0) * margin;
        let centre = DVec2::new(x + w / 2.0, y + h / 2.0);
        let scale = side / size as f64;
        let offset = centre - scale * (size as f64 - 1.0) / 2.0;
        Ok(Self {
            scale,
            offset,
            size,
        })
    }

    /// Checks a transform built by hand (its fields are public): finite, positive scale,
    /// offset and extent within ±[`MAX_BOX_COORDINATE`] (a little more for the margin), size
    /// in `1..=MAX_CROP_SIZE`.
    pub fn check(&self) -> Result<(), CenetError> {
        let lim = 2e3 * MAX_BOX_COORDINATE;
        let side = self.scale * self.size as f64;
        let ok = self.scale.is_finite()
            && self.scale > 0.0
            && self.offset.is_finite()
            && self.offset.abs().max_element() <= lim
            && side <= lim
            && (1..=MAX_CROP_SIZE).contains(&self.size);
        if ok {
            Ok(())
        } else {
            Err(CenetError::BadBox([
                self.offset.x,
                self.offset.y,
                side,
                side,
            ]))
        }
    }

    /// Image coordinates of crop coordinates.
    pub fn to_image(&self, crop: DVec2) -> DVec2 {
        self.offset + self.scale * crop
    }

    /// Crop coordinates of image coordinates.
    pub fn to_crop(&self, image: DVec2) -> DVec2 {
        (image - self.offset) / self.scale
    }

    /// Intrinsics `(fx, fy, cx, cy)` of the virtual camera that sees exactly the crop, from the
    /// image camera's: rendering with them gives crop-aligned images.
    pub fn crop_intrinsics(&self, fx: f64, fy: f64, cx: f64, cy: f64) -> (f64, f64, f64, f64) {
        (
            fx / self.scale,
            fy / self.scale,
            (cx - self.offset.x) / self.scale,
            (cy - self.offset.y) / self.scale,
        )
    }
}

/// Bilinear sample of an interleaved 8-bit RGB image at image coordinates `p` (pixel centres at
/// integers); outside the image the colour is black.
fn sample_rgb(rgb: &[u8], width: usize, height: usize, p: DVec2) -> [f32; 3] {
    let (x0, y0) = (p.x.floor(), p.y.floor());
    let (fx, fy) = ((p.x - x0) as f32, (p.y - y0) as f32);
    let mut out = [0.0f32; 3];
    for (dy, wy) in [(0i64, 1.0 - fy), (1, fy)] {
        for (dx, wx) in [(0i64, 1.0 - fx), (1, fx)] {
            let (xx, yy) = (x0 as i64 + dx, y0 as i64 + dy);
            if xx < 0 || yy < 0 || xx >= width as i64 || yy >= height as i64 {
                continue;
            }
            let i = (yy as usize * width + xx as usize) * 3;
            for c in 0..3 {
                out[c] += wx * wy * rgb[i + c] as f32;
            }
        }
    }
    out
}

/// The network input of one RGB crop: planar `3 × size × size`, ImageNet-normalised
/// (`(x / 255 − mean) / std`), black outside the image. Downscaling averages the bilinear
/// samples of a `k × k` grid per crop pixel, `k = min(ceil(scale), MAX_SUBSAMPLES)`, to
/// avoid aliasing. The crop is clamped against the image first: crop pixels whose footprint
/// misses the image are black without sampling, so the cost is at most `size² · k²` samples
/// and a box far outside the image costs `size²`.
pub fn crop_rgb(
    rgb: &[u8],
    width: usize,
    height: usize,
    t: &CropTransform,
) -> Result<Vec<f32>, CenetError> {
    if rgb.len() != width * height * 3 {
        return Err(CenetError::ImageSize {
            width,
            height,
            len: rgb.len(),
            expected: width * height * 3,
        });
    }
    t.check()?;
    let n = t.size;
    let k = (t.scale.ceil().max(1.0) as usize).min(MAX_SUBSAMPLES);
    let black: [f32; 3] = std::array::from_fn(|c| -IMAGENET_MEAN[c] / IMAGENET_STD[c]);
    let mut out = vec![0.0f32; 3 * n * n];
    for (c, plane) in out.chunks_exact_mut(n * n).enumerate() {
        plane.fill(black[c]);
    }
    // Crop pixels whose footprint (± half a crop pixel, + one image pixel of bilinear
    // support) misses the image: the range of i (or j) that can touch 0..width (0..height).
    let span = |len: usize, off: f64| -> (usize, usize) {
        let lo = ((-1.0 - off) / t.scale - 0.5).floor();
        let hi = ((len as f64 - off) / t.scale + 0.5).ceil();
        let clamp = |v: f64| v.clamp(0.0, n as f64) as usize;
        (clamp(lo), clamp(hi + 1.0))
    };
    let (i0, i1) = span(width, t.offset.x);
    let (j0, j1) = span(height, t.offset.y);
    for j in j0..j1 {
        for i in i0..i1 {
            let mut acc = [0.0f32; 3];
            for sj in 0..k {
                for si in 0..k {
                    // Sub-sample positions spread evenly over the crop pixel's footprint.
                    let d = DVec2::new(
                        (si as f64 + 0.5) / k as f64 - 0.5,
                        (sj as f64 + 0.5) / k as f64 - 0.5,
                    );
                    let p = t.to_image(DVec2::new(i as f64, j as f64) + d);
                    let s = sample_rgb(rgb, width, height, p);
                    for c in 0..3 {
                        acc[c] += s[c];
                    }
                }
            }
            for c in 0..3 {
                let v = acc[c] / (k * k) as f32 / 255.0;
                out[c * n * n + j * n + i] = (v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_crop_pads_the_short_side_around_the_centre() {
        let t = CropTransform::square(&[100.0, 50.0, 63.0, 31.0], 128, 1.0).unwrap();
        // Side 64 pixels for 128 crop pixels.
        assert!((t.scale - 0.5).abs() < 1e-12);
        let centre = t.to_image(DVec2::splat(127.0 / 2.0));
        assert!((centre - DVec2::new(131.5, 65.5)).length() < 1e-12);
        // Round trip.
        let p = DVec2::new(17.25, 99.5);
        assert!((t.to_crop(t.to_image(p)) - p).length() < 1e-12);
        // The crop spans the long side exactly: first and last crop pixels at the box ends
        // (to within half a crop pixel).
        let first = t.to_image(DVec2::ZERO);
        let last = t.to_image(DVec2::splat(127.0));
        assert!((first.x - 100.0).abs() <= 0.5 * t.scale + 1e-9, "{first}");
        assert!((last.x - 163.0).abs() <= 0.5 * t.scale + 1e-9, "{last}");
        assert!(CropTransform::square(&[0.0, 0.0, f64::NAN, 1.0], 128, 1.0).is_err());
        assert!(CropTransform::square(&[0.0, 0.0, -1.0, 1.0], 128, 1.0).is_err());
    }

    #[test]
    fn crop_intrinsics_project_like_the_transform() {
        let t = CropTransform::square(&[210.0, 140.0, 80.0, 120.0], 128, 1.2).unwrap();
        let (fx, fy, cx, cy) = (572.4, 573.6, 325.3, 242.0);
        let (cfx, cfy, ccx, ccy) = t.crop_intrinsics(fx, fy, cx, cy);
        let p = glam::DVec3::new(31.0, -12.0, 700.0);
        let img = DVec2::new(fx * p.x / p.z + cx, fy * p.y / p.z + cy);
        let crop = DVec2::new(cfx * p.x / p.z + ccx, cfy * p.y / p.z + ccy);
        assert!((t.to_crop(img) - crop).length() < 1e-9);
    }

    #[test]
    fn crop_of_a_constant_image_is_constant_and_black_outside() {
        let (w, h) = (40usize, 30usize);
        let rgb = vec![200u8; w * h * 3];
        let t = CropTransform::square(&[10.0, 10.0, 20.0, 10.0], 16, 1.0).unwrap();
        let out = crop_rgb(&rgb, w, h, &t).unwrap();
        for c in 0..3 {
            let want = (200.0 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            for v in &out[c * 256..(c + 1) * 256] {
                assert!((v - want).abs() < 1e-5);
            }
        }
        // A box hanging over the left edge: its left crop columns are black.
        let t = CropTransform::square(&[-30.0, 5.0, 20.0, 20.0], 16, 1.0).unwrap();
        let out = crop_rgb(&rgb, w, h, &t).unwrap();
        let black = (0.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0];
        assert!((out[0] - black).abs() < 1e-5);
        assert!(crop_rgb(&rgb[1..], w, h, &t).is_err());
    }

    /// Issue 18: boxes far outside the image, huge, NaN or empty end quickly with an error or
    /// a clamped crop.
    #[test]
    fn hostile_boxes_end_quickly() {
        let (w, h) = (640usize, 480usize);
        let rgb = vec![100u8; w * h * 3];
        let black: Vec<f32> = (0..3)
            .map(|c| -IMAGENET_MEAN[c] / IMAGENET_STD[c])
            .collect();
        let t0 = std::time::Instant::now();
        for bbox in [
            [1e12, 1e12, 50.0, 50.0],
            [0.0, 0.0, 1e12, 1e12],
            [-1e12, -1e12, 1e12, 1e12],
            [f64::NAN, 0.0, 10.0, 10.0],
            [0.0, 0.0, f64::INFINITY, 10.0],
            [0.0, 0.0, f64::MAX, f64::MAX],
            [1e300, -1e300, 1e300, 1e300],
            [0.0, 0.0, -1.0, 5.0],
        ] {
            assert!(CropTransform::square(&bbox, 128, 1.0).is_err(), "{bbox:?}");
        }
        assert!(CropTransform::square(&[0.0, 0.0, 10.0, 10.0], 128, f64::NAN).is_err());
        assert!(CropTransform::square(&[0.0, 0.0, 10.0, 10.0], 128, f64::INFINITY).is_err());
        assert!(CropTransform::square(&[0.0, 0.0, 10.0, 10.0], usize::MAX, 1.0).is_err());
        // Entirely outside the image (but in range): black, quickly.
        for bbox in [
            [1e8, 1e8, 50.0, 50.0],
            [-5e8, 200.0, 100.0, 100.0],
            [700.0, 0.0, 30.0, 30.0],
        ] {
            let t = CropTransform::square(&bbox, 128, 1.0).unwrap();
            let out = crop_rgb(&rgb, w, h, &t).unwrap();
            assert!(out
                .chunks_exact(128 * 128)
                .zip(&black)
                .all(|(p, b)| p.iter().all(|v| v == b)));
            // No depth pixel in the crop: an error, not a crop of made-up values.
            assert!(crate::prepare_depth_crop(&vec![500.0; w * h], w, h, &t, 5).is_err());
        }
        // Huge boxes (up to 1e9 px), zero-size boxes: finite crops, bounded cost.
        for bbox in [
            [0.0, 0.0, 1e9, 1e9],
            [-5e8, -5e8, 1e9, 1e9],
            [100.0, 100.0, 0.0, 0.0],
            [-1e9, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1e5, 3.0],
        ] {
            let t = CropTransform::square(&bbox, 128, 1.2).unwrap();
            let out = crop_rgb(&rgb, w, h, &t).unwrap();
            assert!(out.iter().all(|v| v.is_finite()), "{bbox:?}");
        }
        // A hand-made transform with a bad field is refused.
        let mut t = CropTransform::square(&[0.0, 0.0, 10.0, 10.0], 16, 1.0).unwrap();
        t.scale = f64::NAN;
        assert!(crop_rgb(&rgb, w, h, &t).is_err());
        t.scale = 1.0;
        t.size = usize::MAX / 4;
        assert!(crop_rgb(&rgb, w, h, &t).is_err());
        assert!(crate::prepare_depth_crop(&vec![500.0; w * h], w, h, &t, 5).is_err());
        t.size = 16;
        t.offset = DVec2::new(f64::INFINITY, 0.0);
        assert!(crop_rgb(&rgb, w, h, &t).is_err());
        assert!(t0.elapsed().as_secs_f64() < 5.0, "{:?}", t0.elapsed());
    }

    #[test]
    fn crop_matches_direct_sampling_of_a_gradient() {
        // A linear image is reproduced exactly by bilinear sampling (inside the image).
        let (w, h) = (64usize, 48usize);
        let mut rgb = vec![0u8; w * h * 3];
        for y in 0..h {
            for x in 0..w {
                rgb[(y * w + x) * 3] = (x * 3) as u8;
                rgb[(y * w + x) * 3 + 1] = (y * 4) as u8;
            }
        }
        let t = CropTransform::square(&[10.0, 8.0, 30.0, 30.0], 24, 1.0).unwrap();
        let out = crop_rgb(&rgb, w, h, &t).unwrap();
        for j in 0..24 {
            for i in 0..24 {
                let p = t.to_image(DVec2::new(i as f64, j as f64));
                let want_r = (p.x * 3.0) as f32 / 255.0;
                let got_r = out[j * 24 + i] * IMAGENET_STD[0] + IMAGENET_MEAN[0];
                assert!(
                    (got_r - want_r).abs() < 2e-3,
                    "{i},{j}: {got_r} vs {want_r}"
                );
                let want_g = (p.y * 4.0) as f32 / 255.0;
                let got_g = out[576 + j * 24 + i] * IMAGENET_STD[1] + IMAGENET_MEAN[1];
                assert!((got_g - want_g).abs() < 2e-3);
            }
        }
    }
}
