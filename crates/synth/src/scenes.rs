//! Detector training images (paper, first stage; trained like the CENets on synthetic data
//! only): several objects at random poses rendered together at the network's input size, so
//! they occlude each other, on a random background, photometrically augmented. Labels are the
//! boxes of the visible pixels (BOP's `bbox_visib`) of each object visible enough; the others
//! are returned as boxes to ignore. With a [`TableLayout`] the objects stand on a textured
//! table plane, as in LM-O's test scenes, instead of floating at independent poses.
use std::sync::Arc;

use dpod_geometry::{DMat3, DVec3, Pose};
use dpod_gpu::GpuContext;
use dpod_mesh::{Mesh, Texture};
use dpod_render::{
    Intrinsics, MeshStore, NocsFrame, RenderInstance, RenderOptions, Renderer, View, NO_HIT,
};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::crops::{check_ranges, random_light};
use crate::{
    photometric, view_sphere_rotation, Backgrounds, Photometric, RotationPrior, SynthError,
    SynthModel,
};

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
    /// How each object's rotation is drawn (the camera's view of it at the image centre);
    /// unused with a `table`.
    pub rotations: RotationPrior,
    /// Objects standing on a table plane instead of at independent poses.
    pub table: Option<TableLayout>,
    /// Up to this many (`0 ..=`, uniformly) clutter models per image (see
    /// [`SceneSampler::with_clutter`]), placed as the labelled objects are and never labelled.
    pub max_clutter: usize,
}

/// Objects standing on a table (paper, "Data Preparation": the training poses should cover
/// the application's; LM-O's objects stand on a table seen from above). Per image one camera
/// elevation above the table and one roll, drawn as [`RotationPrior::ViewSphere`] draws them
/// and shared by every object, so that all their +z axes are the table's normal; each object
/// turns about it by its own azimuth and stands with the bottom of its box on the plane, at a
/// random image position whose ray meets the plane within the distance range. The table top
/// is drawn with one of `textures` (repeated every `tile` mm, drawn per table mesh) where
/// given; without textures only the layout applies.
#[derive(Clone, Debug, PartialEq)]
pub struct TableLayout {
    /// Camera elevation above the table plane, degrees (`0 <= low <= high <= 90`).
    pub elevation: (f64, f64),
    /// Camera roll about the optical axis, at most this many degrees (`0..=180`).
    pub roll: f64,
    /// Table-top textures, one table mesh each.
    pub textures: Vec<Texture>,
    /// Range of the texture's repeat length on the table, mm.
    pub tile: (f64, f64),
}

impl TableLayout {
    /// Checks the ranges: `0 <= low <= high <= 90` degrees of elevation, a roll within
    /// `0..=180`, `0 < low <= high` (finite) tile lengths.
    pub fn validate(&self) -> Result<(), String> {
        let (lo, hi) = self.elevation;
        if !(0.0..=90.0).contains(&lo) || !(0.0..=90.0).contains(&hi) || lo > hi {
            return Err(format!(
                "table elevation [{lo}, {hi}] must satisfy 0 <= low <= high <= 90"
            ));
        }
        if !(0.0..=180.0).contains(&self.roll) {
            return Err(format!("table roll {} must be within 0..=180", self.roll));
        }
        let (a, b) = self.tile;
        if !(a > 0.0 && a <= b && b.is_finite()) {
            return Err(format!(
                "table tile [{a}, {b}] must satisfy 0 < low <= high"
            ));
        }
        Ok(())
    }

    /// One camera elevation (uniform in its sine, as [`RotationPrior::ViewSphere`] draws it)
    /// and roll, radians; `rotation(azimuth)` of the returned closure stands an object on the
    /// table turned by `azimuth` (model to camera, so the table's normal is its `+z`).
    pub(crate) fn draw_camera(&self, rng: &mut impl Rng) -> impl Fn(f64) -> DMat3 {
        let (s0, s1) = (
            self.elevation.0.to_radians().sin(),
            self.elevation.1.to_radians().sin(),
        );
        let elevation = (s0 + (s1 - s0) * rng.random::<f64>())
            .clamp(-1.0, 1.0)
            .asin();
        let roll = self.roll.to_radians() * (2.0 * rng.random::<f64>() - 1.0);
        move |azimuth: f64| {
            DMat3::from_cols_array(&view_sphere_rotation(elevation, azimuth, roll)).transpose()
        }
    }
}

/// The closest two objects' footprint centres come on the table, in units of the sum of their
/// footprint radii (the footprint circles enclose the boxes' corners, so below 1 they may
/// touch at the sides but the models, narrower than their boxes, seldom intersect).
pub(crate) const MIN_TABLE_GAP: f64 = 0.6;

/// Tries per object to find a table position in the image, clear of the objects placed.
pub(crate) const TABLE_PLACEMENT_TRIES: usize = 24;

/// The side of the table top, mm: wide enough to reach the image's edges at the far end of
/// the distance range.
fn table_side(distance: (f64, f64)) -> f64 {
    4.0 * distance.1
}

/// An object's render instance at `pose` (model frame to camera).
fn instance(mesh: usize, pose: &Pose, nocs: Option<NocsFrame>) -> RenderInstance {
    RenderInstance {
        mesh,
        rotation: pose.r_row_major(),
        translation: pose.t.to_array(),
        nocs,
    }
}

/// One table top per texture of `layout`, wide enough for `distance` ([`table_side`]), the
/// repeat length of each drawn from a fixed seed.
pub(crate) fn table_meshes(layout: &TableLayout, distance: (f64, f64)) -> Vec<Mesh> {
    let side = table_side(distance);
    let mut rng = ChaCha8Rng::seed_from_u64(0x7ab1e);
    layout
        .textures
        .iter()
        .map(|tex| {
            let tile = rng.random_range(layout.tile.0..=layout.tile.1);
            table_mesh(side, tile, tex.clone())
        })
        .collect()
}

/// The render instance of one of `layout`'s table tops (store indices from `first_table`,
/// one drawn), lying in the plane through `through` that `rotation` stands objects on, turned
/// at random and shifted within a quarter of its side so that its edges show at times.
pub(crate) fn table_instance(
    layout: &TableLayout,
    distance: (f64, f64),
    rotation: &impl Fn(f64) -> DMat3,
    through: DVec3,
    first_table: usize,
    rng: &mut impl Rng,
) -> RenderInstance {
    let k = rng.random_range(0..layout.textures.len());
    let rot = rotation(std::f64::consts::TAU * rng.random::<f64>());
    let side = table_side(distance);
    let shift = rot
        * DVec3::new(
            rng.random_range(-0.25..0.25) * side,
            rng.random_range(-0.25..0.25) * side,
            0.0,
        );
    instance(first_table + k, &Pose::new(rot, through + shift), None)
}

/// A square table top of side `side` mm centred at the origin of the model's xy plane
/// (normal +z), `texture` repeated every `tile` mm.
fn table_mesh(side: f64, tile: f64, texture: Texture) -> Mesh {
    let h = 0.5 * side as f32;
    let r = (side / tile) as f32;
    Mesh {
        positions: vec![[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]],
        normals: Some(vec![[0.0, 0.0, 1.0]; 4]),
        colors: None,
        uvs: Some(vec![[0.0, 0.0], [r, 0.0], [r, r], [0.0, r]]),
        texture: Some(texture),
        triangles: vec![[0, 1, 2], [0, 2, 3]],
    }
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
    /// Models that are drawn but never labelled; in the store after `models`.
    clutter: Vec<SynthModel>,
    backgrounds: Backgrounds,
    pub config: SceneSamplerConfig,
}

impl SceneSampler {
    /// A sampler of `models` (labelled by their index) without clutter.
    pub fn new(
        ctx: Arc<GpuContext>,
        models: Vec<SynthModel>,
        backgrounds: Backgrounds,
        config: SceneSamplerConfig,
    ) -> Result<Self, SynthError> {
        Self::with_clutter(ctx, models, Vec::new(), backgrounds, config)
    }

    /// A sampler of `models` with `clutter`: other objects (e.g. another dataset's models,
    /// recoloured) that appear in the images as a real scene's other objects do, standing on
    /// the table or at random poses like the labelled ones, occluding and occluded, but never
    /// labelled, so that the detector learns not to fire on them (`config.max_clutter` per
    /// image).
    pub fn with_clutter(
        ctx: Arc<GpuContext>,
        models: Vec<SynthModel>,
        clutter: Vec<SynthModel>,
        backgrounds: Backgrounds,
        config: SceneSamplerConfig,
    ) -> Result<Self, SynthError> {
        if models.is_empty() {
            return Err(SynthError::Config("no models".into()));
        }
        if config.max_clutter > 0 && clutter.is_empty() {
            return Err(SynthError::Config(format!(
                "max_clutter {} without clutter models",
                config.max_clutter
            )));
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
        // Table meshes follow the models in the store, the repeat length drawn per texture.
        let mut tables = Vec::new();
        if let Some(t) = &c.table {
            t.validate().map_err(SynthError::Config)?;
            tables = table_meshes(t, c.distance);
        }
        let refs: Vec<&Mesh> = models
            .iter()
            .chain(clutter.iter())
            .map(|m| &m.mesh)
            .chain(tables.iter())
            .collect();
        let store = MeshStore::new(&ctx, &refs)?;
        Ok(Self {
            renderer: Renderer::new(ctx),
            store,
            models,
            clutter,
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
        view.light = random_light(rng, &c.photometric);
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
        // Clutter follows the labelled objects, as store indices after the models'.
        let mut picked = picked;
        if c.max_clutter > 0 {
            let n = self.models.len();
            for _ in 0..rng.random_range(0..=c.max_clutter) {
                picked.push(n + rng.random_range(0..self.clutter.len()));
            }
        }
        if let Some(table) = &c.table {
            self.plan_table(table, picked, &mut view, rng);
            return view;
        }
        let fk = c.intrinsics;
        let (w, h) = (c.image_size.0 as f64, c.image_size.1 as f64);
        for m in picked {
            let model = self.model(m);
            let rot = DMat3::from_cols_array(&c.rotations.sample(rng)).transpose();
            let z = rng.random_range(c.distance.0..=c.distance.1);
            let u = rng.random_range(0.05..0.95) * w;
            let v = rng.random_range(0.05..0.95) * h;
            let centre =
                DVec3::from_array(model.frame.min) + 0.5 * DVec3::from_array(model.frame.size);
            let target = DVec3::new((u - fk.cx) / fk.fx * z, (v - fk.cy) / fk.fy * z, z);
            let pose = Pose::new(rot, target - rot * centre);
            view.instances.push(instance(m, &pose, Some(model.frame)));
        }
        view
    }

    /// The model of store index `m`: a labelled model or clutter.
    fn model(&self, m: usize) -> &SynthModel {
        self.models
            .get(m)
            .unwrap_or_else(|| &self.clutter[m - self.models.len()])
    }

    /// Places `picked` on a table (see [`TableLayout`]) and, with textures, the table itself
    /// as the view's last instance. Objects without a free position are left out.
    fn plan_table(
        &self,
        table: &TableLayout,
        picked: Vec<usize>,
        view: &mut View,
        rng: &mut ChaCha8Rng,
    ) {
        let c = &self.config;
        let rotation = table.draw_camera(rng);
        // The table's normal in the camera (every azimuth gives the same).
        let normal = rotation(0.0) * DVec3::Z;
        let fk = c.intrinsics;
        let (w, h) = (c.image_size.0 as f64, c.image_size.1 as f64);
        let ray = |u: f64, v: f64| DVec3::new((u - fk.cx) / fk.fx, (v - fk.cy) / fk.fy, 1.0);
        // The plane through a point at a random distance in the middle of the image.
        let anchor = rng.random_range(c.distance.0..=c.distance.1)
            * ray(
                rng.random_range(0.3..0.7) * w,
                rng.random_range(0.3..0.7) * h,
            );
        let height = normal.dot(anchor);
        let mut placed: Vec<(DVec3, f64)> = Vec::new();
        for m in picked {
            let model = self.model(m);
            let (bottom, radius) = model.footprint();
            for _ in 0..TABLE_PLACEMENT_TRIES {
                let r = ray(
                    rng.random_range(0.05..0.95) * w,
                    rng.random_range(0.05..0.95) * h,
                );
                let azimuth = std::f64::consts::TAU * rng.random::<f64>();
                let along = normal.dot(r);
                if along.abs() < 1e-9 {
                    continue;
                }
                let foot = (height / along) * r;
                // In front, within the distance range, and not inside an object placed.
                if !(c.distance.0..=c.distance.1).contains(&foot.z)
                    || placed
                        .iter()
                        .any(|(p, q)| (foot - *p).length() < MIN_TABLE_GAP * (radius + q))
                {
                    continue;
                }
                let rot = rotation(azimuth);
                let pose = Pose::new(rot, foot - rot * bottom);
                view.instances.push(instance(m, &pose, Some(model.frame)));
                placed.push((foot, radius));
                break;
            }
        }
        if !table.textures.is_empty() {
            let first_table = self.models.len() + self.clutter.len();
            view.instances.push(table_instance(
                table,
                c.distance,
                &rotation,
                anchor,
                first_table,
                rng,
            ));
        }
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
        // Camera pixels per image pixel (the letterbox shrinks the camera image).
        let camera_px = 1.0 / self.render_intrinsics().1;
        let mut images = Vec::with_capacity(n);
        for chunk in views.chunks(per_call) {
            images.extend(
                self.renderer
                    .render(&self.store, chunk, &RenderOptions::default())?,
            );
        }
        let n_models = self.models.len();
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
            photometric(&mut rgb, w, h, &cfg.photometric, camera_px, rng);
            let mut boxes = Vec::new();
            let mut ignore = Vec::new();
            let mut poses = Vec::new();
            // The models' instances (clutter and a table, drawn after them, are not labelled).
            let objects = view.instances.iter().take_while(|i| i.mesh < n_models);
            for (k, inst) in objects.enumerate() {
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
