//! Training the 2D detector (`dpod train --task detect`) on synthetic multi-object scenes
//! (`dpod_synth::SceneSampler`): the same machinery as the CENet runs — a JSON config, a
//! progress bar, validation every N steps on a fixed synthetic set (recall at IoU 0.5, mean
//! IoU of each object's best box, precision), a CSV log with a PNG of the curves, and atomic
//! checkpoints (weights, Adam moments, step) from which `--resume` continues to bit-identical
//! weights. Anchors are fitted once to the boxes of a fixed synthetic sample.
//!
//! Output folder: `config.json`, `checkpoint.safetensors`, `log.csv`, `curves.png`,
//! `validation.json` and `detector.safetensors` (the final weights); with `average` in the
//! config also `detector_average.safetensors` (the mean of the tail's weights, as a CENet
//! run's `model_average.safetensors`) and its `validation_average.json`.
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use dpod_detect::{
    build_targets, detection_metrics, fit_anchors, letterbox_input, Backbone, DetectOptions,
    DetectionMetrics, Detector, DetectorConfig, DetectorWeights, GtBox, ImageTargets,
    TrainableDetector, ANCHORS_PER_SCALE,
};
use dpod_gpu::GpuContext;
use dpod_nn::AdamConfig;
use dpod_plot::Series;
use dpod_render::Intrinsics;
use dpod_synth::{Backgrounds, Photometric, SceneSample, SceneSampler, SceneSamplerConfig};
use serde::{Deserialize, Serialize};

use crate::{
    load_synth_models, CameraConfig, RotationConfig, TrainError, TrainOptions, WeightAverage,
    WeightMean,
};

const VALIDATION_SEED: u64 = 0x0de7_ec70_7a11_da7e;
const ANCHOR_SEED: u64 = 0x00a1_c402_5eed;
const STEP_KEY: &str = "dpod_train_step";
const TRAIN_CONFIG_KEY: &str = "dpod_train_config";
const M_PREFIX: &str = "adam.m/";
const V_PREFIX: &str = "adam.v/";
const AVERAGE_PREFIX: &str = "average/";
const AVERAGE_COUNT_KEY: &str = "dpod_average_count";
/// Validation images per forward pass.
const VAL_BATCH: usize = 8;

/// The network part of a detector run (objects and anchors are filled in by the run).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectNetwork {
    pub input_width: usize,
    pub input_height: usize,
    /// `"plain"` (default) or `"mobilenet_v2"` (see [`dpod_detect::Backbone`]).
    #[serde(default, skip_serializing_if = "Backbone::is_plain")]
    pub backbone: Backbone,
    pub widths: [usize; 5],
}

/// Scene ranges of a detector run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    pub camera: CameraConfig,
    pub distance: [f64; 2],
    pub max_objects: usize,
    /// Allow several instances of one object per image.
    pub repeat_models: bool,
    pub min_visible_fraction: f64,
    pub min_pixels: u64,
    pub supersample: u32,
    /// Each object's rotation: `"uniform"` (default) or `{"view_sphere": ...}` as in a CENet
    /// run's `sampler.rotations`.
    #[serde(skip_serializing_if = "RotationConfig::is_uniform")]
    pub rotations: RotationConfig,
    /// The photometric augmentation's ranges, as a CENet run's `sampler.photometric` (absent:
    /// the augmentation's defaults).
    #[serde(skip_serializing_if = "is_default_photometric")]
    pub photometric: Photometric,
    /// Render the scenes from copies of the models simplified to this fraction of their
    /// bounding-box diagonal (colours kept, as a CENet run's `sampler.mesh_tolerance`); 0 (the
    /// default) renders the meshes as loaded.
    #[serde(skip_serializing_if = "is_zero")]
    pub mesh_tolerance: f64,
    /// Objects standing on a textured table (see [`TableConfig`]) instead of at independent
    /// `rotations`; absent: independent poses.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub table: Option<TableConfig>,
    /// Unlabelled clutter from another models folder ([`ClutterConfig`]); absent: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clutter: Option<ClutterConfig>,
}

/// `scenes.clutter`: other objects in the images that the detector must not report (the
/// real scenes' other objects), drawn from a BOP models folder (e.g. another dataset's),
/// each model in `colours` random solid colours, placed as the labelled objects are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutterConfig {
    /// The models folder (`obj_NNNNNN.ply`, relative to the config file).
    pub models: PathBuf,
    /// Object ids of the folder left out (e.g. a model too like a labelled one).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub exclude: Vec<u32>,
    /// Up to this many clutter objects per image (`0 ..=`, uniformly).
    pub max_count: usize,
    /// Solid colours per model (hue uniform, saturation and value in 0.2–1), drawn by the
    /// run's seed (default 3).
    #[serde(default = "default_clutter_colours")]
    pub colours: usize,
    /// Textured copies per model besides the solid ones (default 0): each covered with one of
    /// `texture_count` images of the folder `textures` (relative to the config file), drawn by
    /// the run's seed, projected along the axis of each vertex normal's largest component
    /// and repeated every `tile` mm (a range; drawn per copy), as printed packaging, labels
    /// and wood grain cover the real scenes' other objects. None of these four is serialised
    /// at its default, so the config of a run from before them compares equal on `--resume`.
    #[serde(default, skip_serializing_if = "is_zero_count")]
    pub textured: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub textures: Option<PathBuf>,
    #[serde(
        default = "default_table_textures",
        skip_serializing_if = "is_default_texture_count"
    )]
    pub texture_count: usize,
    #[serde(
        default = "default_clutter_tile",
        skip_serializing_if = "is_default_clutter_tile"
    )]
    pub tile: [f64; 2],
}

fn default_clutter_colours() -> usize {
    3
}

fn default_clutter_tile() -> [f64; 2] {
    [40.0, 200.0]
}

fn is_zero_count(n: &usize) -> bool {
    *n == 0
}

fn is_default_texture_count(n: &usize) -> bool {
    *n == default_table_textures()
}

fn is_default_clutter_tile(t: &[f64; 2]) -> bool {
    *t == default_clutter_tile()
}

impl ClutterConfig {
    /// The clutter models: each kept model of the folder, simplified to `tolerance` (0: as
    /// loaded), in `colours` solid colours drawn by `seed`.
    fn load(&self, tolerance: f64, seed: u64) -> Result<Vec<dpod_synth::SynthModel>, TrainError> {
        use rand::{Rng, SeedableRng};
        let textures = match (&self.textures, self.textured) {
            (Some(dir), n) if n > 0 => load_textures(dir, self.texture_count, seed ^ 0xc1_7e47)?,
            _ => Vec::new(),
        };
        let ids: Vec<u32> = crate::data::model_ids(&self.models)?
            .into_iter()
            .filter(|i| !self.exclude.contains(i))
            .collect();
        if ids.is_empty() {
            return Err(TrainError::io(
                &self.models,
                "scenes.clutter: no model left after `exclude`",
            ));
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x00c1_77e7);
        let mut out = Vec::new();
        for l in load_synth_models(&self.models, &ids)? {
            let mut m = l.model;
            if tolerance > 0.0 {
                m.mesh = m.simplified_mesh(tolerance).map_err(|e| {
                    TrainError::Config(format!("clutter object {}: simplifying: {e}", l.id))
                })?;
            }
            // Clutter carries no symmetry or texture of its own: only its silhouette and
            // surface matter.
            m.symmetries = dpod_geometry::Symmetries::none();
            m.mesh.texture = None;
            m.mesh.uvs = None;
            for _ in 0..self.colours {
                let hue = rng.random_range(0.0..6.0f32);
                let sat = rng.random_range(0.2..1.0f32);
                let val = rng.random_range(0.2..1.0f32);
                let mut c = m.clone();
                c.mesh.colors = Some(vec![hsv(hue, sat, val); c.mesh.positions.len()]);
                out.push(c);
            }
            for _ in 0..self.textured {
                let texture = textures[rng.random_range(0..textures.len())].clone();
                let tile = rng.random_range(self.tile[0]..=self.tile[1]) as f32;
                let offset = [rng.random::<f32>(), rng.random::<f32>()];
                let mut c = m.clone();
                c.mesh.colors = None;
                c.mesh.uvs = Some(box_projected_uvs(&mut c.mesh, tile, offset));
                c.mesh.texture = Some(texture);
                out.push(c);
            }
        }
        Ok(out)
    }
}

/// Texture coordinates of `mesh` projected along the axis of each vertex normal's largest
/// component (the two other coordinates, mm / `tile`, shifted by `offset`), the normals
/// computed first where the mesh has none.
fn box_projected_uvs(mesh: &mut dpod_mesh::Mesh, tile: f32, offset: [f32; 2]) -> Vec<[f32; 2]> {
    if mesh.normals.is_none() {
        mesh.compute_vertex_normals();
    }
    let normals = mesh.normals.as_ref().expect("normals computed");
    mesh.positions
        .iter()
        .zip(normals)
        .map(|(p, n)| {
            let a = n.map(f32::abs);
            let (i, j) = if a[0] >= a[1] && a[0] >= a[2] {
                (1, 2)
            } else if a[1] >= a[2] {
                (0, 2)
            } else {
                (0, 1)
            };
            [p[i] / tile + offset[0], p[j] / tile + offset[1]]
        })
        .collect()
}

/// RGB in [0, 1] of a hue in [0, 6) (sextants), saturation and value in [0, 1].
fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

/// `scenes.table`: the table layout of `dpod_synth::TableLayout`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableConfig {
    /// Camera elevation above the table, degrees.
    pub elevation: [f64; 2],
    /// Camera roll about the optical axis, at most this many degrees.
    pub roll: f64,
    /// Folder of table-top textures (JPEG or PNG, searched recursively; relative to the
    /// config file); absent: the table is not drawn, only the layout applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub textures: Option<PathBuf>,
    /// How many of the folder's images are used, drawn by the run's seed (each decoded once
    /// and shrunk to at most [`TABLE_TEXTURE_SIZE`] pixels a side).
    #[serde(default = "default_table_textures")]
    pub texture_count: usize,
    /// Range of the texture's repeat length on the table, mm.
    #[serde(default = "default_table_tile")]
    pub tile: [f64; 2],
}

/// The largest side of a table texture, pixels.
pub const TABLE_TEXTURE_SIZE: u32 = 256;

fn default_table_textures() -> usize {
    32
}

fn default_table_tile() -> [f64; 2] {
    [150.0, 600.0]
}

impl TableConfig {
    /// Checks the ranges the sampler needs (`key` names the config entry in the errors).
    pub(crate) fn validate(&self, key: &str) -> Result<(), String> {
        let layout = dpod_synth::TableLayout {
            elevation: (self.elevation[0], self.elevation[1]),
            roll: self.roll,
            textures: Vec::new(),
            tile: (self.tile[0], self.tile[1]),
        };
        layout.validate().map_err(|e| format!("{key}: {e}"))?;
        if self.textures.is_some() && self.texture_count == 0 {
            return Err(format!("{key}.texture_count must be positive"));
        }
        Ok(())
    }

    /// The sampler's layout, the textures drawn by `seed` and loaded.
    pub(crate) fn layout(&self, seed: u64) -> Result<dpod_synth::TableLayout, TrainError> {
        let textures = match &self.textures {
            Some(dir) => load_textures(dir, self.texture_count, seed ^ 0x7ab1_e7e4)?,
            None => Vec::new(),
        };
        Ok(dpod_synth::TableLayout {
            elevation: (self.elevation[0], self.elevation[1]),
            roll: self.roll,
            textures,
            tile: (self.tile[0], self.tile[1]),
        })
    }
}

/// `count` images of the folder `dir` (searched recursively), drawn by `seed`, each decoded
/// and shrunk to at most [`TABLE_TEXTURE_SIZE`] pixels a side.
fn load_textures(
    dir: &Path,
    count: usize,
    seed: u64,
) -> Result<Vec<dpod_mesh::Texture>, TrainError> {
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    let mut paths = dpod_synth::list_images(dir)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    paths.shuffle(&mut rng);
    paths.truncate(count);
    let mut textures = Vec::new();
    for p in paths {
        let img = image::open(&p).map_err(|e| TrainError::io(&p, e))?;
        let img = if img.width().max(img.height()) > TABLE_TEXTURE_SIZE {
            img.resize(
                TABLE_TEXTURE_SIZE,
                TABLE_TEXTURE_SIZE,
                image::imageops::FilterType::Triangle,
            )
        } else {
            img
        };
        textures.push(dpod_mesh::Texture::from_image(img));
    }
    Ok(textures)
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_default_photometric(p: &Photometric) -> bool {
    *p == Photometric::default()
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            camera: CameraConfig::default(),
            distance: [350.0, 1500.0],
            max_objects: 4,
            repeat_models: false,
            min_visible_fraction: 0.15,
            min_pixels: 12,
            supersample: 2,
            rotations: RotationConfig::Uniform,
            photometric: Photometric::default(),
            mesh_tolerance: 0.0,
            table: None,
            clutter: None,
        }
    }
}

fn default_gamma() -> f64 {
    0.1
}
fn default_every() -> u64 {
    100
}
fn default_val() -> usize {
    32
}
fn default_anchor_images() -> usize {
    256
}

/// A detector training run. Paths are relative to the config file's folder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectTrainConfig {
    /// BOP models folder.
    pub models: PathBuf,
    /// The objects to detect (class order).
    pub objects: Vec<u32>,
    pub network: DetectNetwork,
    #[serde(default)]
    pub backgrounds: Option<PathBuf>,
    pub batch_size: usize,
    pub steps: u64,
    pub seed: u64,
    pub lr: f64,
    #[serde(default)]
    pub lr_milestones: Vec<u64>,
    #[serde(default = "default_gamma")]
    pub lr_gamma: f64,
    #[serde(default)]
    pub weight_decay: f64,
    #[serde(default = "default_every")]
    pub validation_every: u64,
    #[serde(default = "default_val")]
    pub validation_samples: usize,
    #[serde(default = "default_every")]
    pub checkpoint_every: u64,
    /// Synthetic images whose boxes the anchors are fitted to.
    #[serde(default = "default_anchor_images")]
    pub anchor_images: usize,
    #[serde(default)]
    pub scenes: SceneConfig,
    /// A detector file to start from instead of the seed's initialisation (a further stage of
    /// training); its objects and network must be this config's, and its anchors are kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_weights: Option<PathBuf>,
    /// torchvision MobileNetV2 `features` weights (e.g. the ImageNet-pretrained ones) for the
    /// `mobilenet_v2` backbone of a run that starts from scratch (not with `init_weights`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pretrained_encoder: Option<PathBuf>,
    /// Prefixes of the layers that do not train (e.g. `"features.3."`); their batch norms keep
    /// updating their running statistics.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub frozen: Vec<String>,
    /// The mean of the weights along the run's tail (as a CENet run's `average`), written as
    /// `detector_average.safetensors` beside the last weights (absent: none; absent from the
    /// serialised config too, so older checkpoints still resume).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub average: Option<WeightAverage>,
    /// WiSE-FT, as a CENet run's [`crate::TrainConfig::interpolate_start`]: a in (0, 1]; the
    /// run also writes `detector_interpolated.safetensors`, every tensor (1 − a) ·
    /// `init_weights` + a · the run's weights (the mean of its tail where `average` is set,
    /// else its last), validated into
    /// `validation_interpolated.json`. Needs `init_weights` (read again at the end). Absent:
    /// none, and absent from the serialised config, so older checkpoints still resume.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interpolate_start: Option<f64>,
}

/// `p` relative to `dir` unless absolute.
fn resolve(dir: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        dir.join(p)
    }
}

impl DetectTrainConfig {
    /// Reads a config file, resolving relative paths against its folder.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        let mut c: Self = serde_json::from_str(&text).map_err(|e| TrainError::io(path, e))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        c.models = resolve(dir, &c.models);
        c.backgrounds = c.backgrounds.map(|b| resolve(dir, &b));
        c.init_weights = c.init_weights.map(|w| resolve(dir, &w));
        c.pretrained_encoder = c.pretrained_encoder.map(|w| resolve(dir, &w));
        if let Some(t) = &mut c.scenes.table {
            t.textures = t.textures.as_ref().map(|d| resolve(dir, d));
        }
        if let Some(k) = &mut c.scenes.clutter {
            k.models = resolve(dir, &k.models);
            k.textures = k.textures.as_ref().map(|d| resolve(dir, d));
        }
        c.validate()
            .map_err(|m| TrainError::io(path, format!("config: {m}")))?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.objects.is_empty() {
            return Err("no objects".into());
        }
        if self.batch_size == 0 {
            return Err("batch_size must be at least 1, not 0".into());
        }
        if self.steps == 0 {
            return Err("steps must be at least 1, not 0".into());
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(format!("lr must be positive and finite, not {}", self.lr));
        }
        crate::config::check_schedule(self.lr_gamma, &self.lr_milestones, self.weight_decay)?;
        if self.validation_every == 0 || self.checkpoint_every == 0 {
            return Err("validation_every and checkpoint_every must be positive".into());
        }
        if self.validation_samples == 0 {
            return Err("validation_samples must be at least 1, not 0".into());
        }
        if let Some(a) = &self.average {
            a.check(self.steps)?;
        }
        crate::config::check_interpolation(self.interpolate_start, self.init_weights.is_some())?;
        if self.anchor_images == 0 {
            return Err("anchor_images must be positive".into());
        }
        if let Some(t) = &self.scenes.table {
            if !self.scenes.rotations.is_uniform() {
                return Err(
                    "scenes.table places the objects upright on the table: give it or \
                     scenes.rotations, not both"
                        .into(),
                );
            }
            t.validate("scenes.table")?;
        }
        if let Some(k) = &self.scenes.clutter {
            if k.max_count == 0 || k.colours + k.textured == 0 {
                return Err(format!(
                    "scenes.clutter.max_count {} and colours + textured {} must be positive",
                    k.max_count,
                    k.colours + k.textured
                ));
            }
            if k.textured > 0 && (k.textures.is_none() || k.texture_count == 0) {
                return Err(format!(
                    "scenes.clutter.textured {} needs a textures folder and a positive \
                     texture_count",
                    k.textured
                ));
            }
            let [a, b] = k.tile;
            if !(a > 0.0 && a <= b && b.is_finite()) {
                return Err(format!(
                    "scenes.clutter.tile [{a}, {b}] must satisfy 0 < low <= high"
                ));
            }
        }
        let n = &self.network;
        if n.input_width == 0
            || n.input_height == 0
            || !n.input_width.is_multiple_of(32)
            || !n.input_height.is_multiple_of(32)
        {
            return Err(format!(
                "network.input_width × input_height must be positive multiples of 32, not {} × {}",
                n.input_width, n.input_height
            ));
        }
        if n.widths.iter().any(|&w| w == 0 || !w.is_multiple_of(4)) {
            return Err(format!(
                "network.widths must be positive multiples of 4, not {:?}",
                n.widths
            ));
        }
        if self.pretrained_encoder.is_some() && n.backbone.is_plain() {
            return Err(
                "pretrained_encoder needs network.backbone \"mobilenet_v2\" (the plain backbone \
                 trains from scratch)"
                    .into(),
            );
        }
        if let Some(p) = self.frozen.iter().find(|p| p.is_empty()) {
            return Err(format!(
                "frozen holds an empty prefix {p:?}, which would freeze all"
            ));
        }
        let s = &self.scenes;
        s.camera.validate("scenes.camera")?;
        s.photometric
            .validate()
            .map_err(|e| format!("scenes.photometric: {e}"))?;
        if !(s.mesh_tolerance.is_finite() && (0.0..1.0).contains(&s.mesh_tolerance)) {
            return Err(format!(
                "scenes.mesh_tolerance must be in [0, 1), not {}",
                s.mesh_tolerance
            ));
        }
        crate::config::check_distance("scenes.distance", s.distance)?;
        if s.max_objects == 0 || s.max_objects > dpod_render::MAX_INSTANCES_PER_VIEW {
            return Err(format!(
                "scenes.max_objects must be in 1..={}, not {}",
                dpod_render::MAX_INSTANCES_PER_VIEW,
                s.max_objects
            ));
        }
        if !(0.0..=1.0).contains(&s.min_visible_fraction) {
            return Err(format!(
                "scenes.min_visible_fraction must be in [0, 1], not {}",
                s.min_visible_fraction
            ));
        }
        if !(1..=4).contains(&s.supersample) {
            return Err(format!(
                "scenes.supersample must be in 1..=4, not {}",
                s.supersample
            ));
        }
        s.rotations
            .prior()
            .validate()
            .map_err(|e| format!("scenes.rotations: {e}"))?;
        Ok(())
    }

    pub fn lr_at(&self, step: u64) -> f64 {
        let k = self.lr_milestones.iter().filter(|&&m| step > m).count();
        self.lr * self.lr_gamma.powi(k as i32)
    }
}

/// What a detector run did.
#[derive(Clone, Debug)]
pub struct DetectSummary {
    pub step: u64,
    pub steps_run: u64,
    pub samples_per_s: f64,
    pub first_mean_loss: f64,
    pub last_mean_loss: f64,
    pub validation: Option<DetectionMetrics>,
    pub model: PathBuf,
    /// With `average` in the config, at the end of the run: the averaged weights
    /// (`detector_average.safetensors`), how many it holds, and their validation.
    pub average: Option<(PathBuf, u64, DetectionMetrics)>,
    /// With `interpolate_start`: `detector_interpolated.safetensors` and its validation.
    pub interpolated: Option<(PathBuf, DetectionMetrics)>,
}

#[derive(Clone, Debug, PartialEq)]
struct Row {
    step: u64,
    loss: f64,
    lr: f64,
    samples_per_s: f64,
    val: Option<DetectionMetrics>,
}

const HEADER: &str = "step,loss,lr,samples_per_s,val_recall,val_mean_iou,val_precision";

fn log_csv(rows: &[Row]) -> String {
    let mut s = String::from(HEADER);
    s.push('\n');
    for r in rows {
        let _ = write!(s, "{},{},{},{:.3}", r.step, r.loss, r.lr, r.samples_per_s);
        match r.val {
            Some(v) => {
                let _ = writeln!(s, ",{},{},{}", v.recall, v.mean_iou, v.precision);
            }
            None => s.push_str(",,,\n"),
        }
    }
    s
}

fn load_log(path: &Path) -> Result<Vec<Row>, TrainError> {
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 7 {
            return Err(TrainError::io(
                path,
                format!("line {}: {} fields", i + 1, f.len()),
            ));
        }
        let num = |s: &str| -> Result<f64, TrainError> {
            s.parse()
                .map_err(|_| TrainError::io(path, format!("line {}: {s:?}", i + 1)))
        };
        let val = if f[4].is_empty() {
            None
        } else {
            Some(DetectionMetrics {
                recall: num(f[4])?,
                mean_iou: num(f[5])?,
                precision: num(f[6])?,
                objects: 0,
            })
        };
        rows.push(Row {
            step: num(f[0])? as u64,
            loss: num(f[1])?,
            lr: num(f[2])?,
            samples_per_s: num(f[3])?,
            val,
        });
    }
    Ok(rows)
}

fn plot(rows: &[Row], path: &Path) -> Result<(), TrainError> {
    let w = (rows.len() / 100).max(1);
    let loss: Vec<(f64, f64)> = rows
        .chunks(w)
        .map(|c| {
            let s = c.iter().map(|r| r.loss).sum::<f64>() / c.len() as f64;
            (c[c.len() - 1].step as f64, s)
        })
        .collect();
    let val = |f: &dyn Fn(&DetectionMetrics) -> f64| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|r| r.val.as_ref().map(|v| (r.step as f64, f(v))))
            .collect()
    };
    let charts = [
        dpod_plot::line_chart(
            "training loss",
            "step",
            &[Series::new("detection loss", loss, [0, 0, 0])],
            true,
            640,
            400,
        ),
        dpod_plot::line_chart(
            "validation",
            "step",
            &[
                Series::new("recall@0.5", val(&|v| v.recall), [200, 40, 40]),
                Series::new("mean iou", val(&|v| v.mean_iou), [40, 40, 200]),
                Series::new("precision", val(&|v| v.precision), [40, 140, 40]),
            ],
            false,
            640,
            400,
        ),
    ];
    let img = dpod_plot::charts_grid(&charts, 2);
    dpod_plot::save_png_atomic(&img, path).map_err(|e| TrainError::io(path, e))
}

/// The detector of `init_weights`, checked against the run's objects and network.
fn initial_detector(path: &Path, cfg: &DetectTrainConfig) -> Result<DetectorWeights, TrainError> {
    let w = DetectorWeights::load(path).map_err(detect_err)?;
    let c = &w.config;
    let n = &cfg.network;
    if c.objects != cfg.objects
        || (c.input_width, c.input_height, c.backbone, c.widths)
            != (n.input_width, n.input_height, n.backbone, n.widths)
    {
        return Err(TrainError::Config(format!(
            "init_weights {} detects objects {:?} with input {} × {}, backbone {:?} and widths \
             {:?}; the config asks for objects {:?}, {} × {}, {:?}, {:?}",
            path.display(),
            c.objects,
            c.input_width,
            c.input_height,
            c.backbone,
            c.widths,
            cfg.objects,
            n.input_width,
            n.input_height,
            n.backbone,
            n.widths
        )));
    }
    Ok(w)
}

/// Network inputs (planar, normalised) and targets of a batch of scenes.
fn batch_inputs(cfg: &DetectorConfig, samples: &[SceneSample]) -> (Vec<f32>, [Vec<f32>; 2]) {
    let mut input = Vec::new();
    let mut tg = Vec::new();
    for s in samples {
        let (x, _) = letterbox_input(cfg, &s.rgb, cfg.input_width as u32, cfg.input_height as u32);
        input.extend_from_slice(&x);
        tg.push(ImageTargets {
            boxes: s
                .boxes
                .iter()
                .map(|&(class, bbox)| GtBox { class, bbox })
                .collect(),
            ignore: s.ignore.clone(),
        });
    }
    (input, build_targets(cfg, &tg))
}

/// Runs the detector on scenes (already at the input size) and scores them, keeping up to
/// `max_per_class` boxes per class and image.
pub fn validate_detector(
    det: &mut Detector,
    samples: &[SceneSample],
    max_per_class: usize,
) -> Result<DetectionMetrics, TrainError> {
    let cfg = det.config().clone();
    let opts = DetectOptions {
        max_per_class,
        ..Default::default()
    };
    let mut all = Vec::new();
    for chunk in samples.chunks(VAL_BATCH) {
        let imgs: Vec<image::RgbImage> = chunk
            .iter()
            .map(|s| {
                image::RgbImage::from_raw(
                    cfg.input_width as u32,
                    cfg.input_height as u32,
                    s.rgb.clone(),
                )
                .expect("scene images have the input size")
            })
            .collect();
        let refs: Vec<&image::RgbImage> = imgs.iter().collect();
        all.extend(det.detect(&refs, &opts).map_err(detect_err)?);
    }
    let truth: Vec<Vec<(usize, [f32; 4])>> = samples.iter().map(|s| s.boxes.clone()).collect();
    Ok(detection_metrics(&all, &truth))
}

fn detect_err(e: dpod_detect::DetectError) -> TrainError {
    TrainError::Config(format!("detector: {e}"))
}

/// What a detector run's `checkpoint.safetensors` holds.
#[derive(Clone, Debug)]
pub struct DetectorCheckpoint {
    pub weights: DetectorWeights,
    /// The steps done.
    pub step: u64,
    /// The run's config, as JSON.
    pub train_config: String,
    /// Adam's moments per parameter: (name, m, v).
    pub adam: Vec<(String, Vec<f32>, Vec<f32>)>,
    /// The running mean of the weights so far, where the config averages them and its first
    /// step has passed.
    pub average: Option<WeightMean<DetectorWeights>>,
}

impl DetectorCheckpoint {
    /// Reads a checkpoint written by [`train_detector`], with a clear error naming the file
    /// for anything missing or malformed.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let (weights, (mut extra, meta)) =
            DetectorWeights::load_with(path, &[M_PREFIX, V_PREFIX, AVERAGE_PREFIX])
                .map_err(detect_err)?;
        let train_config = meta.get(TRAIN_CONFIG_KEY).cloned().ok_or_else(|| {
            TrainError::io(path, format!("no {TRAIN_CONFIG_KEY:?} in the metadata"))
        })?;
        let step: u64 = meta
            .get(STEP_KEY)
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| TrainError::io(path, "no step in the metadata"))?;
        let average = match meta.get(AVERAGE_COUNT_KEY) {
            None => None,
            Some(c) => {
                let count: u64 = c.parse().ok().filter(|&c| c > 0).ok_or_else(|| {
                    TrainError::io(path, format!("{AVERAGE_COUNT_KEY} {c:?} is not a count"))
                })?;
                let mut mean = weights.clone();
                for (name, (shape, data)) in mean.tensors.iter_mut() {
                    let (s, d) = extra
                        .remove(&format!("{AVERAGE_PREFIX}{name}"))
                        .ok_or_else(|| {
                            TrainError::io(path, format!("no averaged tensor {name:?}"))
                        })?;
                    if &s != shape {
                        return Err(TrainError::io(
                            path,
                            format!("averaged tensor {name:?} has shape {s:?}, not {shape:?}"),
                        ));
                    }
                    *data = d;
                }
                Some(WeightMean { count, mean })
            }
        };
        if let Some(k) = extra.keys().find(|k| k.starts_with(AVERAGE_PREFIX)) {
            return Err(TrainError::io(
                path,
                format!("tensor {k:?} is not an averaged tensor of this network"),
            ));
        }
        let mut adam = Vec::new();
        for (k, (_, m)) in &extra {
            if let Some(n) = k.strip_prefix(M_PREFIX) {
                let v = extra
                    .get(&format!("{V_PREFIX}{n}"))
                    .ok_or_else(|| TrainError::io(path, format!("no second moment of {n}")))?;
                adam.push((n.to_string(), m.clone(), v.1.clone()));
            }
        }
        Ok(Self {
            weights,
            step,
            train_config,
            adam,
            average,
        })
    }
}

/// Writes `w` (the network's weights after `step`) with the network's Adam moments and the
/// running mean of the weights.
fn save_checkpoint(
    net: &TrainableDetector,
    w: &DetectorWeights,
    step: u64,
    cfg_json: &str,
    average: Option<&WeightMean<DetectorWeights>>,
    path: &Path,
) -> Result<(), TrainError> {
    let mut extra = BTreeMap::new();
    for (n, m, v) in net.optimizer_state().map_err(detect_err)? {
        extra.insert(format!("{M_PREFIX}{n}"), (vec![m.len()], m));
        extra.insert(format!("{V_PREFIX}{n}"), (vec![v.len()], v));
    }
    let mut meta = HashMap::from([
        (STEP_KEY.to_string(), step.to_string()),
        (TRAIN_CONFIG_KEY.to_string(), cfg_json.to_string()),
    ]);
    if let Some(a) = average {
        for (n, t) in &a.mean.tensors {
            extra.insert(format!("{AVERAGE_PREFIX}{n}"), t.clone());
        }
        meta.insert(AVERAGE_COUNT_KEY.to_string(), a.count.to_string());
    }
    w.save_with(path, &extra, &meta).map_err(detect_err)
}

/// The run's training-scene sampler: its objects and clutter loaded (and simplified), its
/// backgrounds, camera and table (the images of `dpod train` for a detector config; sample
/// `i` of a seed is the same image in every run).
pub fn scene_sampler(
    ctx: Arc<GpuContext>,
    cfg: &DetectTrainConfig,
) -> Result<SceneSampler, TrainError> {
    cfg.validate().map_err(TrainError::Config)?;
    let loaded = load_synth_models(&cfg.models, &cfg.objects)?;
    let backgrounds = match &cfg.backgrounds {
        Some(d) => Backgrounds::from_dir(d)?,
        None => Backgrounds::procedural(),
    };
    let cam = &cfg.scenes.camera;
    let sc = SceneSamplerConfig {
        width: cfg.network.input_width as u32,
        height: cfg.network.input_height as u32,
        intrinsics: Intrinsics {
            fx: cam.fx,
            fy: cam.fy,
            cx: cam.cx,
            cy: cam.cy,
        },
        image_size: (cam.width, cam.height),
        distance: (cfg.scenes.distance[0], cfg.scenes.distance[1]),
        max_objects: cfg.scenes.max_objects,
        repeat_models: cfg.scenes.repeat_models,
        min_visible_fraction: cfg.scenes.min_visible_fraction,
        min_pixels: cfg.scenes.min_pixels,
        supersample: cfg.scenes.supersample,
        photometric: cfg.scenes.photometric,
        rotations: cfg.scenes.rotations.prior(),
        table: cfg
            .scenes
            .table
            .as_ref()
            .map(|t| t.layout(cfg.seed))
            .transpose()?,
        max_clutter: cfg.scenes.clutter.as_ref().map_or(0, |k| k.max_count),
    };
    let tol = cfg.scenes.mesh_tolerance;
    let models = loaded
        .into_iter()
        .map(|l| {
            let mut m = l.model;
            if tol > 0.0 {
                m.mesh = m.simplified_mesh(tol).map_err(|e| {
                    TrainError::Config(format!("object {}: simplifying: {e}", l.id))
                })?;
            }
            Ok(m)
        })
        .collect::<Result<_, TrainError>>()?;
    let clutter = match &cfg.scenes.clutter {
        Some(k) => k.load(tol, cfg.seed)?,
        None => Vec::new(),
    };
    Ok(SceneSampler::with_clutter(
        ctx,
        models,
        clutter,
        backgrounds,
        sc,
    )?)
}

/// A detector for a run from scratch: anchors fitted to the boxes of a fixed sample of
/// scenes, weights from the seed (and the pretrained backbone where the config names one).
fn fresh_detector(
    cfg: &DetectTrainConfig,
    sampler: &mut SceneSampler,
) -> Result<DetectorWeights, TrainError> {
    // Anchors from the boxes of a fixed sample of scenes.
    let mut wh = Vec::new();
    let mut i = 0;
    while i < cfg.anchor_images {
        let n = (cfg.anchor_images - i).min(16);
        for s in sampler.sample(cfg.seed ^ ANCHOR_SEED, i as u64, n)? {
            wh.extend(s.boxes.iter().map(|(_, b)| [b[2] - b[0], b[3] - b[1]]));
        }
        i += n;
    }
    let anchors = fit_anchors(&wh, 2 * ANCHORS_PER_SCALE, cfg.seed).map_err(detect_err)?;
    let dc = DetectorConfig {
        input_width: cfg.network.input_width,
        input_height: cfg.network.input_height,
        backbone: cfg.network.backbone,
        widths: cfg.network.widths,
        objects: cfg.objects.clone(),
        anchors,
    };
    let mut w = DetectorWeights::init(&dc, cfg.seed).map_err(detect_err)?;
    if let Some(p) = &cfg.pretrained_encoder {
        w.load_backbone(p).map_err(detect_err)?;
    }
    Ok(w)
}

/// Runs (or resumes) the detector training described by `cfg`.
pub fn train_detector(
    ctx: Arc<GpuContext>,
    cfg: &DetectTrainConfig,
    opts: &TrainOptions,
) -> Result<DetectSummary, TrainError> {
    cfg.validate().map_err(TrainError::Config)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| TrainError::io(&opts.out, e))?;
    let cfg_json = serde_json::to_string_pretty(cfg).expect("config serialises");
    let ckpt_path = opts.out.join("checkpoint.safetensors");
    let log_path = opts.out.join("log.csv");
    let mut sampler = scene_sampler(ctx.clone(), cfg)?;
    let val_set = sampler.sample(cfg.seed ^ VALIDATION_SEED, 0, cfg.validation_samples)?;

    let (weights, start, adam, mut rows, mut average) = if opts.resume {
        let ck = DetectorCheckpoint::load(&ckpt_path)?;
        if !crate::checkpoint::same_config_but_steps(&ck.train_config, &cfg_json) {
            return Err(TrainError::Config(format!(
                "{} was written by a different config; resume needs the same one (only steps \
                 may change)",
                ckpt_path.display()
            )));
        }
        let step = ck.step;
        crate::trainer::check_resume_steps(cfg.steps, step, &ckpt_path)?;
        let mut rows = if log_path.exists() {
            load_log(&log_path)?
        } else {
            Vec::new()
        };
        rows.retain(|r| r.step <= step);
        (ck.weights, step, Some(ck.adam), rows, ck.average)
    } else {
        crate::average::remove_stale(
            &opts.out,
            &[
                "detector_average.safetensors",
                "validation_average.json",
                "detector_interpolated.safetensors",
                "validation_interpolated.json",
            ],
        )?;
        if let Some(p) = &cfg.init_weights {
            (initial_detector(p, cfg)?, 0, None, Vec::new(), None)
        } else {
            let w = fresh_detector(cfg, &mut sampler)?;
            (w, 0, None, Vec::new(), None)
        }
    };
    let dc = weights.config.clone();
    let mut net = TrainableDetector::new(ctx.clone(), &weights).map_err(detect_err)?;
    if !cfg.frozen.is_empty() && net.freeze(&cfg.frozen).map_err(detect_err)? == 0 {
        return Err(TrainError::Config(format!(
            "frozen {:?} matches no layer of the detector",
            cfg.frozen
        )));
    }
    if let Some(a) = &adam {
        net.set_optimizer_state(a).map_err(detect_err)?;
    }
    std::fs::write(opts.out.join("config.json"), &cfg_json)
        .map_err(|e| TrainError::io(&opts.out.join("config.json"), e))?;
    let adam_cfg = AdamConfig {
        weight_decay: cfg.weight_decay as f32,
        ..Default::default()
    };
    let end = opts.stop_after.map_or(cfg.steps, |s| s.min(cfg.steps));
    let bar = crate::trainer::progress_bar(opts.progress, start, cfg.steps);
    let bs = cfg.batch_size;
    let started = Instant::now();
    let mut last_val = rows.iter().rev().find_map(|r| r.val);
    // Boxes kept per class in validation: one, unless a scene repeats a model.
    let per_class = if cfg.scenes.repeat_models {
        cfg.scenes.max_objects
    } else {
        1
    };
    let mut step = start;
    // The weights after the last step, where the loop read them back.
    let mut final_weights = None;
    while step < end {
        step += 1;
        let t0 = Instant::now();
        let samples = sampler.sample(cfg.seed, (step - 1) * bs as u64, bs)?;
        let (input, targets) = batch_inputs(&dc, &samples);
        let lr = cfg.lr_at(step);
        let loss = net
            .train_step(&input, bs, &targets, &adam_cfg, lr as f32, step)
            .map_err(detect_err)?;
        if !loss.is_finite() {
            return Err(TrainError::Config(format!(
                "the loss is {loss} at step {step}; lower lr ({lr})"
            )));
        }
        let mut row = Row {
            step,
            loss,
            lr,
            samples_per_s: bs as f64 / t0.elapsed().as_secs_f64(),
            val: None,
        };
        let last = step == cfg.steps;
        let validating = step % cfg.validation_every == 0 || last;
        let checkpointing = step % cfg.checkpoint_every == 0 || last;
        let averaging = cfg.average.is_some_and(|a| a.takes(step));
        // One readback of the weights for whatever this step needs them for.
        let weights = if validating || checkpointing || averaging {
            Some(net.export().map_err(detect_err)?)
        } else {
            None
        };
        if let (true, Some(w)) = (averaging, &weights) {
            match &mut average {
                Some(a) => a.add(w)?,
                None => average = Some(WeightMean::new(w.clone())),
            }
        }
        if let (true, Some(w)) = (validating, &weights) {
            let mut det = Detector::new(ctx.clone(), w).map_err(detect_err)?;
            let m = validate_detector(&mut det, &val_set, per_class)?;
            row.val = Some(m);
            last_val = Some(m);
            crate::average::write_validation(&opts.out.join("validation.json"), step, None, &m)?;
        }
        rows.push(row);
        if let Some(b) = &bar {
            b.set_position(step);
            let v = last_val.map_or(String::new(), |v| {
                format!(" | val recall {:.3} iou {:.3}", v.recall, v.mean_iou)
            });
            b.set_message(format!("loss {loss:.4}{v}"));
        }
        if let (true, Some(w)) = (checkpointing, &weights) {
            save_checkpoint(&net, w, step, &cfg_json, average.as_ref(), &ckpt_path)?;
            dpod_mesh::write_atomic(&log_path, log_csv(&rows).as_bytes())
                .map_err(|e| TrainError::io(&log_path, e))?;
            plot(&rows, &opts.out.join("curves.png"))?;
        }
        if last {
            final_weights = weights;
        }
    }
    if let Some(b) = &bar {
        b.finish();
    }
    let model = opts.out.join("detector.safetensors");
    let mut averaged = None;
    let mut interpolated = None;
    if step == cfg.steps {
        let w = match final_weights {
            Some(w) => w,
            None => net.export().map_err(detect_err)?,
        };
        w.save(&model).map_err(detect_err)?;
        if let Some(a) = &average {
            let p = opts.out.join("detector_average.safetensors");
            a.mean.save(&p).map_err(detect_err)?;
            let mut det = Detector::new(ctx.clone(), &a.mean).map_err(detect_err)?;
            let m = validate_detector(&mut det, &val_set, per_class)?;
            let v = opts.out.join("validation_average.json");
            crate::average::write_validation(&v, step, Some(a.count), &m)?;
            averaged = Some((p, a.count, m));
        }
        if let (Some(alpha), Some(init)) = (cfg.interpolate_start, &cfg.init_weights) {
            let end = average.as_ref().map_or(&w, |a| &a.mean);
            let mixed = crate::average::interpolate(&initial_detector(init, cfg)?, end, alpha)?;
            let p = opts.out.join("detector_interpolated.safetensors");
            mixed.save(&p).map_err(detect_err)?;
            let mut det = Detector::new(ctx.clone(), &mixed).map_err(detect_err)?;
            let m = validate_detector(&mut det, &val_set, per_class)?;
            let v = opts.out.join("validation_interpolated.json");
            crate::average::write_validation(&v, step, None, &m)?;
            interpolated = Some((p, m));
        }
    }
    let steps_run = step - start;
    let k = (rows.len() / 5).clamp(1, 20);
    let mean = |r: &[Row]| r.iter().map(|r| r.loss).sum::<f64>() / r.len().max(1) as f64;
    Ok(DetectSummary {
        step,
        steps_run,
        samples_per_s: (steps_run as usize * bs) as f64 / started.elapsed().as_secs_f64(),
        first_mean_loss: mean(&rows[..k.min(rows.len())]),
        last_mean_loss: mean(&rows[rows.len().saturating_sub(k)..]),
        validation: last_val,
        model,
        average: averaged,
        interpolated,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> DetectTrainConfig {
        DetectTrainConfig {
            models: "models".into(),
            objects: vec![1, 5],
            network: DetectNetwork {
                input_width: 320,
                input_height: 256,
                backbone: Backbone::Plain,
                widths: [16, 32, 64, 128, 256],
            },
            backgrounds: None,
            batch_size: 8,
            steps: 10,
            seed: 1,
            lr: 1e-3,
            lr_milestones: vec![],
            lr_gamma: 0.1,
            weight_decay: 0.0,
            validation_every: 5,
            validation_samples: 8,
            checkpoint_every: 5,
            anchor_images: 16,
            scenes: SceneConfig::default(),
            init_weights: None,
            pretrained_encoder: None,
            frozen: vec![],
            average: None,
            interpolate_start: None,
        }
    }

    #[test]
    fn clutter_parses_loads_recoloured_models_and_bad_values_are_refused() {
        let mut c = config();
        let json = serde_json::to_string(&c).unwrap();
        assert!(!json.contains("clutter"));
        let given = json.replace(
            r#""max_objects""#,
            r#""clutter":{"models":"m","max_count":2},"max_objects""#,
        );
        let back: DetectTrainConfig = serde_json::from_str(&given).unwrap();
        let k = back.scenes.clutter.clone().expect("clutter");
        assert_eq!((k.max_count, k.colours, k.exclude.len()), (2, 3, 0));
        // The textured fields are absent at their defaults: an earlier run's config, as its
        // checkpoint holds it, compares equal on `--resume`.
        let again = serde_json::to_string(&back).unwrap();
        for field in ["textured", "textures", "texture_count", "tile"] {
            assert!(!again.contains(field), "{field} in {again}");
        }
        assert_eq!(back.validate(), Ok(()));
        c.scenes.clutter = Some(ClutterConfig {
            max_count: 0,
            ..k.clone()
        });
        assert!(c.validate().unwrap_err().contains("scenes.clutter"));
        // The demo's models folder (one object): 2 colours of it, solid, different, in [0, 1].
        let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/demo/models");
        let loaded = ClutterConfig {
            models: demo.clone(),
            colours: 2,
            ..k.clone()
        }
        .load(0.0, 7)
        .unwrap();
        assert_eq!(loaded.len(), 2);
        let colour = |m: &dpod_synth::SynthModel| {
            let c = m.mesh.colors.as_ref().expect("coloured");
            assert!(c
                .iter()
                .all(|v| v == &c[0] && v.iter().all(|x| (0.0..=1.0).contains(x))));
            c[0]
        };
        assert_ne!(colour(&loaded[0]), colour(&loaded[1]));
        let err = ClutterConfig {
            models: demo,
            exclude: vec![1],
            ..k
        }
        .load(0.0, 7)
        .expect_err("every model excluded")
        .to_string();
        assert!(err.contains("exclude"), "{err}");
    }

    /// `average` and `interpolate_start` (added later) are absent from an earlier run's config
    /// and from the serialised default, parse where given, and a grid that averages nothing is
    /// refused.
    #[test]
    fn weight_averaging_parses_is_not_written_by_default_and_is_checked() {
        let mut c = config();
        let json = serde_json::to_string(&c).unwrap();
        assert!(!json.contains("average"), "{json}");
        assert!(!json.contains("interpolate_start"), "{json}");
        let mixed = json.replace(r#""steps":10,"#, r#""steps":10,"interpolate_start":0.5,"#);
        let back: DetectTrainConfig = serde_json::from_str(&mixed).unwrap();
        assert_eq!(back.interpolate_start, Some(0.5));
        let given = json.replace(
            r#""steps":10,"#,
            r#""steps":10,"average":{"from":6,"every":2},"#,
        );
        let back: DetectTrainConfig = serde_json::from_str(&given).unwrap();
        assert_eq!(back.average, Some(WeightAverage { from: 6, every: 2 }));
        assert_eq!(back.validate(), Ok(()));
        c.average = Some(WeightAverage { from: 11, every: 1 });
        let e = c.validate().unwrap_err();
        assert!(
            e.contains("average.from 11") && e.contains("nothing"),
            "{e}"
        );
        c.average = Some(WeightAverage { from: 2, every: 0 });
        assert!(c.validate().unwrap_err().contains("average.every"));
    }

    /// `scenes.clutter.textured`: that many more copies of each model, textured (no colours,
    /// one of the folder's images, texture coordinates the box projection of the positions),
    /// the solid copies drawn as without it; missing folders and bad tiles are refused.
    #[test]
    fn textured_clutter_projects_a_drawn_texture_and_keeps_the_solid_copies() {
        let dir = std::env::temp_dir().join(format!("dpod-clutter-tex-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for i in 0..3u8 {
            image::RgbImage::from_pixel(40, 30, image::Rgb([i * 80, 200, 10]))
                .save(dir.join(format!("t{i}.png")))
                .unwrap();
        }
        let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/demo/models");
        let solid = ClutterConfig {
            models: demo,
            exclude: vec![],
            max_count: 2,
            colours: 2,
            textured: 0,
            textures: None,
            texture_count: 32,
            tile: default_clutter_tile(),
        };
        let textured = ClutterConfig {
            textured: 3,
            textures: Some(dir.clone()),
            tile: [50.0, 50.0],
            ..solid.clone()
        };
        let a = solid.load(0.0, 7).unwrap();
        let b = textured.load(0.0, 7).unwrap();
        assert_eq!((a.len(), b.len()), (2, 5));
        let meshes =
            |v: &[dpod_synth::SynthModel]| v.iter().map(|m| m.mesh.clone()).collect::<Vec<_>>();
        assert_eq!(
            meshes(&a),
            meshes(&b[..2]),
            "the solid copies are drawn as without textures"
        );
        for m in &b[2..] {
            let mesh = &m.mesh;
            let tex = mesh.texture.as_ref().expect("a texture");
            assert_eq!((tex.width, tex.height), (40, 30));
            assert!(mesh.colors.is_none());
            let uvs = mesh.uvs.as_ref().expect("uvs");
            let normals = mesh.normals.as_ref().expect("normals");
            assert_eq!(uvs.len(), mesh.positions.len());
            // Each uv is two of the position's coordinates / 50 mm plus one offset per copy,
            // the two that are not the normal's largest component.
            let kept = |n: &[f32; 3]| {
                // The first of equal largest components (`max_by` keeps the last it meets).
                let dropped = (0..3)
                    .rev()
                    .max_by(|&i, &j| n[i].abs().total_cmp(&n[j].abs()))
                    .unwrap();
                let mut axes = (0..3).filter(move |&a| a != dropped);
                (axes.next().unwrap(), axes.next().unwrap())
            };
            let (i, j) = kept(&normals[0]);
            let p0 = mesh.positions[0];
            let off = [uvs[0][0] - p0[i] / 50.0, uvs[0][1] - p0[j] / 50.0];
            assert!(
                (0.0..1.0).contains(&off[0]) && (0.0..1.0).contains(&off[1]),
                "{off:?}"
            );
            for ((p, n), uv) in mesh.positions.iter().zip(normals).zip(uvs) {
                let (i, j) = kept(n);
                assert!((uv[0] - (p[i] / 50.0 + off[0])).abs() < 1e-4);
                assert!((uv[1] - (p[j] / 50.0 + off[1])).abs() < 1e-4);
            }
        }
        assert_eq!(
            meshes(&b),
            meshes(&textured.load(0.0, 7).unwrap()),
            "the same seed, the same copies"
        );
        let mut c = config();
        c.scenes.clutter = Some(ClutterConfig {
            textures: None,
            ..textured.clone()
        });
        assert!(c.validate().unwrap_err().contains("textured"));
        c.scenes.clutter = Some(ClutterConfig {
            tile: [0.0, 10.0],
            ..textured.clone()
        });
        assert!(c.validate().unwrap_err().contains("tile"));
        c.scenes.clutter = Some(ClutterConfig {
            colours: 0,
            ..textured
        });
        assert_eq!(
            c.validate(),
            Ok(()),
            "textured copies alone are clutter enough"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn new_fields_are_optional_and_absent_at_their_defaults() {
        // A config of an earlier build (no rotations, no init_weights) serialises as before,
        // so its checkpoints still resume.
        let json = serde_json::to_string(&config()).unwrap();
        for field in [
            "rotations",
            "init_weights",
            "backbone",
            "pretrained_encoder",
            "frozen",
            "photometric",
            "mesh_tolerance",
            "table",
        ] {
            assert!(!json.contains(field), "{field} in {json}");
        }
        let back: DetectTrainConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, config());
        let mut c = config();
        c.scenes.rotations = RotationConfig::ViewSphere {
            elevation: [10.0, 80.0],
            roll: 30.0,
        };
        c.init_weights = Some("stage1/detector.safetensors".into());
        let json = serde_json::to_string(&c).unwrap();
        assert!(
            json.contains(r#""rotations":{"view_sphere":{"elevation":[10.0,80.0],"roll":30.0}}"#)
                && json.contains(r#""init_weights":"stage1/detector.safetensors""#),
            "{json}"
        );
        assert_eq!(serde_json::from_str::<DetectTrainConfig>(&json).unwrap(), c);
        assert_eq!(c.validate(), Ok(()));
        // The pretrained backbone's fields round-trip and need the MobileNetV2 backbone.
        c.pretrained_encoder = Some("mobilenetv2_features.safetensors".into());
        c.frozen = vec!["features.0.".into()];
        c.scenes.photometric.white_balance = 0.1;
        let e = c.validate().unwrap_err();
        assert!(
            e.contains("pretrained_encoder") && e.contains("mobilenet_v2"),
            "{e}"
        );
        c.network.backbone = Backbone::MobilenetV2;
        let json = serde_json::to_string(&c).unwrap();
        assert!(
            json.contains(r#""backbone":"mobilenet_v2""#)
                && json.contains(r#""frozen":["features.0."]"#)
                && json.contains(r#""white_balance":0.1"#),
            "{json}"
        );
        assert_eq!(serde_json::from_str::<DetectTrainConfig>(&json).unwrap(), c);
        assert_eq!(c.validate(), Ok(()));
        c.frozen = vec![String::new()];
        assert!(c.validate().unwrap_err().contains("empty prefix"));
        c.frozen.clear();
        c.scenes.photometric.white_balance = -1.0;
        assert!(c.validate().unwrap_err().contains("scenes.photometric"));
        c.scenes.photometric.white_balance = 0.0;
        c.scenes.mesh_tolerance = 1.5;
        assert!(c.validate().unwrap_err().contains("scenes.mesh_tolerance"));
        c.scenes.mesh_tolerance = 0.0;
        // The table layout: its optional fields take their defaults, and it excludes
        // `rotations` (it sets every object's rotation itself).
        let json = serde_json::to_string(&c).unwrap().replace(
            r#""max_objects""#,
            r#""table":{"elevation":[10,80],"roll":30},"max_objects""#,
        );
        let mut t: DetectTrainConfig = serde_json::from_str(&json).unwrap();
        let table = t.scenes.table.clone().unwrap();
        assert_eq!(
            (table.textures, table.texture_count, table.tile),
            (None, 32, [150.0, 600.0])
        );
        assert!(t.validate().unwrap_err().contains("scenes.rotations"));
        t.scenes.rotations = RotationConfig::Uniform;
        assert_eq!(t.validate(), Ok(()));
        assert_eq!(
            serde_json::from_str::<DetectTrainConfig>(&serde_json::to_string(&t).unwrap()).unwrap(),
            t
        );
        t.scenes.table.as_mut().unwrap().textures = Some("textures".into());
        t.scenes.table.as_mut().unwrap().texture_count = 0;
        assert!(t.validate().unwrap_err().contains("texture_count"));
    }

    /// `scenes.table.textures`: `texture_count` images of the folder (searched recursively),
    /// the same ones for the same seed, shrunk to `TABLE_TEXTURE_SIZE`; an undecodable file is
    /// named in the error.
    #[test]
    fn table_textures_are_drawn_by_the_seed_shrunk_and_bad_files_named() {
        let dir = std::env::temp_dir().join(format!("dpod-table-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        for (i, (w, h)) in [(300u32, 200u32), (64, 64), (512, 512)].iter().enumerate() {
            image::RgbImage::from_pixel(*w, *h, image::Rgb([i as u8 * 80, 20, 30]))
                .save(dir.join("sub").join(format!("t{i}.png")))
                .unwrap();
        }
        let cfg = TableConfig {
            elevation: [10.0, 80.0],
            roll: 30.0,
            textures: Some(dir.clone()),
            texture_count: 2,
            tile: [150.0, 600.0],
        };
        let a = cfg.layout(1).unwrap();
        assert_eq!(a.textures.len(), 2);
        assert!(a
            .textures
            .iter()
            .all(|t| t.width.max(t.height) <= TABLE_TEXTURE_SIZE && t.width > 0));
        assert_eq!(
            a,
            cfg.layout(1).unwrap(),
            "the same seed draws the same textures"
        );
        let all = TableConfig {
            texture_count: 10,
            ..cfg.clone()
        };
        assert_eq!(all.layout(5).unwrap().textures.len(), 3);
        std::fs::write(dir.join("sub").join("t9.png"), b"not a png").unwrap();
        let e = all.layout(5).unwrap_err().to_string();
        assert!(e.contains("t9.png"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The shipped LM-O detector's configs (stage 1 and stage 2) parse and validate
    /// (`cargo xtask train-lmo`).
    #[test]
    fn the_shipped_lmo_detector_config_loads() {
        let p = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../assets/lmo/detector/train.json"
        ));
        let c = DetectTrainConfig::load(p).unwrap();
        assert_eq!(c.network.backbone, Backbone::MobilenetV2);
        assert!(c
            .pretrained_encoder
            .as_ref()
            .is_some_and(|e| e.ends_with("mobilenetv2_features.safetensors")));
        // Stage 2 continues from stage 1's weights on table-plane scenes.
        let p = p.with_file_name("stage2.json");
        let c2 = DetectTrainConfig::load(&p).unwrap();
        assert!(c2
            .init_weights
            .as_ref()
            .is_some_and(|w| w.ends_with("train-lmo-detector/detector.safetensors")));
        let table = c2.scenes.table.as_ref().expect("stage 2 has a table");
        assert!(table
            .textures
            .as_ref()
            .is_some_and(|t| t.ends_with("backgrounds/textures")));
        assert_eq!(c2.objects, c.objects);
        assert_eq!(c2.network, c.network);
    }

    #[test]
    fn bad_view_sphere_bounds_are_refused() {
        let mut c = config();
        c.scenes.rotations = RotationConfig::ViewSphere {
            elevation: [60.0, 10.0],
            roll: 30.0,
        };
        let e = c.validate().unwrap_err();
        assert!(e.contains("scenes.rotations"), "{e}");
    }
}
