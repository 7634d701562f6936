//! Line charts of training curves: nice-number ticks, grid, legend, title, optional log10 y.
use image::{Rgb, RgbImage};

use crate::draw::{draw_line, draw_rect, draw_text, fill_rect, text_size};

const WHITE: [u8; 3] = [255, 255, 255];
const BLACK: [u8; 3] = [0, 0, 0];
const GRID: [u8; 3] = [225, 225, 225];
const FRAME: [u8; 3] = [90, 90, 90];

/// One curve: `(x, y)` points drawn in order, joined by straight lines.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: [u8; 3],
}

impl Series {
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>, color: [u8; 3]) -> Self {
        Self {
            name: name.into(),
            points,
            color,
        }
    }
}

/// One axis in plotted coordinates (log10 of the value on a log axis): the range and the
/// ticks, each with its label.
#[derive(Clone, Debug, PartialEq)]
pub struct Axis {
    pub min: f64,
    pub max: f64,
    pub ticks: Vec<(f64, String)>,
}

/// Where [`line_chart`] puts things: the plot rectangle in pixels (`left`/`right` are the
/// pixel columns of the smallest / largest x, `bottom`/`top` the rows of the smallest /
/// largest y) and the axes. Computed from the same arguments as [`line_chart`], so
/// [`ChartLayout::to_pixel`] tells where a data point lands in the chart.
#[derive(Clone, Debug, PartialEq)]
pub struct ChartLayout {
    pub width: u32,
    pub height: u32,
    pub left: f32,
    pub right: f32,
    pub top: f32,
    pub bottom: f32,
    pub x: Axis,
    pub y: Axis,
    pub log_y: bool,
    /// Font scale of tick labels, legend and axis label (the title's is one more).
    pub text_scale: u32,
}

/// A plotted coordinate of the y value `y` (`log10(y)` on a log axis), `None` when not
/// plottable (non-finite, or non-positive on a log axis).
fn plot_y(y: f64, log_y: bool) -> Option<f64> {
    let v = if log_y {
        if y > 0.0 {
            y.log10()
        } else {
            return None;
        }
    } else {
        y
    };
    v.is_finite().then_some(v)
}

/// Heckbert's nice numbers: 1, 2, 5 times a power of ten near `x` (rounded or ceiling).
fn nice_num(x: f64, round: bool) -> f64 {
    let e = x.log10().floor();
    let p = 10f64.powf(e);
    let f = x / p;
    let nf = if round {
        if f < 1.5 {
            1.0
        } else if f < 3.0 {
            2.0
        } else if f < 7.0 {
            5.0
        } else {
            10.0
        }
    } else if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    };
    nf * p
}

/// Widens a degenerate range (a single value) so it can be drawn.
fn widen(lo: f64, hi: f64) -> (f64, f64) {
    let tiny = lo.abs().max(hi.abs()) * 1e-9;
    if hi - lo > tiny && hi - lo > 1e-300 {
        return (lo, hi);
    }
    let mid = 0.5 * (lo + hi);
    let d = if mid == 0.0 { 1.0 } else { mid.abs() * 0.1 };
    (mid - d, mid + d)
}

/// A label for `v` on an axis of tick spacing `step`: fixed decimals enough for `step`, or
/// `1.5E-4` style for very large or small magnitudes.
pub fn format_tick(v: f64, step: f64) -> String {
    if v == 0.0 || v.abs() < step.abs() * 1e-9 {
        return "0".into();
    }
    let step_exp = (step.abs().log10() + 1e-9).floor();
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        let mut e = a.log10().floor() as i32;
        let dec = ((e as f64) - step_exp).clamp(0.0, 4.0) as usize;
        let mut mant = v / 10f64.powi(e);
        if format!("{:.*}", dec, mant.abs()).starts_with("10") {
            e += 1;
            mant /= 10.0;
        }
        format!("{:.*}E{e}", dec, mant)
    } else {
        let dec = (-step_exp).clamp(0.0, 10.0) as usize;
        format!("{:.*}", dec, v)
    }
}

/// A linear axis over `[lo, hi]` with about 5 nice ticks, extended to whole steps.
fn linear_axis(lo: f64, hi: f64) -> Axis {
    let (lo, hi) = widen(lo, hi);
    let step = nice_num(nice_num(hi - lo, false) / 4.0, true);
    let min = (lo / step).floor() * step;
    let max = (hi / step).ceil() * step;
    let count = ((max - min) / step).round();
    let count = if count.is_finite() {
        count.clamp(0.0, 20.0) as usize
    } else {
        0
    };
    let ticks = (0..=count)
        .map(|k| {
            let t = min + k as f64 * step;
            (t, format_tick(t, step))
        })
        .collect();
    Axis { min, max, ticks }
}

/// A log10 axis over plotted (log10) values `[lo, hi]`: ticks at powers of ten when the data
/// spans a decade or more, else at nice linear values.
fn log_axis(lo: f64, hi: f64) -> Axis {
    let (lo, hi) = widen(lo, hi);
    if hi - lo >= 1.0 {
        let min = lo.floor();
        let max = hi.ceil();
        let step = ((max - min) / 6.0).ceil().max(1.0);
        let count = ((max - min) / step).ceil().clamp(0.0, 40.0) as usize;
        let max = min + count as f64 * step;
        let ticks = (0..=count)
            .map(|k| {
                let e = min + k as f64 * step;
                let label = if (-3.0..=4.0).contains(&e) {
                    format_tick(10f64.powf(e), 10f64.powf(e))
                } else {
                    format!("1E{e}")
                };
                (e, label)
            })
            .collect();
        return Axis { min, max, ticks };
    }
    let pad = 0.05 * (hi - lo);
    let (min, max) = (lo - pad, hi + pad);
    let lin = linear_axis(10f64.powf(lo), 10f64.powf(hi));
    let step = match lin.ticks.as_slice() {
        [a, b, ..] => b.0 - a.0,
        _ => 1.0,
    };
    let ticks = lin
        .ticks
        .iter()
        .filter(|(t, _)| *t > 0.0 && (min..=max).contains(&t.log10()))
        .map(|(t, _)| (t.log10(), format_tick(*t, step)))
        .collect();
    Axis { min, max, ticks }
}

impl ChartLayout {
    /// The layout [`line_chart`] uses for these arguments.
    pub fn new(
        title: &str,
        x_label: &str,
        series: &[Series],
        log_y: bool,
        width: u32,
        height: u32,
    ) -> Self {
        let mut xr = (f64::INFINITY, f64::NEG_INFINITY);
        let mut yr = (f64::INFINITY, f64::NEG_INFINITY);
        for (x, y) in series.iter().flat_map(|s| s.points.iter()) {
            if let (true, Some(y)) = (x.is_finite(), plot_y(*y, log_y)) {
                xr = (xr.0.min(*x), xr.1.max(*x));
                yr = (yr.0.min(y), yr.1.max(y));
            }
        }
        if xr.0 > xr.1 {
            xr = (0.0, 1.0);
            yr = (0.0, 1.0);
        }
        let x = linear_axis(xr.0, xr.1);
        let y = if log_y {
            log_axis(yr.0, yr.1)
        } else {
            linear_axis(yr.0, yr.1)
        };
        let s = (width / 480).min(height / 320).max(1);
        let pad = 6 * s;
        let tick = 4 * s;
        let line_h = text_size("0", s).1;
        let title_h = if title.is_empty() {
            0
        } else {
            text_size(title, s + 1).1 + pad
        };
        let xlabel_h = if x_label.is_empty() { 0 } else { line_h + pad };
        let ylabel_w = y
            .ticks
            .iter()
            .map(|(_, l)| text_size(l, s).0)
            .max()
            .unwrap_or(0);
        let last_xw = x.ticks.last().map_or(0, |(_, l)| text_size(l, s).0);
        let left = (pad + ylabel_w + pad / 2 + tick) as f32;
        let top = (pad + title_h + line_h / 2) as f32;
        let right = width.saturating_sub(pad + last_xw / 2 + 1) as f32;
        let bottom = height.saturating_sub(pad + xlabel_h + line_h + pad / 2 + tick + 1) as f32;
        Self {
            width,
            height,
            left,
            right: right.max(left + 1.0),
            top,
            bottom: bottom.max(top + 1.0),
            x,
            y,
            log_y,
            text_scale: s,
        }
    }

    /// Pixel column of the plotted x coordinate `x`.
    pub fn px(&self, x: f64) -> f32 {
        let t = (x - self.x.min) / (self.x.max - self.x.min);
        self.left + (t as f32) * (self.right - self.left)
    }

    /// Pixel row of the plotted y coordinate `y` (log10 of the value on a log axis).
    pub fn py(&self, y: f64) -> f32 {
        let t = (y - self.y.min) / (self.y.max - self.y.min);
        self.bottom - (t as f32) * (self.bottom - self.top)
    }

    /// Where the data point `(x, y)` lands: the pixel containing it is
    /// `(px.floor(), py.floor())`. `None` for points the chart skips (non-finite, or y <= 0 on
    /// a log axis).
    pub fn to_pixel(&self, x: f64, y: f64) -> Option<(f32, f32)> {
        let y = plot_y(y, self.log_y)?;
        x.is_finite().then(|| (self.px(x), self.py(y)))
    }

    /// Draws the chart.
    pub fn draw(&self, title: &str, x_label: &str, series: &[Series]) -> RgbImage {
        let mut img = RgbImage::from_pixel(self.width, self.height, Rgb(WHITE));
        let s = self.text_scale;
        let pad = (6 * s) as i64;
        let tick = (4 * s) as i64;
        let (l, r) = (self.left as i64, self.right as i64);
        let (t, b) = (self.top as i64, self.bottom as i64);
        let (pw, ph) = ((r - l + 1) as u32, (b - t + 1) as u32);
        let line_h = text_size("0", s).1 as i64;
        // Grid and ticks.
        for (v, label) in &self.x.ticks {
            let x = self.px(*v).floor() as i64;
            fill_rect(&mut img, x, t, 1, ph, GRID);
            fill_rect(&mut img, x, b, 1, tick as u32, FRAME);
            let w = text_size(label, s).0 as i64;
            draw_text(&mut img, x - w / 2, b + tick + pad / 2, label, BLACK, s);
        }
        for (v, label) in &self.y.ticks {
            let y = self.py(*v).floor() as i64;
            fill_rect(&mut img, l, y, pw, 1, GRID);
            fill_rect(&mut img, l - tick, y, tick as u32, 1, FRAME);
            let w = text_size(label, s).0 as i64;
            draw_text(
                &mut img,
                l - tick - pad / 2 - w,
                y - line_h / 2,
                label,
                BLACK,
                s,
            );
        }
        draw_rect(&mut img, l, t, pw, ph, FRAME);
        // Curves.
        let thick = s + 1;
        for ser in series {
            let pts: Vec<(f32, f32)> = ser
                .points
                .iter()
                .filter_map(|&(x, y)| self.to_pixel(x, y))
                .collect();
            if pts.len() == 1 {
                draw_line(&mut img, pts[0], pts[0], ser.color, thick + 2);
            }
            for w in pts.windows(2) {
                draw_line(&mut img, w[0], w[1], ser.color, thick);
            }
        }
        // Legend, top right inside the plot.
        let named: Vec<&Series> = series.iter().filter(|s| !s.name.is_empty()).collect();
        if !named.is_empty() {
            let swatch = (14 * s) as i64;
            let row_h = line_h + (3 * s) as i64;
            let name_w = named
                .iter()
                .map(|n| text_size(&n.name, s).0)
                .max()
                .unwrap_or(0) as i64;
            let bw = pad + swatch + pad / 2 + name_w + pad;
            let bh = pad / 2 + row_h * named.len() as i64 + pad / 2;
            let bx = r - pad / 2 - bw;
            let by = t + pad / 2;
            fill_rect(&mut img, bx, by, bw as u32, bh as u32, WHITE);
            draw_rect(&mut img, bx, by, bw as u32, bh as u32, FRAME);
            for (i, n) in named.iter().enumerate() {
                let ry = by + pad / 2 + i as i64 * row_h + (3 * s) as i64 / 2;
                let cy = (ry + line_h / 2) as f32 + 0.5;
                let x0 = (bx + pad) as f32;
                draw_line(&mut img, (x0, cy), (x0 + swatch as f32, cy), n.color, thick);
                draw_text(&mut img, bx + pad + swatch + pad / 2, ry, &n.name, BLACK, s);
            }
        }
        // Title and axis label.
        if !title.is_empty() {
            let w = text_size(title, s + 1).0 as i64;
            draw_text(
                &mut img,
                (self.width as i64 - w) / 2,
                pad,
                title,
                BLACK,
                s + 1,
            );
        }
        if !x_label.is_empty() {
            let w = text_size(x_label, s).0 as i64;
            let y = b + tick + pad / 2 + line_h + pad;
            draw_text(&mut img, (l + r - w) / 2, y, x_label, BLACK, s);
        }
        img
    }
}

/// A `width` x `height` line chart of `series` (each joined in point order) with a title, an
/// x-axis label, about 5 nice ticks per axis with labels, grid lines and a legend of the named
/// series. Non-finite points are skipped, and with `log_y` (log10 y axis) so are points with
/// y <= 0; no series or no plottable point gives empty [0, 1] axes. Text uses the embedded
/// font (lowercase draws as uppercase). [`ChartLayout::new`] with the same arguments gives the
/// pixel mapping.
pub fn line_chart(
    title: &str,
    x_label: &str,
    series: &[Series],
    log_y: bool,
    width: u32,
    height: u32,
) -> RgbImage {
    ChartLayout::new(title, x_label, series, log_y, width, height).draw(title, x_label, series)
}

/// Tiles `charts` row by row, `cols` per row (at least 1), into one image on white; each cell
/// is as large as the largest chart, charts at the cells' top-left. No charts gives a 1 x 1
/// white image.
pub fn charts_grid(charts: &[RgbImage], cols: u32) -> RgbImage {
    if charts.is_empty() {
        return RgbImage::from_pixel(1, 1, Rgb(WHITE));
    }
    let cols = cols.clamp(1, charts.len() as u32);
    let rows = (charts.len() as u32).div_ceil(cols);
    let cw = charts.iter().map(|c| c.width()).max().unwrap_or(1).max(1);
    let ch = charts.iter().map(|c| c.height()).max().unwrap_or(1).max(1);
    let mut out = RgbImage::from_pixel(cw * cols, ch * rows, Rgb(WHITE));
    for (i, c) in charts.iter().enumerate() {
        let (ox, oy) = ((i as u32 % cols) * cw, (i as u32 / cols) * ch);
        for (x, y, p) in c.enumerate_pixels() {
            out.put_pixel(ox + x, oy + y, *p);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks() {
        let a = linear_axis(0.0, 1.0);
        let v: Vec<_> = a.ticks.iter().map(|t| t.1.as_str()).collect();
        assert_eq!(v, ["0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        let a = linear_axis(3.0, 97.0);
        assert_eq!((a.min, a.max), (0.0, 100.0));
        assert!((4..=7).contains(&a.ticks.len()), "{a:?}");
        let a = linear_axis(5.0, 5.0);
        assert!(a.min < 5.0 && a.max > 5.0 && a.ticks.len() >= 3, "{a:?}");
        let a = linear_axis(0.0, 0.0);
        assert!(a.min < 0.0 && a.max > 0.0, "{a:?}");
        let a = log_axis(-4.2, 0.3);
        assert_eq!((a.min, a.max), (-5.0, 1.0));
        let labels: Vec<_> = a.ticks.iter().map(|t| t.1.as_str()).collect();
        assert_eq!(labels, ["1E-5", "1E-4", "0.001", "0.01", "0.1", "1", "10"]);
        let a = log_axis(0.2f64.log10(), 0.5f64.log10());
        assert!(a.ticks.len() >= 2, "{a:?}");
        for (t, _) in &a.ticks {
            assert!((a.min..=a.max).contains(t));
        }
    }

    #[test]
    fn tick_labels() {
        assert_eq!(format_tick(0.0, 0.5), "0");
        assert_eq!(format_tick(-0.0, 0.5), "0");
        assert_eq!(format_tick(1.5, 0.5), "1.5");
        assert_eq!(format_tick(0.30000000000000004, 0.1), "0.3");
        assert_eq!(format_tick(200.0, 50.0), "200");
        assert_eq!(format_tick(2e-4, 1e-4), "2E-4");
        assert_eq!(format_tick(2.5e-4, 5e-5), "2.5E-4");
        assert_eq!(format_tick(300000.0, 100000.0), "3E5");
        assert_eq!(format_tick(-1e6, 5e5), "-1.0E6");
    }
}
