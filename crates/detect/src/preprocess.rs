//! Images into the network input: letterboxed (aspect kept, centred, the margin at the
//! normalised value 0, i.e. the mean colour), area-averaged when shrinking, normalised with
//! ImageNet mean / std as CENet's crops are.
use image::RgbImage;

use crate::DetectorConfig;

/// ImageNet statistics (the same normalisation as CENet's input).
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Image pixels ↔ network-input pixels: `input = image * scale + pad`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Letterbox {
    pub scale: f64,
    pub pad: [f64; 2],
}

impl Letterbox {
    /// The letterbox of an `width × height` image in the config's input.
    pub fn new(cfg: &DetectorConfig, width: u32, height: u32) -> Self {
        let (iw, ih) = (cfg.input_width as f64, cfg.input_height as f64);
        let scale = (iw / width as f64).min(ih / height as f64);
        Self {
            scale,
            pad: [
                0.5 * (iw - width as f64 * scale),
                0.5 * (ih - height as f64 * scale),
            ],
        }
    }

    /// A network-input box `[x0, y0, x1, y1]` in image pixels.
    pub fn to_image(&self, b: [f32; 4]) -> [f32; 4] {
        let f = |v: f32, d: usize| ((v as f64 - self.pad[d]) / self.scale) as f32;
        [f(b[0], 0), f(b[1], 1), f(b[2], 0), f(b[3], 1)]
    }
}

/// Normalised planar input `3 × input_height × input_width` of interleaved RGB `rgb`
/// (`width × height`), with its letterbox. Each input pixel averages the image pixels its
/// footprint covers (bilinear when enlarging).
pub fn letterbox_input(
    cfg: &DetectorConfig,
    rgb: &[u8],
    width: u32,
    height: u32,
) -> (Vec<f32>, Letterbox) {
    let lb = Letterbox::new(cfg, width, height);
    let (iw, ih) = (cfg.input_width, cfg.input_height);
    let (w, h) = (width as usize, height as usize);
    let mut out = vec![0.0f32; 3 * iw * ih];
    let inv = 1.0 / lb.scale;
    for y in 0..ih {
        let sy0 = (y as f64 - lb.pad[1]) * inv;
        let sy1 = (y as f64 + 1.0 - lb.pad[1]) * inv;
        if sy1 <= 0.0 || sy0 >= h as f64 {
            continue;
        }
        for x in 0..iw {
            let sx0 = (x as f64 - lb.pad[0]) * inv;
            let sx1 = (x as f64 + 1.0 - lb.pad[0]) * inv;
            if sx1 <= 0.0 || sx0 >= w as f64 {
                continue;
            }
            let mut acc = [0.0f64; 3];
            if inv > 1.0 {
                // Shrinking: the mean over the footprint (whole pixels it touches, weighted by
                // overlap).
                let (ya, yb) = (sy0.max(0.0), sy1.min(h as f64));
                let (xa, xb) = (sx0.max(0.0), sx1.min(w as f64));
                let mut wsum = 0.0;
                for py in ya.floor() as usize..(yb.ceil() as usize).min(h) {
                    let wy = (yb.min(py as f64 + 1.0) - ya.max(py as f64)).max(0.0);
                    for px in xa.floor() as usize..(xb.ceil() as usize).min(w) {
                        let wx = (xb.min(px as f64 + 1.0) - xa.max(px as f64)).max(0.0);
                        let wgt = wx * wy;
                        let p = (py * w + px) * 3;
                        for c in 0..3 {
                            acc[c] += wgt * rgb[p + c] as f64;
                        }
                        wsum += wgt;
                    }
                }
                if wsum > 0.0 {
                    acc.iter_mut().for_each(|v| *v /= wsum);
                }
            } else {
                let fx = (0.5 * (sx0 + sx1) - 0.5).clamp(0.0, (w - 1) as f64);
                let fy = (0.5 * (sy0 + sy1) - 0.5).clamp(0.0, (h - 1) as f64);
                let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
                for (c, a) in acc.iter_mut().enumerate() {
                    let v = |xx: usize, yy: usize| rgb[(yy * w + xx) * 3 + c] as f64;
                    *a = (1.0 - ay) * ((1.0 - ax) * v(x0, y0) + ax * v(x1, y0))
                        + ay * ((1.0 - ax) * v(x0, y1) + ax * v(x1, y1));
                }
            }
            for c in 0..3 {
                out[c * iw * ih + y * iw + x] = ((acc[c] / 255.0) as f32 - MEAN[c]) / STD[c];
            }
        }
    }
    (out, lb)
}

/// [`letterbox_input`] of an image.
pub fn image_input(cfg: &DetectorConfig, img: &RgbImage) -> (Vec<f32>, Letterbox) {
    letterbox_input(cfg, img.as_raw(), img.width(), img.height())
}
