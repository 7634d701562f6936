//! Detector training images (paper, first stage; trained like the CENets on synthetic data
//! only): several objects at random poses rendered together at the network's input size, so
//! they occlude each other, on a random background, photometrically augmented. Labels are the
//! boxes of the visible pixels (BOP's `bbox_visib`) of each object visible enough; the others
//! are returned as boxes to ignore.
use std::sync::Arc;

use dpod_geometry::{DMat3, DVec3, Pose};
use dpod_gpu::GpuContext;
use dpod_mesh::Mesh;
use dpod_render::{Intrinsics, MeshStore, RenderInstance, RenderOptions, Renderer, View, NO_HIT};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::crops::{check_ranges, random_light};
use crate::{photometric, Backgrounds, Photometric, RotationPrior, SynthError, SynthModel};

/// Sampling ranges of [`SceneSampler`].
#[derive(Clone, Debug)]
pub struct SceneSamplerConfig {
    /// The rendered image (the network input), pixels.
    pub width: u32,
    pub height: u32,
    /// The full camera and its image size; the render is this camera letterboxed into
    /// `width × height`, as inference letterboxes real images.
    pub intrinsics: Intrinsics,
    pub image_size: (u32, u32),
    /// Object distance range (camera z of the model's box centre), mm.
    pub distance: (f64, f64),
    /// Objects per image: 1 ..= this, distinct models unless `repeat_models`.
    pub max_objects: usize,
    /// Several instances of one model may appear in an image (each instance draws its model).
    pub repeat_models: bool,
    /// An object is labelled when at least this fraction of its silhouette is visible and it
    /// covers at least `min_pixels`; other visible objects are returned in `ignore`.
    pub min_visible_fraction: f64,
    pub min_pixels: u64,
    /// Render at this multiple of the resolution and average down (anti-aliasing, closer to
    /// a shrunk camera image).
    pub supersample: u32,
    pub photometric: Photometric,
    /// How each object's rotation is drawn (the camera's view of it at the image centre).
    pub rotations: RotationPrior,
}

/// One training image.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneSample {
    /// Interleaved RGB, `width × height`.
    pub rgb: Vec<u8>,
    /// Labelled objects: (model index, `[x0, y0, x1, y1]` of the visible pixels).
    pub boxes: Vec<(usize, [f32; 4])>,
    /// Visible but unlabelled objects.
    pub ignore: Vec<[f32; 4]>,
    /// Every placed object: model index and pose in the full camera.
    pub poses: Vec<(usize, Pose)>,
}

/// Draws detector training images, deterministically per (seed, sample index), rendered in
/// batches on the GPU.
pub struct SceneSampler {
    renderer: Renderer,
    store: MeshStore,
    models: Vec<SynthModel>,
    backgrounds: Backgrounds,
    pub config: SceneSamplerConfig,
}

impl SceneSampler {
    pub fn new(
        ctx: Arc<GpuContext>,
        models: Vec<SynthModel>,
        backgrounds: Backgrounds,
        config: SceneSamplerConfig,
    ) -> Result<Self, SynthError> {
        if models.is_empty() {
            return Err(SynthError::Config("no models".into()));
        }
        let c = &config;
        check_ranges(
            c.width.min(c.height),
            &c.intrinsics,
            c.image_size,
            c.distance,
        )?;
        if c.max_objects == 0
            || c.supersample == 0
            || !(0.0..=1.0).contains(&c.min_visible_fraction)
        {
            return Err(SynthError::Config(format!(
                "max_objects {}, supersample {} must be positive and min_visible_fraction {} in \
                 [0, 1]",
                c.max_objects, c.supersample, c.min_visible_fraction
            )));
        }
        c.rotations.validate().map_err(SynthError::Config)?;
        c.photometric
            .validate()
            .map_err(|e| SynthError::Config(format!("photometric: {e}")))?;
        let refs: Vec<&Mesh> = models.iter().map(|m| &m.mesh).collect();
        let store = MeshStore::new(&ctx, &refs)?;
        Ok(Self {
            renderer: Renderer::new(ctx),
            store,
            models,
            backgrounds,
            config,
        })
    }

    fn rng(seed: u64, index: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(
            seed ^ index.wrapping_add(1).wrapping_mul(0xd1b5_4a32_d192_ed03) ^ 0x5ce0e,
        )
    }

    /// The render camera: the full camera letterboxed into the input, times `supersample`.
    fn render_intrinsics(&self) -> (Intrinsics, f64, [f64; 2]) {
        let c = &self.config;
        let (iw, ih) = (c.image_size.0 as f64, c.image_size.1 as f64);
        let scale = (c.width as f64 / iw).min(c.height as f64 / ih);
        let pad = [
            0.5 * (c.width as f64 - iw * scale),
            0.5 * (c.height as f64 - ih * scale),
        ];
        let s = c.supersample as f64;
        let k = c.intrinsics;
        (
            Intrinsics {
                fx: k.fx * scale * s,
                fy: k.fy * scale * s,
                cx: (k.cx * scale + pad[0]) * s,
                cy: (k.cy * scale + pad[1]) * s,
            },
            scale,
            pad,
        )
    }

    fn plan(&self, rng: &mut ChaCha8Rng) -> View {
        let c = &self.config;
        let (k, _, _) = self.render_intrinsics();
        let s = c.supersample;
        let mut view = View::new(k, c.width * s, c.height * s);
        view.light = random_light(rng);
        let picked: Vec<usize> = if c.repeat_models {
            let count = rng.random_range(1..=c.max_objects);
            (0..count)
                .map(|_| rng.random_range(0..self.models.len()))
                .collect()
        } else {
            let count = rng.random_range(1..=c.max_objects.min(self.models.len()));
            let mut order: Vec<usize> = (0..self.models.len()).collect();
            order.shuffle(rng);
            order.truncate(count);
            order
        };
        let fk = c.intrinsics;
        let (w, h) = (c.image_size.0 as f64, c.image_size.1 as f64);
        for m in picked {
            let model = &self.models[m];
            let rot = DMat3::from_cols_array(&c.rotations.sample(rng)).transpose();
            let z = rng.random_range(c.distance.0..=c.distance.1);
            let u = rng.random_range(0.05..0.95) * w;
            let v = rng.random_range(0.05..0.95) * h;
            let centre =
                DVec3::from_array(model.frame.min) + 0.5 * DVec3::from_array(model.frame.size);
            let target = DVec3::new((u - fk.cx) / fk.fx * z, (v - fk.cy) / fk.fy * z, z);
            let pose = Pose::new(rot, target - rot * centre);
            view.instances.push(RenderInstance {
                mesh: m,
                rotation: pose.r_row_major(),
                translation: pose.t.to_array(),
                nocs: Some(model.frame),
            });
        }
        view
    }

    /// Samples `first .. first + n`: the same (seed, index) always gives the same image.
    pub fn sample(
        &mut self,
        seed: u64,
        first: u64,
        n: usize,
    ) -> Result<Vec<SceneSample>, SynthError> {
        let cfg = self.config.clone();
        let mut rngs: Vec<ChaCha8Rng> = (0..n as u64).map(|i| Self::rng(seed, first + i)).collect();
        let views: Vec<View> = rngs.iter_mut().map(|r| self.plan(r)).collect();
        // Batches of views small enough for the device's per-binding limit (the NOCS image
        // of a view takes 16 bytes per pixel).
        let (w, h, s) = (
            cfg.width as usize,
            cfg.height as usize,
            cfg.supersample as usize,
        );
        let limit = self
            .renderer
            .context()
            .limits
            .max_storage_buffer_binding_size as usize;
        let per_call = (limit / (16 * w * h * s * s)).clamp(1, 16);
        let mut images = Vec::with_capacity(n);
        for chunk in views.chunks(per_call) {
            images.extend(
                self.renderer
                    .render(&self.store, chunk, &RenderOptions::default())?,
            );
        }
        let mut out = Vec::with_capacity(n);
        for ((view, image), rng) in views.iter().zip(images).zip(rngs.iter_mut()) {
            let mut rgb = self.backgrounds.sample(rng, cfg.width, cfg.height)?;
            // Average the supersampled render down; background subsamples keep the photo.
            for y in 0..h {
                for x in 0..w {
                    let mut acc = [0u32; 3];
                    let mut hits = 0u32;
                    for sy in 0..s {
                        for sx in 0..s {
                            let p = (y * s + sy) * w * s + x * s + sx;
                            if image.instance[p] != NO_HIT {
                                for (a, &v) in acc.iter_mut().zip(&image.rgb[p]) {
                                    *a += v as u32;
                                }
                                hits += 1;
                            }
                        }
                    }
                    if hits > 0 {
                        let total = (s * s) as u32;
                        let q = (y * w + x) * 3;
                        for c in 0..3 {
                            let bg = rgb[q + c] as u32 * (total - hits);
                            rgb[q + c] = ((acc[c] + bg + total / 2) / total) as u8;
                        }
                    }
                }
            }
            photometric(&mut rgb, w, h, &cfg.photometric, rng);
            let mut boxes = Vec::new();
            let mut ignore = Vec::new();
            let mut poses = Vec::new();
            for (k, inst) in view.instances.iter().enumerate() {
                poses.push((
                    inst.mesh,
                    Pose::from_row_major(&inst.rotation, &inst.translation),
                ));
                let st = image.instance_stats(k);
                if st.px_count_visib == 0 {
                    continue;
                }
                let b = st.bbox_visib;
                let f = s as f32;
                let bbox = [
                    b[0] as f32 / f,
                    b[1] as f32 / f,
                    (b[0] + b[2] + 1) as f32 / f,
                    (b[1] + b[3] + 1) as f32 / f,
                ];
                let pixels = st.px_count_visib / (s * s) as u64;
                if st.visib_fract >= cfg.min_visible_fraction && pixels >= cfg.min_pixels {
                    boxes.push((inst.mesh, bbox));
                } else {
                    ignore.push(bbox);
                }
            }
            out.push(SceneSample {
                rgb,
                boxes,
                ignore,
                poses,
            });
        }
        Ok(out)
    }
}
