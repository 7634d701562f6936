//! Photometric augmentation of rendered crops (paper, "RGB Data Preparation": the colour
//! augmentations of the backbone): white balance, brightness, contrast, saturation, hue,
//! Gaussian noise, blur.
use rand::Rng;

/// Ranges of the photometric augmentation (the `sampler.photometric` of a training config:
/// every field optional, defaults as [`Photometric::default`]).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Photometric {
    /// Added brightness, ± this (0..1 scale).
    pub brightness: f32,
    /// Contrast factor in 1 ± this.
    pub contrast: f32,
    /// Saturation factor in 1 ± this.
    pub saturation: f32,
    /// Hue rotation, ± this many turns.
    pub hue: f32,
    /// Gaussian noise σ up to this (0..1 scale).
    pub noise: f32,
    /// Probability of a 3×3 box blur.
    pub blur: f64,
    /// White balance: each channel is scaled by its own factor in 1 ± this (0 draws nothing,
    /// so a stream of samples without it is unchanged).
    pub white_balance: f32,
    /// Rendered, not applied to the image: each sample's light gets a Blinn-Phong highlight
    /// ([`dpod_render::Light::specular`]) of strength uniform in `0..specular` and exponent
    /// 2^(2..7) (0, the default, draws nothing, so a stream of samples without it is
    /// unchanged). Not serialised at 0, so the config of a run from before it compares
    /// equal on `--resume`.
    #[serde(skip_serializing_if = "is_zero")]
    pub specular: f32,
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

impl Default for Photometric {
    fn default() -> Self {
        Self {
            brightness: 0.2,
            contrast: 0.3,
            saturation: 0.3,
            hue: 0.04,
            noise: 0.03,
            blur: 0.3,
            white_balance: 0.0,
            specular: 0.0,
        }
    }
}

impl Photometric {
    /// No augmentation: the image is left as it is.
    pub const NONE: Self = Self {
        brightness: 0.0,
        contrast: 0.0,
        saturation: 0.0,
        hue: 0.0,
        noise: 0.0,
        blur: 0.0,
        white_balance: 0.0,
        specular: 0.0,
    };

    /// Every range finite and non-negative, `blur` a probability; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("brightness", self.brightness),
            ("contrast", self.contrast),
            ("saturation", self.saturation),
            ("hue", self.hue),
            ("noise", self.noise),
            ("white_balance", self.white_balance),
            ("specular", self.specular),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, not {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.blur) {
            return Err(format!(
                "blur must be a probability in [0, 1], not {}",
                self.blur
            ));
        }
        for (name, v) in [
            ("contrast", self.contrast),
            ("saturation", self.saturation),
            ("white_balance", self.white_balance),
        ] {
            if v > 1.0 {
                return Err(format!(
                    "{name} must be at most 1 (its factors 1 ± {name} stay >= 0), not {v}"
                ));
            }
        }
        Ok(())
    }
}

fn gaussian(rng: &mut impl Rng) -> f32 {
    // Box–Muller.
    let u1: f32 = rng.random_range(f32::EPSILON..1.0);
    let u2: f32 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Applies a random photometric augmentation to interleaved RGB (`w × h`) in place.
pub fn photometric(rgb: &mut [u8], w: usize, h: usize, p: &Photometric, rng: &mut impl Rng) {
    let b = rng.random_range(-p.brightness..=p.brightness);
    let c = 1.0 + rng.random_range(-p.contrast..=p.contrast);
    let s = 1.0 + rng.random_range(-p.saturation..=p.saturation);
    let hue = rng.random_range(-p.hue..=p.hue) * std::f32::consts::TAU;
    let sigma = rng.random_range(0.0..=p.noise);
    let gain: [f32; 3] = if p.white_balance > 0.0 {
        std::array::from_fn(|_| 1.0 + rng.random_range(-p.white_balance..=p.white_balance))
    } else {
        [1.0; 3]
    };
    // Hue rotation about the grey axis (a rotation in RGB space).
    let (cos, sin) = (hue.cos(), hue.sin());
    let k = (1.0 - cos) / 3.0;
    let q = (1.0f32 / 3.0).sqrt() * sin;
    let rot = [
        [cos + k, k - q, k + q],
        [k + q, cos + k, k - q],
        [k - q, k + q, cos + k],
    ];
    let mut px: Vec<[f32; 3]> = rgb
        .chunks_exact(3)
        .map(|v| {
            [
                gain[0] * v[0] as f32 / 255.0,
                gain[1] * v[1] as f32 / 255.0,
                gain[2] * v[2] as f32 / 255.0,
            ]
        })
        .collect();
    for v in px.iter_mut() {
        let r: [f32; 3] =
            std::array::from_fn(|i| rot[i][0] * v[0] + rot[i][1] * v[1] + rot[i][2] * v[2]);
        let grey = 0.299 * r[0] + 0.587 * r[1] + 0.114 * r[2];
        for i in 0..3 {
            let sat = grey + s * (r[i] - grey);
            v[i] = (sat - 0.5) * c + 0.5 + b;
        }
    }
    if rng.random_bool(p.blur) {
        let src = px.clone();
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0.0f32; 3];
                let mut n = 0.0;
                for yy in y.saturating_sub(1)..(y + 2).min(h) {
                    for xx in x.saturating_sub(1)..(x + 2).min(w) {
                        for i in 0..3 {
                            acc[i] += src[yy * w + xx][i];
                        }
                        n += 1.0;
                    }
                }
                px[y * w + x] = acc.map(|a| a / n);
            }
        }
    }
    for (out, v) in rgb.chunks_exact_mut(3).zip(&px) {
        for i in 0..3 {
            let noisy = v[i] + sigma * gaussian(rng);
            out[i] = (noisy.clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
}

/// A square `s × s` RGB crop whose pixels are `scale` camera pixels wide (`scale < 1`: the
/// target is smaller in the camera image than the crop), brought to the detail a crop cut
/// from the camera image has: area-averaged onto the camera's coarser grid of
/// `round(s · scale)` pixels a side, then bilinearly upsampled back, as `crop_rgb` resamples
/// a real image. `scale >= 1` leaves the crop alone.
pub fn camera_resolution(rgb: &mut [u8], s: usize, scale: f64) {
    assert_eq!(rgb.len(), s * s * 3, "an s × s RGB crop");
    if scale.is_nan() || scale >= 1.0 || s == 0 {
        return;
    }
    let m = ((s as f64 * scale).round() as usize).clamp(1, s);
    if m == s {
        return;
    }
    // Area average: crop pixel (x, y) lies in coarse pixel (x·m/s, y·m/s).
    let mut sum = vec![[0.0f32; 3]; m * m];
    let mut count = vec![0.0f32; m * m];
    for y in 0..s {
        for x in 0..s {
            let q = (y * m / s) * m + x * m / s;
            for c in 0..3 {
                sum[q][c] += rgb[(y * s + x) * 3 + c] as f32;
            }
            count[q] += 1.0;
        }
    }
    let coarse: Vec<[f32; 3]> = sum
        .iter()
        .zip(&count)
        .map(|(v, &n)| v.map(|a| a / n))
        .collect();
    // Bilinear upsampling, pixel centres aligned, edges clamped.
    let at = |u: usize| {
        let t = ((u as f64 + 0.5) * m as f64 / s as f64 - 0.5).clamp(0.0, (m - 1) as f64);
        let i = (t.floor() as usize).min(m - 1);
        (i, (i + 1).min(m - 1), (t - i as f64) as f32)
    };
    for y in 0..s {
        let (y0, y1, fy) = at(y);
        for x in 0..s {
            let (x0, x1, fx) = at(x);
            for c in 0..3 {
                let v = (1.0 - fy)
                    * ((1.0 - fx) * coarse[y0 * m + x0][c] + fx * coarse[y0 * m + x1][c])
                    + fy * ((1.0 - fx) * coarse[y1 * m + x0][c] + fx * coarse[y1 * m + x1][c]);
                rgb[(y * s + x) * 3 + c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn identity_settings_leave_the_image_alone() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let orig: Vec<u8> = (0..5 * 4 * 3).map(|i| (i * 37 % 256) as u8).collect();
        let mut img = orig.clone();
        photometric(&mut img, 5, 4, &Photometric::NONE, &mut rng);
        assert_eq!(img, orig);
        // Defaults change it, deterministically per seed.
        let (mut a, mut b) = (orig.clone(), orig.clone());
        photometric(
            &mut a,
            5,
            4,
            &Photometric::default(),
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(1),
        );
        photometric(
            &mut b,
            5,
            4,
            &Photometric::default(),
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(1),
        );
        assert_eq!(a, b);
        assert_ne!(a, orig);
    }

    #[test]
    fn white_balance_scales_each_channel_by_one_factor() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let orig: Vec<u8> = (0..7 * 5 * 3).map(|i| (40 + i * 13 % 160) as u8).collect();
        let wb = Photometric {
            white_balance: 0.2,
            ..Photometric::NONE
        };
        let mut img = orig.clone();
        photometric(&mut img, 7, 5, &wb, &mut rng);
        assert_ne!(img, orig);
        let mut gains = Vec::new();
        for c in 0..3 {
            let channel = |im: &[u8]| (0..35).map(|p| im[p * 3 + c] as f64).collect::<Vec<_>>();
            let (a, b) = (channel(&orig), channel(&img));
            let gain = b.iter().sum::<f64>() / a.iter().sum::<f64>();
            assert!((0.8 - 0.01..=1.2 + 0.01).contains(&gain), "gain {gain}");
            gains.push(gain);
            // One factor per channel: every pixel is the gain times the original, rounded.
            for (p, (x, y)) in a.iter().zip(&b).enumerate() {
                assert!(
                    (gain * x - y).abs() <= 1.0,
                    "channel {c}, pixel {p}: {x} -> {y}, gain {gain}"
                );
            }
        }
        // Each channel its own factor (not one brightness gain for all).
        assert!(
            gains.iter().any(|g| (g - gains[0]).abs() > 0.01),
            "{gains:?}"
        );
        assert!(wb.validate().is_ok());
        let bad = Photometric {
            white_balance: 1.5,
            ..wb
        };
        assert!(bad.validate().unwrap_err().contains("white_balance"));
        let bad = Photometric { blur: 1.5, ..wb };
        assert!(bad.validate().unwrap_err().contains("blur"));
        let bad = Photometric {
            noise: f32::NAN,
            ..wb
        };
        assert!(bad.validate().unwrap_err().contains("noise"));
    }

    #[test]
    fn camera_resolution_keeps_coarse_detail_and_removes_fine_detail() {
        let s = 32;
        // A checkerboard of single pixels (detail finer than any coarser grid) ...
        let fine: Vec<u8> = (0..s * s)
            .flat_map(|p| [if (p % s + p / s) % 2 == 0 { 200u8 } else { 40 }; 3])
            .collect();
        let mut img = fine.clone();
        camera_resolution(&mut img, s, 0.5);
        // ... averages to its mean grey.
        for v in &img {
            assert!((110..=130).contains(v), "{v}");
        }
        // A left/right split (coarse detail) stays: far from the edge unchanged.
        let split: Vec<u8> = (0..s * s)
            .flat_map(|p| [if p % s < s / 2 { 200u8 } else { 40 }; 3])
            .collect();
        let mut img = split.clone();
        camera_resolution(&mut img, s, 0.5);
        for y in 0..s {
            for x in (0..s / 2 - 3).chain(s / 2 + 3..s) {
                assert_eq!(img[(y * s + x) * 3], split[(y * s + x) * 3], "({x}, {y})");
            }
        }
        // A constant image stays, and scale >= 1 changes nothing.
        let mut flat = vec![77u8; s * s * 3];
        camera_resolution(&mut flat, s, 0.3);
        assert!(flat.iter().all(|&v| v == 77));
        let mut img = fine.clone();
        camera_resolution(&mut img, s, 1.0);
        assert_eq!(img, fine);
    }
}
