//! CENet training crops (paper, "Data Preparation"; DPOD's random-background scheme): the object
//! at a random pose and distance, its tight box jittered (so the network tolerates detector
//! noise) and squared exactly as at inference, rendered straight into the crop through the
//! crop's intrinsics, optionally partly occluded by another object, composited on a random
//! background and photometrically augmented. Targets: the visible mask and the NOCS of the
//! symmetry-disambiguated pose.
use std::sync::Arc;

use dpod_cenet::{
    fill_holes_nearest, local_mean_subtract, CropTransform, IMAGENET_MEAN, IMAGENET_STD,
};
use dpod_geometry::{DMat3, DQuat, DVec2, DVec3, Pose, Symmetries};
use dpod_gpu::GpuContext;
use dpod_mesh::Mesh;
use dpod_render::{
    Intrinsics, Light, MeshStore, NocsFrame, RenderInstance, RenderOptions, RenderedView, Renderer,
    View, NO_HIT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scenes::{table_instance, table_meshes, MIN_TABLE_GAP, TABLE_PLACEMENT_TRIES};
use crate::{
    camera_resolution, photometric, random_rotation, Backgrounds, Photometric, RotationPrior,
    SynthError, TableLayout,
};

/// Input modality of the crops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Modality {
    /// ImageNet-normalised RGB, 3 planes.
    Rgb,
    /// Depth (mm) with holes filled and eq. 8 applied, 1 plane.
    Depth,
}

/// One object the sampler can draw.
#[derive(Clone, Debug)]
pub struct SynthModel {
    pub mesh: Mesh,
    /// NOCS frame (the `models_info.json` bounding box).
    pub frame: NocsFrame,
    pub symmetries: Symmetries,
}

impl SynthModel {
    /// A copy of the mesh simplified to `tolerance` × the NOCS box's diagonal, the vertex
    /// colours kept within [`CROP_MESH_COLOR_TOLERANCE`] (`dpod_mesh::simplify_colored`).
    pub fn simplified_mesh(&self, tolerance: f64) -> Result<Mesh, dpod_mesh::ValidationError> {
        let diag = DVec3::from_array(self.frame.size).length();
        dpod_mesh::simplify_colored(
            &self.mesh,
            (tolerance * diag) as f32,
            CROP_MESH_COLOR_TOLERANCE,
            0,
        )
        .map(|s| s.mesh)
    }

    /// Standing on a table (`+z` up): the bottom centre of the NOCS box, where it meets the
    /// table, and the radius of the box's footprint, mm.
    pub(crate) fn footprint(&self) -> (DVec3, f64) {
        let (lo, size) = (
            DVec3::from_array(self.frame.min),
            DVec3::from_array(self.frame.size),
        );
        let bottom = DVec3::new(lo.x + 0.5 * size.x, lo.y + 0.5 * size.y, lo.z);
        (bottom, 0.5 * size.x.hypot(size.y))
    }
}

/// Sampling ranges.
#[derive(Clone, Debug)]
pub struct CropSamplerConfig {
    /// Crop side (network input size).
    pub size: u32,
    /// The full camera the poses are drawn for, and its image size.
    pub intrinsics: Intrinsics,
    pub image_size: (u32, u32),
    /// Object distance range (camera z of the box centre), mm.
    pub distance: (f64, f64),
    /// Each box side moves by up to this fraction of the box size.
    pub box_jitter: f64,
    /// Probability of an occluding second object.
    pub occluder_probability: f64,
    /// The occluder may hide at most this fraction of the target's silhouette.
    pub max_occlusion: f64,
    pub photometric: Photometric,
    pub modality: Modality,
    /// Indices of the models that may be the target (empty: any); every model may occlude.
    pub targets: Vec<usize>,
    /// The target's rotations (occluders are always uniformly rotated).
    pub rotations: RotationPrior,
    /// Crops are rendered from copies of the meshes simplified (`dpod_mesh::simplify_colored`)
    /// until they deviate by this fraction of the model's bounding-box diagonal, and their
    /// vertex colours by [`CROP_MESH_COLOR_TOLERANCE`]; 0 renders the meshes as they are. Poses
    /// and boxes come from the full meshes either way.
    pub mesh_tolerance: f64,
    /// Which box of the target the (jittered) crop is squared around.
    pub framing: CropFraming,
    /// Crops of targets smaller in the camera image than the crop are brought to the camera's
    /// resolution ([`camera_resolution`]), as a crop cut from a camera image is; otherwise
    /// they are rendered with the crop's detail.
    pub camera_resolution: bool,
    /// Crops of the target standing on a textured table among other objects, as in LM-O's
    /// scenes; `None`: every crop floats in front of a background photo.
    pub table: Option<CropTable>,
}

/// Table crops (see [`TableLayout`]): the target stands upright on a table seen from the
/// layout's elevation and roll (its rotation about the table's normal uniform; the config's
/// `rotations` apply to the other crops), and up to `neighbours` of the other models stand on
/// the table around it, turned at random, no closer than their footprints allow, so that they
/// occlude it (or not) as the objects of a real scene do; the floating occluder of the other
/// crops is not drawn. The table fills the crop below its far edge, the background photo
/// above it.
#[derive(Clone, Debug, PartialEq)]
pub struct CropTable {
    pub layout: TableLayout,
    /// Fraction of the crops drawn on a table, in `[0, 1]`.
    pub probability: f64,
    /// A table crop has `0 ..= neighbours` other models (uniformly) standing around the target.
    pub neighbours: usize,
}

/// A neighbour on the table stands this many times the sum of its and the target's
/// footprint radii from the target at most (and at least [`MIN_TABLE_GAP`] times it), so
/// that it shows in the crop and often in front of the target.
const MAX_NEIGHBOUR_GAP: f64 = 2.0;

/// The box a training crop is framed around before the jitter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CropFraming {
    /// The target's whole projected box, occluded parts included.
    #[default]
    Whole,
    /// The box of the target's visible pixels after occlusion, as test crops are framed
    /// (BOP's `bbox_visib`, or a detector's box of what it sees). An occluded target is
    /// rendered twice: around its whole box to find the visible pixels, then around their box.
    Visible,
}

/// [`CropSamplerConfig::mesh_tolerance`] of training runs: 0.5 % of the diagonal, about a
/// third of a pixel in a 64-pixel crop of the object.
pub const DEFAULT_CROP_MESH_TOLERANCE: f64 = 0.005;
/// Colour deviation (per channel, colours in [0, 1]) that the crop meshes' simplification
/// weighs as much as the geometric tolerance: about 10 / 255.
pub const CROP_MESH_COLOR_TOLERANCE: f32 = 0.04;

impl Default for CropSamplerConfig {
    /// 128-pixel crops, LM-O's camera, 350–1500 mm (the training issue's default).
    fn default() -> Self {
        Self {
            size: 128,
            intrinsics: Intrinsics {
                fx: 572.4114,
                fy: 573.57043,
                cx: 325.2611,
                cy: 242.04899,
            },
            image_size: (640, 480),
            distance: (350.0, 1500.0),
            box_jitter: 0.1,
            occluder_probability: 0.5,
            max_occlusion: 0.6,
            photometric: Photometric::default(),
            modality: Modality::Rgb,
            targets: Vec::new(),
            rotations: RotationPrior::Uniform,
            mesh_tolerance: 0.0,
            framing: CropFraming::Whole,
            camera_resolution: false,
            table: None,
        }
    }
}

/// One training sample.
#[derive(Clone, Debug, PartialEq)]
pub struct CropSample {
    /// Network input, planar `C × size × size`.
    pub input: Vec<f32>,
    pub channels: usize,
    /// Visible target pixels.
    pub mask: Vec<bool>,
    /// NOCS target (in [0, 1]³) at mask pixels, 0 elsewhere.
    pub nocs: Vec<[f32; 3]>,
    /// The augmented colour crop (interleaved RGB), for inspection.
    pub rgb: Vec<u8>,
    /// Which model, and its (disambiguated) pose in the full camera.
    pub model: usize,
    pub pose: Pose,
    /// Crop ↔ full image.
    pub crop: CropTransform,
}

/// Draws training crops, deterministically per (seed, sample index), batched on the GPU.
pub struct CropSampler {
    renderer: Renderer,
    store: MeshStore,
    models: Vec<SynthModel>,
    backgrounds: Backgrounds,
    pub config: CropSamplerConfig,
}

struct Planned {
    model: usize,
    pose: Pose,
    crop: CropTransform,
    view: View,
    /// The box jitter drawn: left, right, top and bottom sides' shifts as fractions of the
    /// box's width or height.
    jitter: [f64; 4],
    /// The view's first `kept` instances (the target, and a table) stay when the others
    /// (occluders) are dropped.
    kept: usize,
}

/// `bbox` with `jitter` (see [`Planned::jitter`]) applied, each side at least 1 pixel.
fn jittered(bbox: [f64; 4], jitter: [f64; 4]) -> [f64; 4] {
    let (bw, bh) = (bbox[2], bbox[3]);
    let [dx0, dx1, dy0, dy1] = [
        jitter[0] * bw,
        jitter[1] * bw,
        jitter[2] * bh,
        jitter[3] * bh,
    ];
    [
        bbox[0] + dx0,
        bbox[1] + dy0,
        (bw + dx1 - dx0).max(1.0),
        (bh + dy1 - dy0).max(1.0),
    ]
}

/// The image-space box `[x, y, w, h]` covered by the pixel squares of a box of `crop`'s
/// pixels given as [`dpod_render::InstanceStats::bbox_visib`] gives it (`w`, `h`: last minus
/// first pixel).
fn crop_pixels_to_image(bbox: [i32; 4], crop: &CropTransform) -> [f64; 4] {
    let [x, y, w, h] = bbox.map(f64::from);
    let a = crop.to_image(DVec2::new(x, y));
    let b = crop.to_image(DVec2::new(x + w + 1.0, y + h + 1.0));
    [a.x, a.y, b.x - a.x, b.y - a.y]
}

fn tight_box(mesh: &Mesh, pose: &Pose, k: &Intrinsics) -> [f64; 4] {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &mesh.positions {
        let c = pose.transform_point(DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
        let uv = [k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy];
        for d in 0..2 {
            lo[d] = lo[d].min(uv[d]);
            hi[d] = hi[d].max(uv[d]);
        }
    }
    [lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]]
}

/// Checks the ranges shared by the samplers: a positive image side, finite intrinsics with
/// positive focal lengths, a non-empty camera image, `0 < near <= far` (finite).
pub(crate) fn check_ranges(
    side: u32,
    k: &Intrinsics,
    image_size: (u32, u32),
    distance: (f64, f64),
) -> Result<(), SynthError> {
    if side == 0 {
        return Err(SynthError::Config("the image side is 0 pixels".into()));
    }
    if !([k.fx, k.fy].iter().all(|f| f.is_finite() && *f > 0.0)
        && k.cx.is_finite()
        && k.cy.is_finite())
    {
        return Err(SynthError::Config(format!(
            "intrinsics {k:?} must be finite with fx, fy > 0"
        )));
    }
    if image_size.0 == 0 || image_size.1 == 0 {
        return Err(SynthError::Config(format!(
            "camera image size {} × {} must be positive",
            image_size.0, image_size.1
        )));
    }
    let (near, far) = distance;
    if !(near.is_finite() && far.is_finite() && near > 0.0 && near <= far) {
        return Err(SynthError::Config(format!(
            "distance [{near}, {far}] mm must be finite with 0 < near <= far"
        )));
    }
    Ok(())
}

/// A random light from the camera's side (direction, grey level in [`Photometric::diffuse`],
/// ambient term in [`Photometric::ambient`]), with a highlight of strength up to
/// [`Photometric::specular`] (0 draws nothing).
pub(crate) fn random_light(rng: &mut impl Rng, p: &Photometric) -> Light {
    let range = |r: [f64; 2]| r[0]..r[1];
    let mut light = Light {
        direction: [
            rng.random_range(-0.8..0.8),
            rng.random_range(-0.8..0.8),
            1.0,
        ],
        color: [rng.random_range(range(p.diffuse)); 3],
        ambient: rng.random_range(range(p.ambient)),
        ..Light::default()
    };
    if p.specular > 0.0 {
        light.specular = rng.random_range(0.0..p.specular as f64);
        light.shininess = 2f64.powf(rng.random_range(2.0..7.0));
    }
    light
}

fn instance(model: usize, m: &SynthModel, pose: &Pose) -> RenderInstance {
    RenderInstance {
        mesh: model,
        rotation: pose.r_row_major(),
        translation: pose.t.to_array(),
        nocs: Some(m.frame),
    }
}

impl CropSampler {
    pub fn new(
        ctx: Arc<GpuContext>,
        models: Vec<SynthModel>,
        backgrounds: Backgrounds,
        config: CropSamplerConfig,
    ) -> Result<Self, SynthError> {
        if models.is_empty() {
            return Err(SynthError::Config("no models".into()));
        }
        if config.targets.iter().any(|&t| t >= models.len()) {
            return Err(SynthError::Config(format!(
                "target model indices {:?} for {} models",
                config.targets,
                models.len()
            )));
        }
        check_ranges(
            config.size,
            &config.intrinsics,
            config.image_size,
            config.distance,
        )?;
        // The depth modality draws holes of up to a sixth of the crop side.
        if config.modality == Modality::Depth && config.size < 12 {
            return Err(SynthError::Config(format!(
                "crop size {} is below 12 pixels, too small for depth crops",
                config.size
            )));
        }
        let c = &config;
        if !(c.box_jitter.is_finite() && (0.0..1.0).contains(&c.box_jitter)) {
            return Err(SynthError::Config(format!(
                "box_jitter must be in [0, 1), not {}",
                c.box_jitter
            )));
        }
        for (name, v) in [
            ("occluder_probability", c.occluder_probability),
            ("max_occlusion", c.max_occlusion),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(SynthError::Config(format!(
                    "{name} must be in [0, 1], not {v}"
                )));
            }
        }
        config.rotations.validate().map_err(SynthError::Config)?;
        config
            .photometric
            .validate()
            .map_err(|e| SynthError::Config(format!("photometric: {e}")))?;
        let tol = config.mesh_tolerance;
        if !(tol.is_finite() && (0.0..1.0).contains(&tol)) {
            return Err(SynthError::Config(format!(
                "mesh_tolerance must be in [0, 1), not {tol}"
            )));
        }
        let simplified: Option<Vec<Mesh>> = (tol > 0.0)
            .then(|| {
                models
                    .iter()
                    .enumerate()
                    .map(|(i, m)| {
                        m.simplified_mesh(tol)
                            .map_err(|e| SynthError::Config(format!("model {i}: {e}")))
                    })
                    .collect::<Result<_, _>>()
            })
            .transpose()?;
        // Table meshes follow the models in the store, the repeat length drawn per texture.
        let mut tables = Vec::new();
        if let Some(t) = &config.table {
            t.layout
                .validate()
                .map_err(|e| SynthError::Config(format!("table: {e}")))?;
            if !(0.0..=1.0).contains(&t.probability) {
                return Err(SynthError::Config(format!(
                    "table probability must be in [0, 1], not {}",
                    t.probability
                )));
            }
            tables = table_meshes(&t.layout, config.distance);
        }
        let models_refs: Vec<&Mesh> = match &simplified {
            Some(meshes) => meshes.iter().collect(),
            None => models.iter().map(|m| &m.mesh).collect(),
        };
        let refs: Vec<&Mesh> = models_refs.into_iter().chain(tables.iter()).collect();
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
        ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_add(1).wrapping_mul(0x9e37_79b9_7f4a_7c15))
    }

    fn centre(m: &SynthModel) -> DVec3 {
        DVec3::from_array(m.frame.min) + 0.5 * DVec3::from_array(m.frame.size)
    }

    fn plan(&self, rng: &mut ChaCha8Rng, occluded: bool) -> Planned {
        let cfg = &self.config;
        let k = cfg.intrinsics;
        let model = if cfg.targets.is_empty() {
            rng.random_range(0..self.models.len())
        } else {
            cfg.targets[rng.random_range(0..cfg.targets.len())]
        };
        let m = &self.models[model];
        // A table crop draws its camera above the table and the target's azimuth on it.
        let on_table = cfg
            .table
            .as_ref()
            .filter(|t| rng.random_bool(t.probability));
        let (drawn_rot, table_camera) = match on_table {
            Some(t) => {
                let camera = t.layout.draw_camera(rng);
                let azimuth = std::f64::consts::TAU * rng.random::<f64>();
                (DMat3::IDENTITY, Some((camera, azimuth)))
            }
            None => (
                DMat3::from_cols_array(&cfg.rotations.sample(rng)).transpose(),
                None,
            ),
        };
        let z = rng.random_range(cfg.distance.0..=cfg.distance.1);
        let (w, h) = cfg.image_size;
        let u = rng.random_range(0.2..0.8) * w as f64;
        let v = rng.random_range(0.2..0.8) * h as f64;
        let target = DVec3::new((u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z);
        // The table's elevation is that of the line of sight to the target (the optical axis
        // turned onto it), so the camera stays above the table wherever the target is.
        let table_rotation = table_camera.map(|(camera, azimuth)| {
            let toward = DMat3::from_quat(DQuat::from_rotation_arc(DVec3::Z, target.normalize()));
            (move |a: f64| toward * camera(a), azimuth)
        });
        let rot = table_rotation
            .as_ref()
            .map_or(drawn_rot, |(rotation, azimuth)| rotation(*azimuth));
        let drawn = Pose::new(rot, target - rot * Self::centre(m));
        // NOCS targets come from the disambiguated pose, which renders the same image.
        let pose = m.symmetries.canonical_pose(&drawn);
        let bbox = tight_box(&m.mesh, &pose, &k);
        let j = cfg.box_jitter;
        let jitter: [f64; 4] = std::array::from_fn(|_| rng.random_range(-j..=j));
        // A table crop's other instances: the table (where it has textures), then neighbours.
        let (table_instances, kept) = match (on_table, &table_rotation) {
            (Some(table), Some((rotation, _))) => (
                self.plan_table(table, rotation, model, &drawn, rng),
                1 + usize::from(!table.layout.textures.is_empty()),
            ),
            _ => (Vec::new(), 1),
        };
        let occluded = match on_table {
            Some(_) => table_instances.len() + 1 > kept,
            None => occluded,
        };
        // An occluded target framed by its visible box is first rendered around its whole
        // box, unjittered, so that every visible pixel is inside the crop.
        let bbox = if occluded && cfg.framing == CropFraming::Visible {
            bbox
        } else {
            jittered(bbox, jitter)
        };
        let crop = CropTransform::square(&bbox, cfg.size as usize, 1.0)
            .expect("a finite box of positive size");
        let (fx, fy, cx, cy) = crop.crop_intrinsics(k.fx, k.fy, k.cx, k.cy);
        let mut view = View::new(Intrinsics { fx, fy, cx, cy }, cfg.size, cfg.size);
        view.light = random_light(rng, &cfg.photometric);
        view.instances.push(instance(model, m, &pose));
        if on_table.is_some() {
            view.instances.extend(table_instances);
        } else if occluded {
            // Another object in front, shifted sideways by 0.4–0.9 of the target's radius.
            let o = rng.random_range(0..self.models.len());
            let om = &self.models[o];
            let oz = z * rng.random_range(0.6..0.9);
            let radius = 0.5 * DVec3::from_array(m.frame.size).length();
            let a = rng.random_range(0.0..std::f64::consts::TAU);
            let shift = rng.random_range(0.4..0.9) * radius * oz / z;
            let oc = DVec3::new(
                target.x * oz / z + shift * a.cos(),
                target.y * oz / z + shift * a.sin(),
                oz,
            );
            let orot = DMat3::from_cols_array(&random_rotation(rng)).transpose();
            let opose = Pose::new(orot, oc - orot * Self::centre(om));
            view.instances.push(instance(o, om, &opose));
        }
        Planned {
            model,
            pose,
            crop,
            view,
            jitter,
            kept,
        }
    }

    /// The instances of a table crop after its target (standing at `pose`, as drawn before
    /// its symmetry is disambiguated; `rotation` stands a model on the table): the table
    /// through the target's footprint (where the layout has textures), then up to
    /// `table.neighbours` other models standing around it.
    fn plan_table(
        &self,
        table: &CropTable,
        rotation: &impl Fn(f64) -> DMat3,
        model: usize,
        pose: &Pose,
        rng: &mut ChaCha8Rng,
    ) -> Vec<RenderInstance> {
        let mut instances = Vec::new();
        let (bottom, radius) = self.models[model].footprint();
        let foot = pose.transform_point(bottom);
        // The table's axes in the camera: every azimuth's model x and y span the plane.
        let (ax, ay) = (pose.r * DVec3::X, pose.r * DVec3::Y);
        let layout = &table.layout;
        if !layout.textures.is_empty() {
            instances.push(table_instance(
                layout,
                self.config.distance,
                rotation,
                foot,
                self.models.len(),
                rng,
            ));
        }
        let others: Vec<usize> = (0..self.models.len()).filter(|&o| o != model).collect();
        if others.is_empty() {
            return instances;
        }
        let mut placed = vec![(foot, radius)];
        for _ in 0..rng.random_range(0..=table.neighbours) {
            let o = others[rng.random_range(0..others.len())];
            let om = &self.models[o];
            let (obottom, oradius) = om.footprint();
            for _ in 0..TABLE_PLACEMENT_TRIES {
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                let gap = rng.random_range(MIN_TABLE_GAP..MAX_NEIGHBOUR_GAP) * (radius + oradius);
                let at = foot + gap * (a.cos() * ax + a.sin() * ay);
                let azimuth = std::f64::consts::TAU * rng.random::<f64>();
                // In front of the camera, and not inside an object placed.
                if at.z < 0.5 * self.config.distance.0
                    || placed
                        .iter()
                        .any(|(p, q)| (at - *p).length() < MIN_TABLE_GAP * (oradius + q))
                {
                    continue;
                }
                let orot = rotation(azimuth);
                instances.push(instance(o, om, &Pose::new(orot, at - orot * obottom)));
                placed.push((at, oradius));
                break;
            }
        }
        instances
    }

    /// [`CropFraming::Visible`]: each target still occluded is rendered again through a crop
    /// around the box of its visible pixels in `images`, with the sample's jitter.
    fn reframe_visible(
        &mut self,
        plans: &mut [Planned],
        images: &mut [RenderedView],
    ) -> Result<(), SynthError> {
        let cfg = &self.config;
        let k = cfg.intrinsics;
        let mut again = Vec::new();
        for (i, plan) in plans.iter_mut().enumerate() {
            if plan.view.instances.len() <= plan.kept {
                continue;
            }
            let stats = images[i].instance_stats(0);
            // The occlusion check keeps some of the target visible; no visible pixel (a target
            // outside its own crop) keeps the whole-box crop.
            if stats.px_count_visib == 0 {
                continue;
            }
            let bbox = crop_pixels_to_image(stats.bbox_visib, &plan.crop);
            let crop = CropTransform::square(&jittered(bbox, plan.jitter), cfg.size as usize, 1.0)
                .expect("a finite box of positive size");
            let (fx, fy, cx, cy) = crop.crop_intrinsics(k.fx, k.fy, k.cx, k.cy);
            plan.view.intrinsics = Intrinsics { fx, fy, cx, cy };
            plan.crop = crop;
            again.push(i);
        }
        self.render_again(plans, images, &again)
    }

    /// Renders the views of `plans[i]` for each `i` of `which` again into `images[i]`.
    fn render_again(
        &mut self,
        plans: &[Planned],
        images: &mut [RenderedView],
        which: &[usize],
    ) -> Result<(), SynthError> {
        if which.is_empty() {
            return Ok(());
        }
        let views: Vec<View> = which.iter().map(|&i| plans[i].view.clone()).collect();
        let rendered = self
            .renderer
            .render(&self.store, &views, &RenderOptions::default())?;
        for (&i, im) in which.iter().zip(rendered) {
            images[i] = im;
        }
        Ok(())
    }

    /// Samples `first .. first + n`: the same (seed, index) always gives the same sample.
    pub fn sample(
        &mut self,
        seed: u64,
        first: u64,
        n: usize,
    ) -> Result<Vec<CropSample>, SynthError> {
        let cfg = self.config.clone();
        let mut rngs: Vec<ChaCha8Rng> = (0..n as u64).map(|i| Self::rng(seed, first + i)).collect();
        let mut plans: Vec<Planned> = rngs
            .iter_mut()
            .map(|rng| {
                let occluded = rng.random_bool(cfg.occluder_probability);
                self.plan(rng, occluded)
            })
            .collect();
        let views: Vec<View> = plans.iter().map(|p| p.view.clone()).collect();
        let mut images = self
            .renderer
            .render(&self.store, &views, &RenderOptions::default())?;
        // Too much occlusion: drop the occluder (the target must stay visible).
        let redo: Vec<usize> = (0..n)
            .filter(|&i| {
                let im = &images[i];
                let visible = im.instance.iter().filter(|&&v| v == 0).count();
                let full = (0..im.pixel_count()).filter(|&p| im.covers(p, 0)).count();
                plans[i].view.instances.len() > plans[i].kept
                    && (visible as f64) < (1.0 - cfg.max_occlusion) * full as f64
            })
            .collect();
        for &i in &redo {
            let kept = plans[i].kept;
            plans[i].view.instances.truncate(kept);
        }
        self.render_again(&plans, &mut images, &redo)?;
        if cfg.framing == CropFraming::Visible {
            self.reframe_visible(&mut plans, &mut images)?;
        }
        let s = cfg.size as usize;
        let mut out = Vec::with_capacity(n);
        for ((plan, image), rng) in plans.into_iter().zip(images).zip(rngs.iter_mut()) {
            let mask: Vec<bool> = image.instance.iter().map(|&i| i == 0).collect();
            let nocs: Vec<[f32; 3]> = image
                .nocs
                .iter()
                .zip(&mask)
                .map(|(c, &m)| if m { *c } else { [0.0; 3] })
                .collect();
            let mut rgb = self.backgrounds.sample(rng, cfg.size, cfg.size)?;
            for p in 0..s * s {
                if image.instance[p] != NO_HIT {
                    rgb[p * 3..p * 3 + 3].copy_from_slice(&image.rgb[p]);
                }
            }
            if cfg.camera_resolution {
                camera_resolution(&mut rgb, s, plan.crop.scale);
            }
            photometric(&mut rgb, s, s, &cfg.photometric, plan.crop.scale, rng);
            let (input, channels) = match cfg.modality {
                Modality::Rgb => {
                    let mut input = vec![0.0f32; 3 * s * s];
                    for p in 0..s * s {
                        for c in 0..3 {
                            input[c * s * s + p] = (rgb[p * 3 + c] as f32 / 255.0
                                - IMAGENET_MEAN[c])
                                / IMAGENET_STD[c];
                        }
                    }
                    (input, 3)
                }
                Modality::Depth => (
                    depth_input(&image.depth, &image.instance, s, plan.pose.t.z, rng)?,
                    1,
                ),
            };
            out.push(CropSample {
                input,
                channels,
                mask,
                nocs,
                rgb,
                model: plan.model,
                pose: plan.pose,
                crop: plan.crop,
            });
        }
        Ok(out)
    }
}

/// The depth modality (paper, "Depth Data Preparation"): a smooth random background depth
/// behind the object, Gaussian noise on the foreground, random holes, then hole filling and
/// eq. 8 (T = 5).
fn depth_input(
    depth: &[f32],
    instance: &[u32],
    s: usize,
    z: f64,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<f32>, SynthError> {
    let base = z + rng.random_range(100.0..600.0);
    let (gx, gy) = (rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
    let waves: Vec<[f64; 3]> = (0..3)
        .map(|_| {
            [
                rng.random_range(0.5..3.0) / s as f64,
                rng.random_range(0.0..6.3),
                rng.random_range(5.0..40.0),
            ]
        })
        .collect();
    let noise = rng.random_range(0.0..3.0f64);
    let mut d = vec![0.0f32; s * s];
    for p in 0..s * s {
        let (x, y) = ((p % s) as f64, (p / s) as f64);
        d[p] = if instance[p] != NO_HIT {
            let u1: f64 = rng.random_range(f64::EPSILON..1.0);
            let u2: f64 = rng.random();
            let g = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            (depth[p] as f64 + noise * g) as f32
        } else {
            let wave: f64 = waves
                .iter()
                .map(|w| w[2] * (std::f64::consts::TAU * w[0] * (x + 0.7 * y) + w[1]).sin())
                .sum();
            (base + gx * x + gy * y + wave) as f32
        };
    }
    for _ in 0..rng.random_range(0..6) {
        let (hw, hh) = (rng.random_range(1..s / 6), rng.random_range(1..s / 6));
        let (x0, y0) = (rng.random_range(0..s - hw), rng.random_range(0..s - hh));
        for y in y0..y0 + hh {
            for x in x0..x0 + hw {
                d[y * s + x] = 0.0;
            }
        }
    }
    fill_holes_nearest(&mut d, s, s).map_err(|e| SynthError::Config(e.to_string()))?;
    Ok(local_mean_subtract(&d, s, s, 5))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `photometric.specular` 0 draws the light as before (the stream of samples is
    /// unchanged); above 0 the same direction, colour and ambient term, plus a highlight of
    /// strength in `0..specular` and exponent in 4..128.
    #[test]
    fn random_light_draws_a_highlight_only_when_asked() {
        for seed in 0..50 {
            let draw = |s: f32| {
                let p = Photometric {
                    specular: s,
                    ..Photometric::default()
                };
                random_light(&mut ChaCha8Rng::seed_from_u64(seed), &p)
            };
            let plain = draw(0.0);
            assert_eq!(
                (plain.specular, plain.shininess),
                (0.0, Light::default().shininess)
            );
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let before = (
                [
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.8..0.8),
                    1.0,
                ],
                [rng.random_range(0.4..0.9); 3],
                rng.random_range(0.15..0.5),
            );
            assert_eq!((plain.direction, plain.color, plain.ambient), before);
            let glossy = draw(0.6);
            assert_eq!(
                (glossy.direction, glossy.color, glossy.ambient),
                (plain.direction, plain.color, plain.ambient)
            );
            assert!((0.0..0.6).contains(&glossy.specular), "{}", glossy.specular);
            assert!(
                (4.0..=128.0).contains(&glossy.shininess),
                "{}",
                glossy.shininess
            );
        }
    }

    /// `photometric.ambient` and `diffuse` move the light's ambient term and grey level into
    /// their ranges and change nothing else: the same seed draws the same direction, and the
    /// random numbers after the light are the same as with the default ranges.
    #[test]
    fn the_light_ranges_bound_ambient_and_diffuse_and_keep_the_stream() {
        let soft = Photometric {
            ambient: [0.45, 0.8],
            diffuse: [0.1, 0.35],
            ..Photometric::default()
        };
        assert!(soft.validate().is_ok());
        let (mut amb, mut dif) = (Vec::new(), Vec::new());
        for seed in 0..200 {
            let mut a = ChaCha8Rng::seed_from_u64(seed);
            let mut b = ChaCha8Rng::seed_from_u64(seed);
            let plain = random_light(&mut a, &Photometric::default());
            let flat = random_light(&mut b, &soft);
            assert_eq!(plain.direction, flat.direction);
            assert!((0.45..0.8).contains(&flat.ambient), "{}", flat.ambient);
            assert!((0.1..0.35).contains(&flat.color[0]), "{:?}", flat.color);
            assert_eq!(flat.color, [flat.color[0]; 3], "a grey light");
            assert_eq!(
                a.random::<u64>(),
                b.random::<u64>(),
                "the stream after the light"
            );
            amb.push(flat.ambient);
            dif.push(flat.color[0]);
        }
        // Spread over the ranges, not stuck at an end.
        let spread = |v: &[f64]| {
            v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(spread(&amb) > 0.3 && spread(&dif) > 0.2);
        for bad in [
            [0.5, 0.5],
            [0.6, 0.2],
            [-0.1, 0.3],
            [0.1, f64::NAN],
            [0.1, 2.5],
        ] {
            let p = Photometric {
                ambient: bad,
                ..Photometric::default()
            };
            let e = p.validate().unwrap_err();
            assert!(e.contains("ambient"), "{e}");
            let p = Photometric {
                diffuse: bad,
                ..Photometric::default()
            };
            assert!(p.validate().unwrap_err().contains("diffuse"));
        }
    }
}
