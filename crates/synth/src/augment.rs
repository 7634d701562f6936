//! Photometric augmentation of rendered crops (paper, "RGB Data Preparation": the colour
//! augmentations of the backbone): white balance, brightness, contrast, saturation, hue,
//! Gaussian noise, blur, and the camera's own blur.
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
    /// The camera's own softness (optics, demosaicing): applied last, after the noise, which
    /// it smooths as a camera's processing does, a Gaussian blur of σ uniform in
    /// `0..camera_blur` camera pixels, i.e. σ / `camera_px` pixels of an image whose pixels
    /// span `camera_px` camera pixels (a crop of a target far larger in the camera image than
    /// the crop is blurred less). Real LM-O crops are far smoother than rendered ones: in the
    /// interior of the cat's crops (1.07 camera pixels per crop pixel in median) the RMS
    /// Laplacian is 0.025 real, 0.069 rendered without noise or blur, 0.023 rendered and
    /// blurred by σ = 1 crop pixel. 0 (the default) draws nothing, so a stream of samples
    /// without it is unchanged; not serialised at 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub camera_blur: f32,
    /// Rendered, not applied to the image: the light's ambient term is uniform in
    /// `ambient[0]..ambient[1]` (a flatter shading with a larger ambient share, as under the
    /// diffuse room light of LM-O's captures, whose models' colours already hold some of the
    /// capture's shading). Not serialised at its default, and drawn with the same random
    /// numbers whatever the range, so older configs keep their sample streams.
    #[serde(skip_serializing_if = "is_default_ambient")]
    pub ambient: [f64; 2],
    /// Rendered: the light's diffuse grey level, uniform in `diffuse[0]..diffuse[1]` (as
    /// `ambient`).
    #[serde(skip_serializing_if = "is_default_diffuse")]
    pub diffuse: [f64; 2],
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

/// The ambient term's range before it was configurable.
pub const DEFAULT_AMBIENT: [f64; 2] = [0.15, 0.5];
/// The diffuse grey level's range before it was configurable.
pub const DEFAULT_DIFFUSE: [f64; 2] = [0.4, 0.9];

fn is_default_ambient(v: &[f64; 2]) -> bool {
    *v == DEFAULT_AMBIENT
}

fn is_default_diffuse(v: &[f64; 2]) -> bool {
    *v == DEFAULT_DIFFUSE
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
            camera_blur: 0.0,
            ambient: DEFAULT_AMBIENT,
            diffuse: DEFAULT_DIFFUSE,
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
        camera_blur: 0.0,
        ambient: DEFAULT_AMBIENT,
        diffuse: DEFAULT_DIFFUSE,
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
            ("camera_blur", self.camera_blur),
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
        for (name, [lo, hi]) in [("ambient", self.ambient), ("diffuse", self.diffuse)] {
            if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo < hi && hi <= 2.0) {
                return Err(format!(
                    "{name} must be a range [low, high] with 0 <= low < high <= 2, not [{lo}, {hi}]"
                ));
            }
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

/// Applies a random photometric augmentation to interleaved RGB (`w × h`) in place; each
/// pixel spans `camera_px` camera pixels (for [`Photometric::camera_blur`]; a crop's scale,
/// the inverse of a letterboxed scene's).
pub fn photometric(
    rgb: &mut [u8],
    w: usize,
    h: usize,
    p: &Photometric,
    camera_px: f64,
    rng: &mut impl Rng,
) {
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
    // Noise, then the camera's blur (where drawn), then quantisation.
    for v in px.iter_mut() {
        for c in v.iter_mut() {
            *c += sigma * gaussian(rng);
        }
    }
    if p.camera_blur > 0.0 {
        let sigma_cam = rng.random_range(0.0..p.camera_blur) as f64;
        gaussian_blur(&mut px, w, h, sigma_cam / camera_px.max(1e-6));
    }
    for (out, v) in rgb.chunks_exact_mut(3).zip(&px) {
        for i in 0..3 {
            out[i] = (v[i].clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
}

/// Separable Gaussian blur of standard deviation `sigma` pixels (taps to ±⌈3σ⌉, normalised;
/// edge pixels repeated beyond the border, so a constant image stays constant). Below 0.05
/// pixels it leaves the image alone.
fn gaussian_blur(px: &mut [[f32; 3]], w: usize, h: usize, sigma: f64) {
    if sigma.is_nan() || sigma < 0.05 || w == 0 || h == 0 {
        return;
    }
    let r = (3.0 * sigma).ceil() as isize;
    let taps: Vec<f64> = (-r..=r)
        .map(|d| (-(d * d) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f64 = taps.iter().sum();
    let taps: Vec<f32> = taps.iter().map(|t| (t / norm) as f32).collect();
    let pass = |src: &[[f32; 3]], len: usize, at: &dyn Fn(usize, usize) -> usize, lines: usize| {
        let mut out = vec![[0.0f32; 3]; src.len()];
        for line in 0..lines {
            for i in 0..len {
                let mut acc = [0.0f32; 3];
                for (k, t) in taps.iter().enumerate() {
                    let j = (i as isize + k as isize - r).clamp(0, len as isize - 1) as usize;
                    let v = src[at(line, j)];
                    for c in 0..3 {
                        acc[c] += t * v[c];
                    }
                }
                out[at(line, i)] = acc;
            }
        }
        out
    };
    let rows = pass(px, w, &|y, x| y * w + x, h);
    let cols = pass(&rows, h, &|x, y| y * w + x, w);
    px.copy_from_slice(&cols);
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
        photometric(&mut img, 5, 4, &Photometric::NONE, 1.0, &mut rng);
        assert_eq!(img, orig);
        // Defaults change it, deterministically per seed.
        let (mut a, mut b) = (orig.clone(), orig.clone());
        photometric(
            &mut a,
            5,
            4,
            &Photometric::default(),
            1.0,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(1),
        );
        photometric(
            &mut b,
            5,
            4,
            &Photometric::default(),
            1.0,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(1),
        );
        assert_eq!(a, b);
        assert_ne!(a, orig);
    }

    /// `camera_blur`: an impulse spreads over σ = σ_cam / camera_px pixels (its second
    /// moment), a constant image stays constant, the mean is kept, and without it the image
    /// and the random stream are what they were; negative or NaN values are refused.
    #[test]
    fn camera_blur_spreads_by_the_camera_sigma_over_the_pixel_scale() {
        let (w, h) = (41, 41);
        let mut impulse = vec![0u8; w * h * 3];
        let centre = (20 * w + 20) * 3;
        impulse[centre..centre + 3].copy_from_slice(&[255, 255, 255]);
        let cb = Photometric {
            camera_blur: 4.0,
            ..Photometric::NONE
        };
        // The spread (RMS distance along x) of an impulse's light.
        let spread = |img: &[u8]| {
            let mass: f64 = (0..w * h).map(|p| img[p * 3] as f64).sum();
            let var: f64 = (0..w * h)
                .map(|p| img[p * 3] as f64 * ((p % w) as f64 - 20.0).powi(2))
                .sum::<f64>()
                / mass;
            (var.sqrt(), mass)
        };
        // The kernel: σ = 1.5 pixels spreads an impulse by 1.5 and keeps its mass.
        let mut px: Vec<[f32; 3]> = impulse
            .chunks_exact(3)
            .map(|v| [v[0] as f32, v[1] as f32, v[2] as f32])
            .collect();
        gaussian_blur(&mut px, w, h, 1.5);
        let mass: f32 = px.iter().map(|v| v[0]).sum();
        let var: f32 = px
            .iter()
            .enumerate()
            .map(|(p, v)| v[0] * ((p % w) as f32 - 20.0).powi(2))
            .sum::<f32>()
            / mass;
        assert!((var.sqrt() - 1.5).abs() < 0.03, "spread {}", var.sqrt());
        assert!((mass - 255.0).abs() < 0.01, "mass {mass}");
        // Through `photometric`: the same draw (the same seed) spreads half as far where each
        // pixel spans two camera pixels.
        let run = |camera_px: f64| {
            let mut img = impulse.clone();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            photometric(&mut img, w, h, &cb, camera_px, &mut rng);
            assert_eq!(img[centre], img[centre + 1], "every channel alike");
            spread(&img)
        };
        // (The tails below half a grey level round to 0, so the u8 image's mass is not kept.)
        let ((s1, _), (s2, _)) = (run(1.0), run(2.0));
        assert!(s1 > 1.2 && s1 < 4.0, "the seed's σ in 0..4 shows: {s1}");
        assert!((s1 / s2 - 2.0).abs() < 0.2, "spreads {s1} and {s2}");
        let mut flat = vec![90u8; 9 * 7 * 3];
        photometric(
            &mut flat,
            9,
            7,
            &cb,
            1.0,
            &mut rand_chacha::ChaCha8Rng::seed_from_u64(2),
        );
        assert!(
            flat.iter().all(|&v| v == 90),
            "a constant image stays constant"
        );
        // Off: the image and the stream as without the field.
        let orig: Vec<u8> = (0..6 * 5 * 3).map(|i| (i * 53 % 256) as u8).collect();
        let (mut a, mut ra) = (orig.clone(), rand_chacha::ChaCha8Rng::seed_from_u64(8));
        let (mut b, mut rb) = (orig.clone(), rand_chacha::ChaCha8Rng::seed_from_u64(8));
        photometric(&mut a, 6, 5, &Photometric::default(), 1.0, &mut ra);
        photometric(&mut b, 6, 5, &Photometric::default(), 3.0, &mut rb);
        assert_eq!(a, b, "camera_px matters only with camera_blur");
        assert_eq!(ra.random::<u64>(), rb.random::<u64>());
        for bad in [-1.0, f32::NAN] {
            let p = Photometric {
                camera_blur: bad,
                ..Photometric::default()
            };
            assert!(p.validate().unwrap_err().contains("camera_blur"));
        }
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
        photometric(&mut img, 7, 5, &wb, 1.0, &mut rng);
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
