//! Rendering the ground-truth instances of a BOP image (`dpod render`).
use std::path::Path;

use anyhow::{bail, Context, Result};
use dpod_data::{BopDataset, GtInfo, Scene};
use dpod_render::{InstanceStats, Intrinsics, RenderInstance, RenderedView, View, NO_HIT};

use crate::models::ObjectModels;

/// The view of image `im_id` of `scene` with every ground-truth instance, at the image's size.
pub fn gt_view(models: &ObjectModels, scene: &Scene, im_id: u32) -> Result<View> {
    let camera = scene
        .cameras
        .get(&im_id)
        .with_context(|| format!("scene {} has no camera for image {im_id}", scene.scene_id))?;
    let gt = scene.gt.get(&im_id).with_context(|| {
        format!(
            "scene {} has no ground truth for image {im_id}",
            scene.scene_id
        )
    })?;
    let rgb = scene.rgb_path(im_id)?;
    let (width, height) = image::image_dimensions(&rgb)
        .with_context(|| format!("reading the size of {}", rgb.display()))?;
    crate::estimate::check_image_fits_camera(&rgb, (width, height), &camera.cam_k, None)?;
    let mut view = View::new(Intrinsics::from_k(&camera.cam_k), width, height);
    for (k, pose) in gt.iter().enumerate() {
        let Some(mesh) = models.index(pose.obj_id) else {
            bail!(
                "image {im_id} instance {k}: object {} was not loaded",
                pose.obj_id
            );
        };
        view.instances.push(RenderInstance {
            mesh,
            rotation: pose.cam_r_m2c,
            translation: pose.cam_t_m2c,
            nocs: models.nocs_frame(pose.obj_id),
        });
    }
    Ok(view)
}

/// BOP's gt-info entry from our statistics (`px_count_valid`: pixels of the full silhouette
/// inside the image with a valid sensor depth, or inside the image when there is no depth).
pub fn to_gt_info(stats: &InstanceStats, px_count_valid: u64) -> GtInfo {
    GtInfo {
        bbox_obj: stats.bbox_obj,
        bbox_visib: stats.bbox_visib,
        px_count_all: stats.px_count_all,
        px_count_valid,
        px_count_visib: stats.px_count_visib,
        visib_fract: stats.visib_fract,
    }
}

/// Writes what `dpod render` promises: `depth.png` (16-bit, mm), `nocs.png`, `rgb.png`,
/// `mask_K.png` (full silhouette), `mask_visib_K.png` and `scene_gt_info.json` (this image's
/// entry, BOP format) into `out`.
pub fn write_outputs(
    out: &Path,
    im_id: u32,
    image: &RenderedView,
    stats: &[InstanceStats],
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let (w, h) = (image.width, image.height);
    let depth = dpod_data::DepthImage {
        width: w,
        height: h,
        data: image.depth.clone(),
    };
    dpod_data::save_depth_png_mm(&out.join("depth.png"), &depth)?;
    let nocs = dpod_data::RgbImage {
        width: w,
        height: h,
        data: image
            .nocs
            .iter()
            .zip(&image.instance)
            .flat_map(|(c, &i)| {
                if i == NO_HIT {
                    [0; 3]
                } else {
                    c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                }
            })
            .collect(),
    };
    dpod_data::save_rgb_png(&out.join("nocs.png"), &nocs)?;
    let rgb = dpod_data::RgbImage {
        width: w,
        height: h,
        data: image.rgb.iter().flatten().copied().collect(),
    };
    dpod_data::save_rgb_png(&out.join("rgb.png"), &rgb)?;
    let mut inside = Vec::with_capacity(image.n_instances);
    for k in 0..image.n_instances {
        let full = image.full_mask(k);
        inside.push(full.iter().filter(|&&m| m).count() as u64);
        dpod_data::save_mask_png(&out.join(format!("mask_{k}.png")), w, h, &full)?;
        dpod_data::save_mask_png(
            &out.join(format!("mask_visib_{k}.png")),
            w,
            h,
            &image.visible_mask(k),
        )?;
    }
    let mut info = dpod_data::SceneGtInfo::new();
    info.insert(
        im_id,
        stats
            .iter()
            .zip(inside)
            .map(|(s, n)| to_gt_info(s, n))
            .collect(),
    );
    dpod_data::write_scene_gt_info(&out.join("scene_gt_info.json"), &info)?;
    Ok(())
}

/// Opens a dataset scene and loads the models its ground truth uses.
pub fn open_scene(
    dataset: &BopDataset,
    split: &str,
    scene_id: u32,
    ctx: &dpod_gpu::GpuContext,
) -> Result<(Scene, ObjectModels)> {
    let scene = Scene::open(dataset, split, scene_id)?;
    let ids: Vec<u32> = scene.gt.values().flatten().map(|g| g.obj_id).collect();
    let models = ObjectModels::load(dataset, &ids, ctx)?;
    Ok((scene, models))
}
