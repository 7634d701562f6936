//! `dpod synth`: a synthetic BOP-format test dataset rendered by our rasterizer — RGB, depth,
//! full and visible masks, `scene_gt`, `scene_camera`, `scene_gt_info` and
//! `test_targets_bop19` — so anyone can regenerate test data from CAD models alone.
//!
//! Each image holds several objects at random rotations (uniform on SO(3)) and distances, with
//! overlapping silhouettes limited so that every object stays partly visible, a random light,
//! and a background: a photo from a folder when one is given, else a smooth random colour
//! field. Depth behind the objects is a tilted plane, so every pixel has a valid depth.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use dpod_data::{
    CameraInfo, DepthImage, GtInfo, GtPose, RgbImage, SceneCamera, SceneCameras, SceneGt,
    SceneGtInfo, TestTarget,
};
use dpod_geometry::Pose;
use dpod_mesh::{Mesh, ModelInfo};
use dpod_render::{
    gt_info, Intrinsics, Light, MeshStore, RenderInstance, RenderOptions, Renderer, View, NO_HIT,
};
use dpod_synth::{random_rotation, Backgrounds};
use glam::{DMat3, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What to generate.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    pub images: usize,
    pub objects_per_image: usize,
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// Object distances (camera z of the model origin), mm.
    pub distance: (f64, f64),
    pub seed: u64,
    /// Folder of background photos (JPEG/PNG, searched recursively); `None`: procedural.
    pub backgrounds: Option<PathBuf>,
    /// One static scene seen by every image (a multi-view sequence for the refiner): the
    /// objects are placed once, in image 0's camera frame (the world frame), and image i's
    /// camera is rotated about the scene centre by up to this many degrees;
    /// `scene_camera.json` gets `cam_R_w2c` / `cam_t_w2c`. `None`: independent images.
    pub static_scene_max_angle: Option<f64>,
}

impl Default for SynthConfig {
    /// LM-O's camera and image size, 3 objects per image at 500–1000 mm.
    fn default() -> Self {
        Self {
            images: 10,
            objects_per_image: 3,
            width: 640,
            height: 480,
            intrinsics: Intrinsics {
                fx: 572.4114,
                fy: 573.57043,
                cx: 325.2611,
                cy: 242.04899,
            },
            distance: (500.0, 1000.0),
            seed: 0,
            backgrounds: None,
            static_scene_max_angle: None,
        }
    }
}

impl SynthConfig {
    /// Checks the ranges the sampling needs (each error names the field and its value).
    pub fn validate(&self) -> Result<()> {
        if self.images == 0 {
            bail!("images must be at least 1, not 0");
        }
        let max = dpod_render::MAX_INSTANCES_PER_VIEW;
        if self.objects_per_image == 0 || self.objects_per_image > max {
            bail!(
                "objects_per_image must be in 1..={max}, not {}",
                self.objects_per_image
            );
        }
        if self.width == 0 || self.height == 0 || self.width > 16384 || self.height > 16384 {
            bail!(
                "the image size must be in 1..=16384 pixels, not {} × {}",
                self.width,
                self.height
            );
        }
        let k = self.intrinsics;
        if !([k.fx, k.fy].iter().all(|f| f.is_finite() && *f > 0.0)
            && k.cx.is_finite()
            && k.cy.is_finite())
        {
            bail!("intrinsics {k:?} must be finite with fx, fy > 0");
        }
        let (near, far) = self.distance;
        if !(near.is_finite() && far.is_finite() && near > 0.0 && near <= far) {
            bail!("distance [{near}, {far}] mm must be finite with 0 < near <= far");
        }
        if let Some(deg) = self.static_scene_max_angle {
            if !(deg.is_finite() && deg > 0.0 && deg <= 180.0) {
                bail!(
                    "static_scene_max_angle must be a finite angle in (0, 180] degrees, not {deg}"
                );
            }
        }
        Ok(())
    }
}

/// Samples non-degenerate placements: each object's projected bounding sphere may overlap the
/// others' by at most half its radius, so every object stays partly visible.
fn place_objects(
    rng: &mut impl Rng,
    cfg: &SynthConfig,
    ids: &[u32],
    infos: &BTreeMap<u32, ModelInfo>,
    mesh_index: &BTreeMap<u32, usize>,
) -> Vec<(u32, RenderInstance)> {
    let k = cfg.intrinsics;
    let mut placed: Vec<(u32, RenderInstance, [f64; 3])> = Vec::new();
    for _ in 0..cfg.objects_per_image {
        for _attempt in 0..100 {
            let id = ids[rng.random_range(0..ids.len())];
            let info = &infos[&id];
            let z = rng.random_range(cfg.distance.0..=cfg.distance.1);
            let r_px = k.fx * info.diameter / 2.0 / z;
            let margin = r_px * 0.6;
            if 2.0 * margin >= cfg.width as f64 || 2.0 * margin >= cfg.height as f64 {
                continue;
            }
            let u = rng.random_range(margin..cfg.width as f64 - margin);
            let v = rng.random_range(margin..cfg.height as f64 - margin);
            let clear = placed.iter().all(|(_, _, c)| {
                let d = ((c[0] - u).powi(2) + (c[1] - v).powi(2)).sqrt();
                d > 0.5 * (c[2] + r_px)
            });
            if !clear {
                continue;
            }
            // The bounding-box centre goes to the sampled pixel at depth z.
            let rotation = random_rotation(rng);
            let centre = [0, 1, 2].map(|d| info.min[d] + info.size[d] / 2.0);
            let rc: [f64; 3] = std::array::from_fn(|i| {
                rotation[3 * i] * centre[0]
                    + rotation[3 * i + 1] * centre[1]
                    + rotation[3 * i + 2] * centre[2]
            });
            let target = [(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z];
            let translation = std::array::from_fn(|i| target[i] - rc[i]);
            placed.push((
                id,
                RenderInstance {
                    mesh: mesh_index[&id],
                    rotation,
                    translation,
                    nocs: Some(dpod_render::NocsFrame {
                        min: info.min,
                        size: info.size.map(|s| if s > 0.0 { s } else { 1.0 }),
                    }),
                },
                [u, v, r_px],
            ));
            break;
        }
    }
    placed.into_iter().map(|(id, inst, _)| (id, inst)).collect()
}

/// Writes a synthetic BOP dataset with scene 0 of `split` under `out`, from the meshes of
/// `models` (`obj_id → mesh`) and their model infos; the models and `models_info.json` are
/// copied to `out/models` so the dataset stands alone.
pub fn synthesize(
    ctx: &std::sync::Arc<dpod_gpu::GpuContext>,
    models: &BTreeMap<u32, Mesh>,
    infos: &BTreeMap<u32, ModelInfo>,
    cfg: &SynthConfig,
    out: &Path,
    split: &str,
    mut progress: impl FnMut(usize, usize),
) -> Result<()> {
    if models.is_empty() {
        bail!("no models to render");
    }
    cfg.validate()?;
    for id in models.keys() {
        if !infos.contains_key(id) {
            bail!("object {id} has no models_info entry");
        }
    }
    let ids: Vec<u32> = models.keys().copied().collect();
    let mesh_index: BTreeMap<u32, usize> = ids.iter().enumerate().map(|(i, id)| (*id, i)).collect();
    let refs: Vec<&Mesh> = models.values().collect();
    let store = MeshStore::new(ctx, &refs)?;
    let mut renderer = Renderer::new(ctx.clone());
    let mut backgrounds = match &cfg.backgrounds {
        Some(dir) => Backgrounds::from_dir(dir)?,
        None => Backgrounds::procedural(),
    };
    let models_dir = out.join("models");
    std::fs::create_dir_all(&models_dir)
        .with_context(|| format!("creating {}", models_dir.display()))?;
    for (id, mesh) in models {
        dpod_mesh::write_ply_binary(mesh, &models_dir.join(format!("obj_{id:06}.ply")))?;
    }
    let used: BTreeMap<u32, ModelInfo> = ids.iter().map(|id| (*id, infos[id].clone())).collect();
    dpod_mesh::write_models_info(&models_dir.join("models_info.json"), &used)?;
    let k = cfg.intrinsics;
    dpod_data::write_camera(
        &out.join("camera.json"),
        &CameraInfo {
            cx: k.cx,
            cy: k.cy,
            depth_scale: 1.0,
            fx: k.fx,
            fy: k.fy,
            height: cfg.height,
            width: cfg.width,
        },
    )?;
    let scene = out.join(split).join("000000");
    for sub in ["rgb", "depth", "mask", "mask_visib"] {
        std::fs::create_dir_all(scene.join(sub))?;
    }
    let (mut cameras, mut gts, mut infos_out) =
        (SceneCameras::new(), SceneGt::new(), SceneGtInfo::new());
    let mut targets = Vec::new();
    let (w, h) = (cfg.width, cfg.height);
    for im in 0..cfg.images {
        // One stream per image: image i does not depend on how many came before.
        let mut rng =
            ChaCha8Rng::seed_from_u64(cfg.seed ^ (im as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let (placed, w2c) = match cfg.static_scene_max_angle {
            None => (place_objects(&mut rng, cfg, &ids, infos, &mesh_index), None),
            Some(max_deg) => {
                let mut first = ChaCha8Rng::seed_from_u64(cfg.seed);
                let world = place_objects(&mut first, cfg, &ids, infos, &mesh_index);
                let c = world.iter().fold(DVec3::ZERO, |a, (_, i)| {
                    a + DVec3::from_array(i.translation)
                }) / world.len().max(1) as f64;
                let r = if im == 0 {
                    DMat3::IDENTITY
                } else {
                    let axis = DVec3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                    )
                    .normalize_or(DVec3::X);
                    DMat3::from_axis_angle(axis, rng.random_range(0.0..max_deg).to_radians())
                };
                // x_cam = R (x_world - c) + c.
                let w2c = Pose::new(r, c - r * c);
                let moved = world
                    .into_iter()
                    .map(|(id, mut inst)| {
                        let p =
                            w2c.compose(&Pose::from_row_major(&inst.rotation, &inst.translation));
                        inst.rotation = p.r_row_major();
                        inst.translation = p.t.to_array();
                        (id, inst)
                    })
                    .collect();
                (moved, Some(w2c))
            }
        };
        let mut view = View::new(k, w, h);
        view.light = Light {
            direction: [
                rng.random_range(-0.7..0.7),
                rng.random_range(-0.7..0.7),
                1.0,
            ],
            color: [rng.random_range(0.5..0.9); 3],
            ambient: rng.random_range(0.2..0.45),
            ..Light::default()
        };
        view.instances = placed.iter().map(|(_, i)| i.clone()).collect();
        let (image, stats) = gt_info(&mut renderer, &store, &view, &RenderOptions::default())?;
        let mut rgb = backgrounds.sample(&mut rng, w, h)?;
        // Background depth: a tilted plane behind every object.
        let far = image.depth.iter().copied().fold(0.0f32, f32::max) as f64;
        let plane = far.max(cfg.distance.1) + rng.random_range(200.0..500.0);
        let (gx, gy) = (rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3));
        let mut depth = vec![0.0f32; (w * h) as usize];
        for p in 0..(w * h) as usize {
            if image.instance[p] != NO_HIT {
                rgb[p * 3..p * 3 + 3].copy_from_slice(&image.rgb[p]);
                depth[p] = image.depth[p];
            } else {
                let (x, y) = (
                    (p % w as usize) as f64 - k.cx,
                    (p / w as usize) as f64 - k.cy,
                );
                depth[p] = (plane + gx * x + gy * y).max(1.0) as f32;
            }
        }
        let im_id = im as u32;
        dpod_data::save_rgb_png(
            &scene.join(format!("rgb/{im_id:06}.png")),
            &RgbImage {
                width: w,
                height: h,
                data: rgb,
            },
        )?;
        dpod_data::save_depth_png_mm(
            &scene.join(format!("depth/{im_id:06}.png")),
            &DepthImage {
                width: w,
                height: h,
                data: depth,
            },
        )?;
        let mut per_obj: BTreeMap<u32, u32> = BTreeMap::new();
        let mut gt = Vec::new();
        let mut info = Vec::new();
        for (g, ((id, inst), st)) in placed.iter().zip(&stats).enumerate() {
            let full = image.full_mask(g);
            dpod_data::save_mask_png(
                &scene.join(format!("mask/{im_id:06}_{g:06}.png")),
                w,
                h,
                &full,
            )?;
            dpod_data::save_mask_png(
                &scene.join(format!("mask_visib/{im_id:06}_{g:06}.png")),
                w,
                h,
                &image.visible_mask(g),
            )?;
            gt.push(GtPose {
                cam_r_m2c: inst.rotation,
                cam_t_m2c: inst.translation,
                obj_id: *id,
            });
            let inside = full.iter().filter(|&&m| m).count() as u64;
            info.push(GtInfo {
                bbox_obj: st.bbox_obj,
                bbox_visib: st.bbox_visib,
                px_count_all: st.px_count_all,
                px_count_valid: inside,
                px_count_visib: st.px_count_visib,
                visib_fract: st.visib_fract,
            });
            *per_obj.entry(*id).or_default() += 1;
        }
        for (obj_id, inst_count) in per_obj {
            targets.push(TestTarget {
                im_id,
                inst_count,
                obj_id,
                scene_id: 0,
            });
        }
        cameras.insert(
            im_id,
            SceneCamera {
                cam_k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                depth_scale: 1.0,
                cam_r_w2c: w2c.map(|p| p.r_row_major()),
                cam_t_w2c: w2c.map(|p| p.t.to_array()),
            },
        );
        gts.insert(im_id, gt);
        infos_out.insert(im_id, info);
        progress(im + 1, cfg.images);
    }
    // The annotation files last: a dataset whose JSON exists is complete.
    dpod_data::write_scene_camera(&scene.join("scene_camera.json"), &cameras)?;
    dpod_data::write_scene_gt(&scene.join("scene_gt.json"), &gts)?;
    dpod_data::write_scene_gt_info(&scene.join("scene_gt_info.json"), &infos_out)?;
    dpod_data::write_test_targets(&out.join("test_targets_bop19.json"), &targets)?;
    Ok(())
}
