//! Visualisation: 3D bounding boxes of estimated (blue) and ground-truth (green) poses drawn
//! over the image, as in the paper's figures.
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
