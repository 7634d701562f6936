//! BOP dataset IO for dpod: typed annotation files (read and atomic write), the dataset /
//! scene directory layout, and RGB / depth / mask images.
//!
//! Units: millimetres; poses map model to camera coordinates (`x_cam = R x_model + t`,
//! `R` row-major), OpenCV camera convention.

mod atomic;
mod bop;
mod dataset;
mod error;
mod image_io;
mod json;

pub use atomic::write_atomic;
pub use bop::{
    is_rotation, load_camera, load_scene_camera, load_scene_gt, load_scene_gt_info,
    load_test_targets, parse_camera, parse_scene_camera, parse_scene_gt, parse_scene_gt_info,
    parse_test_targets, rotation_defect, to_json_string, write_camera, write_scene_camera,
    write_scene_gt, write_scene_gt_info, write_test_targets, CameraInfo, GtInfo, GtPose,
    SceneCamera, SceneCameras, SceneGt, SceneGtInfo, TestTarget, ROTATION_TOLERANCE,
};
pub use dataset::{BopDataset, Scene};
pub use error::DataError;
pub use image_io::{
    expect_size, load_depth_mm, load_depth_mm_sized, load_gray16, load_mask, load_rgb,
    load_rgb_sized, save_depth_png_mm, save_gray16_png, save_mask_png, save_rgb_png, DepthImage,
    RgbImage,
};
