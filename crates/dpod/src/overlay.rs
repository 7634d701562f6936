//! Visualisation: 3D bounding boxes of estimated (blue) and ground-truth (green) poses drawn
//! over the image, as in the paper's figures, with colour-coded predicted and ground-truth
//! NOCS crops below it.
use dpod_geometry::{Camera, Pose};
use glam::DVec3;

/// Blue, for estimates.
pub const ESTIMATE_COLOR: [u8; 3] = [40, 90, 255];
/// Green, for the ground truth.
pub const GROUND_TRUTH_COLOR: [u8; 3] = [40, 220, 60];

/// The 12 edges of the model's bounding box (`min`, `size` in model coordinates, mm) under
/// `pose`, drawn with `color` (edges behind the camera are skipped).
pub fn draw_box(
    img: &mut image::RgbImage,
    camera: &Camera,
    pose: &Pose,
    min: [f64; 3],
    size: [f64; 3],
    color: [u8; 3],
) {
    let corner = |i: usize| {
        let p = DVec3::new(
            min[0] + size[0] * (i & 1) as f64,
            min[1] + size[1] * ((i >> 1) & 1) as f64,
            min[2] + size[2] * ((i >> 2) & 1) as f64,
        );
        pose.transform_point(p)
    };
    let project = |c: DVec3| {
        (
            (camera.fx * c.x / c.z + camera.cx) as f32,
            (camera.fy * c.y / c.z + camera.cy) as f32,
        )
    };
    for a in 0..8usize {
        for bit in [1usize, 2, 4] {
            let b = a | bit;
            if b == a {
                continue;
            }
            let (ca, cb) = (corner(a), corner(b));
            if ca.z <= 1.0 || cb.z <= 1.0 {
                continue;
            }
            dpod_plot::draw_line(img, project(ca), project(cb), color, 2);
        }
    }
}

/// An RGB buffer as an image (for drawing).
pub fn to_image(width: usize, height: usize, rgb: &[u8]) -> Option<image::RgbImage> {
    image::RgbImage::from_raw(width as u32, height as u32, rgb.to_vec())
}

/// Background of the NOCS panels.
const PANEL_BACKGROUND: [u8; 3] = [32, 32, 32];
/// Side of a NOCS panel in the overlay, pixels.
pub const PANEL_SIZE: u32 = 96;

/// NOCS in [0, 1]³ as a colour (the paper's colour coding: x, y, z → red, green, blue).
pub fn nocs_color(n: [f64; 3]) -> [u8; 3] {
    n.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// A `size × size` NOCS crop from per-pixel NOCS values (None = background), scaled to
/// [`PANEL_SIZE`] (nearest neighbour).
pub fn nocs_panel(size: usize, nocs: &[Option<[f64; 3]>]) -> image::RgbImage {
    image::RgbImage::from_fn(PANEL_SIZE, PANEL_SIZE, |x, y| {
        let sx = (x as usize * size) / PANEL_SIZE as usize;
        let sy = (y as usize * size) / PANEL_SIZE as usize;
        image::Rgb(
            nocs.get(sy * size + sx)
                .copied()
                .flatten()
                .map_or(PANEL_BACKGROUND, nocs_color),
        )
    })
}

/// The predicted model point (mm) of every crop pixel (row-major `size × size`) from a
/// detection's correspondences, each of which holds its image pixel; pixels without one are
/// `None`.
pub fn predicted_points(
    crop: &dpod_cenet::CropTransform,
    correspondences: &[dpod_geometry::Correspondence],
) -> Vec<Option<dpod_geometry::DVec3>> {
    let s = crop.size;
    let mut out = vec![None; s * s];
    for c in correspondences {
        let p = crop.to_crop(c.pixel);
        let (x, y) = (p.x.round(), p.y.round());
        if x >= 0.0 && y >= 0.0 && (x as usize) < s && (y as usize) < s {
            out[y as usize * s + x as usize] = Some(c.model);
        }
    }
    out
}

/// The predicted NOCS crop of a detection from its correspondences (each holds its image
/// pixel and model point; the model point in the NOCS frame is the predicted colour).
pub fn predicted_nocs(
    crop: &dpod_cenet::CropTransform,
    correspondences: &[dpod_geometry::Correspondence],
    frame: &dpod_geometry::NocsFrame,
) -> Vec<Option<[f64; 3]>> {
    predicted_points(crop, correspondences)
        .into_iter()
        .map(|m| m.map(|m| ((m - frame.min) / frame.size).to_array()))
        .collect()
}

/// `main` with rows of panel pairs below it (each row: predicted | ground truth, or only the
/// prediction), separated by a few pixels of background.
pub fn with_panels(main: &image::RgbImage, panels: &[Vec<image::RgbImage>]) -> image::RgbImage {
    const GAP: u32 = 4;
    if panels.is_empty() {
        return main.clone();
    }
    let per_row = (main.width() / (2 * PANEL_SIZE + 3 * GAP)).max(1) as usize;
    let rows = panels.len().div_ceil(per_row) as u32;
    let h = main.height() + rows * (PANEL_SIZE + GAP) + GAP;
    let mut out = image::RgbImage::from_pixel(main.width(), h, image::Rgb(PANEL_BACKGROUND));
    image::imageops::overlay(&mut out, main, 0, 0);
    for (i, pair) in panels.iter().enumerate() {
        let (r, c) = ((i / per_row) as u32, (i % per_row) as u32);
        let y = main.height() + GAP + r * (PANEL_SIZE + GAP);
        let x0 = GAP + c * (2 * PANEL_SIZE + 3 * GAP);
        for (k, p) in pair.iter().enumerate() {
            let x = x0 + k as u32 * (PANEL_SIZE + GAP);
            image::imageops::overlay(&mut out, p, x as i64, y as i64);
        }
    }
    out
}
