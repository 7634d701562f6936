//! Drawing primitives on an [`RgbImage`], all clipped to the image (anything outside is
//! skipped, never a panic).
use image::{Rgb, RgbImage};

use crate::font::{glyph, ADVANCE_X, ADVANCE_Y, GLYPH_H, GLYPH_W};

/// Fills the rectangle with top-left `(x, y)` and size `w` x `h` pixels (clipped).
pub fn fill_rect(img: &mut RgbImage, x: i64, y: i64, w: u32, h: u32, color: [u8; 3]) {
    let x0 = x.max(0);
    let y0 = y.max(0);
    let x1 = (x + w as i64).min(img.width() as i64);
    let y1 = (y + h as i64).min(img.height() as i64);
    for py in y0..y1 {
        for px in x0..x1 {
            img.put_pixel(px as u32, py as u32, Rgb(color));
        }
    }
}

/// Outline of a rectangle, 1 pixel wide (clipped).
pub fn draw_rect(img: &mut RgbImage, x: i64, y: i64, w: u32, h: u32, color: [u8; 3]) {
    if w == 0 || h == 0 {
        return;
    }
    fill_rect(img, x, y, w, 1, color);
    fill_rect(img, x, y + h as i64 - 1, w, 1, color);
    fill_rect(img, x, y, 1, h, color);
    fill_rect(img, x + w as i64 - 1, y, 1, h, color);
}

/// Paints a `thickness` x `thickness` square whose pixel `(t - 1) / 2` from its top-left is the
/// pixel containing `(x, y)` (so the pixel containing the point is always painted).
fn brush(img: &mut RgbImage, x: f32, y: f32, color: [u8; 3], thickness: u32) {
    let off = ((thickness.max(1) - 1) / 2) as i64;
    let t = thickness.max(1);
    fill_rect(
        img,
        x.floor() as i64 - off,
        y.floor() as i64 - off,
        t,
        t,
        color,
    );
}

/// Clips the segment `a`–`b` to `[lo, hi]` in both coordinates (Liang–Barsky in f64); `None`
/// when it misses the box. A clipped end lies exactly on the boundary that clipped it (no
/// cancellation for far-away endpoints), and both ends are clamped into the box.
fn clip_segment(
    a: (f32, f32),
    b: (f32, f32),
    lo: (f32, f32),
    hi: (f32, f32),
) -> Option<((f32, f32), (f32, f32))> {
    let a = (a.0 as f64, a.1 as f64);
    let b = (b.0 as f64, b.1 as f64);
    let lo = (lo.0 as f64, lo.1 as f64);
    let hi = (hi.0 as f64, hi.1 as f64);
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let (mut e0, mut e1) = (None, None);
    let edges = [
        (-dx, a.0 - lo.0),
        (dx, hi.0 - a.0),
        (-dy, a.1 - lo.1),
        (dy, hi.1 - a.1),
    ];
    for (edge, (p, q)) in edges.into_iter().enumerate() {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 && r > t0 {
                (t0, e0) = (r, Some(edge));
            } else if p > 0.0 && r < t1 {
                (t1, e1) = (r, Some(edge));
            }
        }
    }
    if t0 > t1 {
        return None;
    }
    let point = |t: f64, edge: Option<usize>| {
        // Interpolate from the nearer end, then put the clipped coordinate on its boundary.
        let (mut x, mut y) = if t <= 0.5 {
            (a.0 + t * dx, a.1 + t * dy)
        } else {
            (b.0 - (1.0 - t) * dx, b.1 - (1.0 - t) * dy)
        };
        match edge {
            Some(0) => x = lo.0,
            Some(1) => x = hi.0,
            Some(2) => y = lo.1,
            Some(3) => y = hi.1,
            _ => {}
        }
        (x.clamp(lo.0, hi.0) as f32, y.clamp(lo.1, hi.1) as f32)
    };
    Some((point(t0, e0), point(t1, e1)))
}

/// A straight line from `a` to `b` (pixel coordinates, `(0.5, 0.5)` the centre of the top-left
/// pixel) with a square brush of `thickness` pixels; both end pixels are painted. Endpoints
/// may lie anywhere, even far outside the image: the segment is clipped first. Non-finite
/// endpoints draw nothing.
pub fn draw_line(img: &mut RgbImage, a: (f32, f32), b: (f32, f32), color: [u8; 3], thickness: u32) {
    if ![a.0, a.1, b.0, b.1].iter().all(|v| v.is_finite()) || img.width() == 0 {
        return;
    }
    let m = thickness as f32 + 1.0;
    let lo = (-m, -m);
    let hi = (img.width() as f32 + m, img.height() as f32 + m);
    let Some((a, b)) = clip_segment(a, b, lo, hi) else {
        return;
    };
    let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as u32;
    for i in 0..=steps {
        let t = i as f32 / steps as f32;
        brush(
            img,
            a.0 + t * (b.0 - a.0),
            a.1 + t * (b.1 - a.1),
            color,
            thickness,
        );
    }
}

/// Size in pixels of `text` drawn by [`draw_text`] at `scale`: the widest line's
/// `chars * 6 - 1` by `lines * 9 - 2` font pixels, times `scale` ((0, 0) for empty text).
pub fn text_size(text: &str, scale: u32) -> (u32, u32) {
    if text.is_empty() {
        return (0, 0);
    }
    let lines = text.split('\n');
    let (mut w, mut n) = (0, 0);
    for l in lines {
        w = w.max(l.chars().count() as u32);
        n += 1;
    }
    let w = (w * ADVANCE_X).saturating_sub(ADVANCE_X - GLYPH_W);
    let h = n * ADVANCE_Y - (ADVANCE_Y - GLYPH_H);
    (w * scale.max(1), h * scale.max(1))
}

/// Draws `text` with its top-left corner at `(x, y)` in the embedded 5x7 font, each font pixel
/// a `scale` x `scale` square (scale 0 draws as 1); `'\n'` starts a new line. Everything stays
/// inside the box [`text_size`] gives; pixels off the image are skipped.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, color: [u8; 3], scale: u32) {
    let s = scale.max(1);
    for (line_no, line) in text.split('\n').enumerate() {
        let gy = y + (line_no as u32 * ADVANCE_Y * s) as i64;
        for (i, c) in line.chars().enumerate() {
            let gx = x + (i as u32 * ADVANCE_X * s) as i64;
            for (row, bits) in glyph(c).iter().enumerate() {
                for col in 0..GLYPH_W {
                    if bits >> (GLYPH_W - 1 - col) & 1 == 1 {
                        fill_rect(
                            img,
                            gx + (col * s) as i64,
                            gy + (row as u32 * s) as i64,
                            s,
                            s,
                            color,
                        );
                    }
                }
            }
        }
    }
}
