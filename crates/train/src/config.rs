//! The training config file (JSON): what to train, on which synthetic data, for how long.
use std::path::{Path, PathBuf};

use dpod_cenet::CenetConfig;
use serde::{Deserialize, Serialize};

use crate::TrainError;

/// The camera the synthetic poses are drawn for (the crops use its intrinsics scaled to the
/// crop, exactly as inference does).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl Default for CameraConfig {
    /// LM-O's camera.
    fn default() -> Self {
        Self {
            fx: 572.4114,
            fy: 573.57043,
            cx: 325.2611,
            cy: 242.04899,
            width: 640,
            height: 480,
        }
    }
}

/// Synthetic data ranges (paper, "Data Preparation").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    pub camera: CameraConfig,
    /// Object distance range, mm (default 350–1500).
    pub distance: [f64; 2],
    /// Box-side jitter as a fraction of the box (detector noise).
    pub box_jitter: f64,
    pub occluder_probability: f64,
    pub max_occlusion: f64,
    /// The target's rotations: `"uniform"` (default) or
    /// `{"view_sphere": {"elevation": [low, high], "roll": max}}` in degrees.
    #[serde(skip_serializing_if = "RotationConfig::is_uniform")]
    pub rotations: RotationConfig,
    /// The crops are rendered from copies of the meshes simplified until they deviate by this
    /// fraction of the model's bounding-box diagonal (geometry and vertex colours, see
    /// `CropSamplerConfig::mesh_tolerance`); 0 renders the meshes as loaded. Default 0.005.
    #[serde(skip_serializing_if = "is_default_mesh_tolerance")]
    pub mesh_tolerance: f64,
    /// The box the crops are squared around: `"whole"` (default: the whole projected box) or
    /// `"visible"` (the visible pixels' box after occlusion, as `bbox_visib` frames test crops).
    #[serde(skip_serializing_if = "FramingConfig::is_whole")]
    pub framing: FramingConfig,
    /// The photometric augmentation's ranges (`dpod_synth::Photometric`: brightness, contrast,
    /// saturation, hue, noise, blur, white_balance); each field optional, defaults as before
    /// the field existed.
    #[serde(skip_serializing_if = "is_default_photometric")]
    pub photometric: dpod_synth::Photometric,
    /// Crops of targets smaller in the camera image than the crop are brought to the camera's
    /// resolution (area-averaged onto its pixel grid, then bilinearly upsampled, as a crop cut
    /// from a camera image is). Default false.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub camera_resolution: bool,
    /// Crops of the target standing on a textured table among the other models
    /// ([`CropTableConfig`], `dpod_synth::CropTable`); absent (the default): none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub table: Option<CropTableConfig>,
}

/// `sampler.table`: crops on a table; the table itself is given as the detector's
/// `scenes.table` is (`layout`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CropTableConfig {
    /// Elevation, roll, textures, texture_count and tile, with the detector's defaults.
    pub layout: crate::detect::TableConfig,
    /// Fraction of the crops drawn on the table (default 1).
    #[serde(default = "default_table_probability")]
    pub probability: f64,
    /// At most this many other models stand around the target (default 3).
    #[serde(default = "default_table_neighbours")]
    pub neighbours: usize,
}

fn default_table_probability() -> f64 {
    1.0
}

fn default_table_neighbours() -> usize {
    3
}

impl CropTableConfig {
    /// The sampler's table, its textures drawn by `seed` and loaded.
    pub fn table(&self, seed: u64) -> Result<dpod_synth::CropTable, TrainError> {
        Ok(dpod_synth::CropTable {
            layout: self.layout.layout(seed)?,
            probability: self.probability,
            neighbours: self.neighbours,
        })
    }
}

/// The config-file form of [`dpod_synth::CropFraming`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FramingConfig {
    #[default]
    Whole,
    Visible,
}

impl FramingConfig {
    pub(crate) fn is_whole(&self) -> bool {
        *self == FramingConfig::Whole
    }

    pub fn framing(self) -> dpod_synth::CropFraming {
        match self {
            FramingConfig::Whole => dpod_synth::CropFraming::Whole,
            FramingConfig::Visible => dpod_synth::CropFraming::Visible,
        }
    }
}

fn is_default_photometric(p: &dpod_synth::Photometric) -> bool {
    *p == dpod_synth::Photometric::default()
}

fn is_default_mesh_tolerance(t: &f64) -> bool {
    *t == dpod_synth::DEFAULT_CROP_MESH_TOLERANCE
}

/// The config-file form of [`dpod_synth::RotationPrior`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RotationConfig {
    /// Uniform on SO(3).
    #[default]
    Uniform,
    /// Cameras on the view sphere around the model's +z axis (see `RotationPrior`).
    ViewSphere { elevation: [f64; 2], roll: f64 },
}

impl RotationConfig {
    pub(crate) fn is_uniform(&self) -> bool {
        *self == RotationConfig::Uniform
    }

    pub fn prior(&self) -> dpod_synth::RotationPrior {
        match *self {
            RotationConfig::Uniform => dpod_synth::RotationPrior::Uniform,
            RotationConfig::ViewSphere { elevation, roll } => {
                dpod_synth::RotationPrior::ViewSphere {
                    elevation: (elevation[0], elevation[1]),
                    roll,
                }
            }
        }
    }
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            camera: CameraConfig::default(),
            distance: [350.0, 1500.0],
            box_jitter: 0.1,
            occluder_probability: 0.5,
            max_occlusion: 0.6,
            rotations: RotationConfig::Uniform,
            mesh_tolerance: dpod_synth::DEFAULT_CROP_MESH_TOLERANCE,
            framing: FramingConfig::Whole,
            photometric: dpod_synth::Photometric::default(),
            camera_resolution: false,
            table: None,
        }
    }
}

impl CameraConfig {
    /// Finite intrinsics with positive focal lengths and a non-empty image; `name` is the
    /// config key the errors name.
    pub fn validate(&self, name: &str) -> Result<(), String> {
        if !([self.fx, self.fy].iter().all(|f| f.is_finite() && *f > 0.0)
            && self.cx.is_finite()
            && self.cy.is_finite())
        {
            return Err(format!(
                "{name}: fx {}, fy {}, cx {}, cy {} must be finite with fx, fy > 0",
                self.fx, self.fy, self.cx, self.cy
            ));
        }
        if self.width == 0 || self.height == 0 {
            return Err(format!(
                "{name}: the image size {} × {} must be positive",
                self.width, self.height
            ));
        }
        Ok(())
    }
}

/// A distance range `[near, far]` in mm: finite, `0 < near <= far`.
pub(crate) fn check_distance(name: &str, d: [f64; 2]) -> Result<(), String> {
    if !(d.iter().all(|v| v.is_finite()) && d[0] > 0.0 && d[1] >= d[0]) {
        return Err(format!(
            "{name} must be [near, far] mm with 0 < near <= far, finite, not [{}, {}]",
            d[0], d[1]
        ));
    }
    Ok(())
}

/// `interpolate_start`: in (0, 1], and only with `init_weights` to interpolate from.
pub(crate) fn check_interpolation(alpha: Option<f64>, has_init: bool) -> Result<(), String> {
    if let Some(a) = alpha {
        if !(a > 0.0 && a <= 1.0) {
            return Err(format!("interpolate_start must be in (0, 1], not {a}"));
        }
        if !has_init {
            return Err(
                "interpolate_start needs init_weights (the weights to interpolate from)".into(),
            );
        }
    }
    Ok(())
}

/// The learning-rate schedule and weight decay: `lr_gamma` positive and finite, milestones
/// ascending, `weight_decay` finite and >= 0.
pub(crate) fn check_schedule(gamma: f64, milestones: &[u64], decay: f64) -> Result<(), String> {
    if !(gamma.is_finite() && gamma > 0.0) {
        return Err(format!("lr_gamma must be positive and finite, not {gamma}"));
    }
    if milestones.windows(2).any(|w| w[0] > w[1]) {
        return Err(format!(
            "lr_milestones must be ascending, not {milestones:?}"
        ));
    }
    if !(decay.is_finite() && decay >= 0.0) {
        return Err(format!("weight_decay must be finite and >= 0, not {decay}"));
    }
    Ok(())
}

fn default_gamma() -> f64 {
    0.1
}
fn default_alpha() -> f64 {
    5.0
}
fn default_every() -> u64 {
    100
}
fn default_val_samples() -> usize {
    32
}

/// A training run. Paths are relative to the config file's folder. The learning-rate schedule
/// is in steps: the data is an endless synthetic stream, so the paper's epochs (×0.1 after 40,
/// 120 and 200) become step milestones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// BOP models folder: `obj_NNNNNN.ply` and `models_info.json`.
    pub models: PathBuf,
    /// The object this CENet is for (one network per object, see the crate docs).
    pub object: u32,
    /// Objects of the folder used as random occluders (default: all the others, or the object
    /// itself when it is alone).
    #[serde(default)]
    pub occluders: Option<Vec<u32>>,
    pub network: CenetConfig,
    /// torchvision encoder weights (e.g. the pretrained MobileNetV2 features) to start from.
    #[serde(default)]
    pub pretrained_encoder: Option<PathBuf>,
    /// A whole CENet (`model.safetensors` of an earlier run, same network config except
    /// perhaps `input_size`) to start from: fine-tuning, continuing a finished run with a new
    /// schedule, or training it on another crop size.
    #[serde(default)]
    pub init_weights: Option<PathBuf>,
    /// Background photos; procedural backgrounds when absent.
    #[serde(default)]
    pub backgrounds: Option<PathBuf>,
    pub batch_size: usize,
    pub steps: u64,
    pub seed: u64,
    /// Initial learning rate (the paper: 5e-5 with its ImageNet-initialised ResNet).
    pub lr: f64,
    /// Steps after which the learning rate is multiplied by `lr_gamma`.
    #[serde(default)]
    pub lr_milestones: Vec<u64>,
    #[serde(default = "default_gamma")]
    pub lr_gamma: f64,
    /// Adam's L2 weight decay.
    #[serde(default)]
    pub weight_decay: f64,
    /// Weight of the Dice mask loss (eq. 4, α = 5).
    #[serde(default = "default_alpha")]
    pub alpha: f64,
    /// Tensor-name prefixes of layers kept frozen (e.g. `["conv1", "layer1"]`).
    #[serde(default)]
    pub frozen: Vec<String>,
    #[serde(default = "default_every")]
    pub validation_every: u64,
    #[serde(default = "default_val_samples")]
    pub validation_samples: usize,
    #[serde(default = "default_every")]
    pub checkpoint_every: u64,
    #[serde(default)]
    pub sampler: SamplerConfig,
    /// The mean of the weights along the run's tail, written beside the last weights (absent:
    /// none; absent from the serialised config too, so older checkpoints still resume).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub average: Option<WeightAverage>,
    /// WiSE-FT (Wortsman et al. 2022, robust fine-tuning): a in (0, 1]; the run also writes
    /// `model_interpolated.safetensors`, every tensor (1 − a) · `init_weights` + a · the run's
    /// weights (the mean of its tail where `average` is set, else its last), validated into
    /// `validation_interpolated.json`. A stage of synthetic crops that moves the weights away
    /// from what worked on real images keeps part of the start. Needs `init_weights` (read
    /// again at the end, so it must still be there after a resume). Absent: none, and absent
    /// from the serialised config, so older checkpoints still resume.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interpolate_start: Option<f64>,
}

/// Averaging of the weights along the tail of a run (stochastic weight averaging, Izmailov et
/// al. 2018): the mean of every tensor, batch-norm statistics included, over the weights after
/// steps `from`, `from + every`, `from + 2 every`, … up to `steps`, written as
/// `model_average.safetensors`. One endpoint of a noisy walk scores by luck on the real images
/// as much as by its training; the mean of several is steadier. Its schedule is fixed by `from`
/// and `every`, so a run extended with `--resume` keeps averaging on the same grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeightAverage {
    /// The first step averaged (1-based, the weights after it).
    pub from: u64,
    /// Steps between two averaged weights.
    pub every: u64,
}

impl WeightAverage {
    /// Whether the weights after `step` join the mean.
    pub fn takes(&self, step: u64) -> bool {
        step >= self.from && (step - self.from).is_multiple_of(self.every)
    }

    /// Refuses a grid that averages nothing in a run of `steps` steps.
    pub(crate) fn check(&self, steps: u64) -> Result<(), String> {
        if self.from == 0 || self.every == 0 {
            return Err(format!(
                "average.from ({}) and average.every ({}) must be at least 1",
                self.from, self.every
            ));
        }
        if self.from > steps {
            return Err(format!(
                "average.from {} is after the last step ({steps}): nothing would be averaged",
                self.from
            ));
        }
        Ok(())
    }
}

impl TrainConfig {
    /// Reads a config file, resolving its relative paths against the file's folder.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        let mut cfg: TrainConfig = serde_json::from_str(&text)
            .map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        fix(&mut cfg.models);
        if let Some(p) = &mut cfg.pretrained_encoder {
            fix(p);
        }
        if let Some(p) = &mut cfg.init_weights {
            fix(p);
        }
        if let Some(p) = &mut cfg.backgrounds {
            fix(p);
        }
        if let Some(p) = cfg
            .sampler
            .table
            .as_mut()
            .and_then(|t| t.layout.textures.as_mut())
        {
            fix(p);
        }
        cfg.validate()
            .map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))?;
        Ok(cfg)
    }

    /// Checks values the loop cannot run with.
    pub fn validate(&self) -> Result<(), String> {
        self.network.validate().map_err(|e| e.to_string())?;
        if self.init_weights.is_some() && self.pretrained_encoder.is_some() {
            // Loading the encoder over `init_weights` would undo its encoder's training.
            return Err(
                "init_weights and pretrained_encoder exclude each other: init_weights already \
                 holds a trained encoder"
                    .into(),
            );
        }
        check_interpolation(self.interpolate_start, self.init_weights.is_some())?;
        if self.batch_size == 0 {
            return Err("batch_size must be at least 1, not 0".into());
        }
        if self.steps == 0 {
            return Err("steps must be at least 1, not 0".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!("lr must be positive and finite, not {}", self.lr));
        }
        check_schedule(self.lr_gamma, &self.lr_milestones, self.weight_decay)?;
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return Err(format!("alpha must be finite and >= 0, not {}", self.alpha));
        }
        if self.validation_every == 0 || self.checkpoint_every == 0 {
            return Err("validation_every and checkpoint_every must be at least 1".into());
        }
        if self.validation_samples == 0 {
            return Err("validation_samples must be at least 1, not 0".into());
        }
        if let Some(a) = &self.average {
            a.check(self.steps)?;
        }
        let s = &self.sampler;
        s.camera.validate("sampler.camera")?;
        check_distance("sampler.distance", s.distance)?;
        if !(s.box_jitter.is_finite() && (0.0..1.0).contains(&s.box_jitter)) {
            return Err(format!(
                "sampler.box_jitter must be in [0, 1), not {}",
                s.box_jitter
            ));
        }
        for (name, v) in [
            ("sampler.occluder_probability", s.occluder_probability),
            ("sampler.max_occlusion", s.max_occlusion),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} must be in [0, 1], not {v}"));
            }
        }
        self.sampler
            .rotations
            .prior()
            .validate()
            .map_err(|e| format!("sampler.rotations: {e}"))?;
        s.photometric
            .validate()
            .map_err(|e| format!("sampler.photometric.{e}"))?;
        if let Some(t) = &s.table {
            t.layout.validate("sampler.table.layout")?;
            if !(0.0..=1.0).contains(&t.probability) {
                return Err(format!(
                    "sampler.table.probability must be in [0, 1], not {}",
                    t.probability
                ));
            }
        }
        if self.network.in_channels != 1 && self.network.in_channels != 3 {
            return Err(format!(
                "network.in_channels {} must be 3 (RGB) or 1 (depth)",
                self.network.in_channels
            ));
        }
        Ok(())
    }

    /// The learning rate of 1-based `step`: `lr · gamma^(milestones passed)`.
    pub fn lr_at(&self, step: u64) -> f64 {
        let passed = self.lr_milestones.iter().filter(|&&m| step > m).count();
        self.lr * self.lr_gamma.powi(passed as i32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dpod_cenet::EncoderKind;

    fn cfg() -> TrainConfig {
        TrainConfig {
            models: "m".into(),
            object: 1,
            occluders: None,
            network: CenetConfig::small(EncoderKind::Resnet18, 0.25, 64, 32),
            pretrained_encoder: None,
            init_weights: None,
            backgrounds: None,
            batch_size: 4,
            steps: 100,
            seed: 0,
            lr: 1e-3,
            lr_milestones: vec![40, 120, 200],
            lr_gamma: 0.1,
            weight_decay: 0.0,
            alpha: 5.0,
            frozen: vec![],
            validation_every: 10,
            validation_samples: 8,
            checkpoint_every: 10,
            sampler: SamplerConfig::default(),
            average: None,
            interpolate_start: None,
        }
    }

    #[test]
    fn the_step_schedule_drops_tenfold_after_each_milestone() {
        let c = cfg();
        assert_eq!(c.lr_at(1), 1e-3);
        assert_eq!(c.lr_at(40), 1e-3);
        assert!((c.lr_at(41) - 1e-4).abs() < 1e-12);
        assert!((c.lr_at(121) - 1e-5).abs() < 1e-13);
        assert!((c.lr_at(500) - 1e-6).abs() < 1e-14);
    }

    #[test]
    fn configs_round_trip_and_reject_bad_values_and_unknown_keys() {
        let c = cfg();
        let json = serde_json::to_string(&c).unwrap();
        let back: TrainConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
        let mut bad = c.clone();
        bad.batch_size = 0;
        assert!(bad.validate().unwrap_err().contains("batch_size"));
        let refused = |edit: &dyn Fn(&mut TrainConfig), key: &str| {
            let mut bad = c.clone();
            edit(&mut bad);
            let e = bad.validate().unwrap_err();
            assert!(e.contains(key), "{key}: {e}");
        };
        refused(
            &|c| c.lr = f64::NAN,
            "lr must be positive and finite, not NaN",
        );
        refused(&|c| c.lr_gamma = -1.0, "lr_gamma");
        refused(&|c| c.weight_decay = f64::INFINITY, "weight_decay");
        refused(&|c| c.alpha = f64::NAN, "alpha");
        refused(&|c| c.validation_samples = 0, "validation_samples");
        refused(
            &|c| c.sampler.distance = [100.0, f64::NAN],
            "sampler.distance",
        );
        refused(&|c| c.sampler.box_jitter = -0.1, "sampler.box_jitter");
        refused(
            &|c| c.sampler.occluder_probability = 1.5,
            "sampler.occluder_probability",
        );
        refused(
            &|c| c.sampler.max_occlusion = f64::NAN,
            "sampler.max_occlusion",
        );
        refused(&|c| c.sampler.camera.fx = 0.0, "sampler.camera");
        refused(&|c| c.lr_milestones = vec![50, 10], "lr_milestones");
        let typo = json.replace("\"batch_size\"", "\"batchsize\"");
        assert!(serde_json::from_str::<TrainConfig>(&typo).is_err());
    }

    #[test]
    fn view_sphere_rotations_parse_round_trip_and_are_checked() {
        let mut c = cfg();
        let uniform = serde_json::to_string(&c).unwrap();
        // The default is not written, so older configs and checkpoints stay identical.
        assert!(!uniform.contains("rotations"));
        c.sampler.rotations = RotationConfig::ViewSphere {
            elevation: [0.0, 90.0],
            roll: 90.0,
        };
        let json = serde_json::to_string(&c).unwrap();
        assert!(
            json.contains(r#""rotations":{"view_sphere":{"elevation":[0.0,90.0],"roll":90.0}}"#)
        );
        let back: TrainConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
        assert!(c.validate().is_ok());
        c.sampler.rotations = RotationConfig::ViewSphere {
            elevation: [60.0, 10.0],
            roll: 0.0,
        };
        assert!(c.validate().unwrap_err().contains("sampler.rotations"));
    }

    #[test]
    fn visible_framing_parses_and_the_default_is_not_written() {
        let mut c = cfg();
        // Configs of earlier builds (no "framing") keep their serialisation.
        assert!(!serde_json::to_string(&c).unwrap().contains("framing"));
        c.sampler.framing = FramingConfig::Visible;
        let json = serde_json::to_string(&c).unwrap();
        assert!(json.contains(r#""framing":"visible""#), "{json}");
        let back: TrainConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back.sampler.framing, FramingConfig::Visible);
        let bad = json.replace(r#""framing":"visible""#, r#""framing":"tight""#);
        assert!(serde_json::from_str::<TrainConfig>(&bad).is_err());
    }

    #[test]
    fn table_crops_parse_with_their_defaults_and_bad_ranges_are_refused() {
        let mut c = cfg();
        // Configs of earlier builds (no "table") keep their serialisation.
        let json = serde_json::to_string(&c).unwrap();
        assert!(!json.contains("table"));
        let given = json.replace(
            r#""sampler":{"#,
            r#""sampler":{"table":{"layout":{"elevation":[5,85],"roll":45,"textures":"t"}},"#,
        );
        let back: TrainConfig = serde_json::from_str(&given).unwrap();
        let t = back.sampler.table.clone().expect("a table");
        assert_eq!(
            (
                t.layout.texture_count,
                t.layout.tile,
                t.probability,
                t.neighbours
            ),
            (32, [150.0, 600.0], 1.0, 3)
        );
        assert_eq!(t.layout.textures.as_deref(), Some(Path::new("t")));
        assert!(back.validate().is_ok());
        for typo in [
            given.replace(r#""roll":45"#, r#""rol":45"#),
            given.replace(r#""layout""#, r#""layuot""#),
        ] {
            assert!(
                serde_json::from_str::<TrainConfig>(&typo).is_err(),
                "{typo}"
            );
        }
        c.sampler.table = Some(CropTableConfig {
            probability: 1.5,
            ..t.clone()
        });
        assert!(c
            .validate()
            .unwrap_err()
            .contains("sampler.table.probability"));
        let mut bad = t.clone();
        bad.layout.elevation = [60.0, 10.0];
        c.sampler.table = Some(bad);
        assert!(c.validate().unwrap_err().contains("sampler.table.layout"));
        let mut bad = t;
        bad.layout.texture_count = 0;
        c.sampler.table = Some(bad);
        assert!(c.validate().unwrap_err().contains("texture_count"));
    }

    #[test]
    fn photometric_ranges_and_camera_resolution_parse_and_their_defaults_are_not_written() {
        let mut c = cfg();
        let json = serde_json::to_string(&c).unwrap();
        assert!(!json.contains("photometric") && !json.contains("camera_resolution"));
        // One field given: the others keep their defaults.
        let partial = json.replace(
            r#""sampler":{"#,
            r#""sampler":{"photometric":{"white_balance":0.1},"camera_resolution":true,"#,
        );
        let back: TrainConfig = serde_json::from_str(&partial).unwrap();
        assert!(back.sampler.camera_resolution);
        assert_eq!(
            back.sampler.photometric,
            dpod_synth::Photometric {
                white_balance: 0.1,
                ..Default::default()
            }
        );
        assert_eq!(
            serde_json::from_str::<TrainConfig>(&serde_json::to_string(&back).unwrap()).unwrap(),
            back
        );
        // `specular` and `camera_blur` (added later) are absent at 0, the light's `ambient`
        // and `diffuse` ranges at their defaults: such a run's config, as its checkpoint
        // holds it, compares equal on `--resume`.
        let again = serde_json::to_string(&back).unwrap();
        for later in ["specular", "camera_blur", "ambient", "diffuse"] {
            assert!(!again.contains(later), "{later} in {again}");
        }
        let soft = json.replace(
            r#""sampler":{"#,
            r#""sampler":{"photometric":{"ambient":[0.45,0.8],"diffuse":[0.1,0.35]},"#,
        );
        let s: TrainConfig = serde_json::from_str(&soft).unwrap();
        assert_eq!(s.sampler.photometric.ambient, [0.45, 0.8]);
        assert_eq!(s.sampler.photometric.diffuse, [0.1, 0.35]);
        assert_eq!(
            serde_json::from_str::<TrainConfig>(&serde_json::to_string(&s).unwrap()).unwrap(),
            s
        );
        let blurred = json.replace(
            r#""sampler":{"#,
            r#""sampler":{"photometric":{"camera_blur":2.0},"#,
        );
        let b: TrainConfig = serde_json::from_str(&blurred).unwrap();
        assert_eq!(b.sampler.photometric.camera_blur, 2.0);
        assert!(serde_json::to_string(&b)
            .unwrap()
            .contains(r#""camera_blur":2.0"#));
        let typo = json.replace(
            r#""sampler":{"#,
            r#""sampler":{"photometric":{"whitebalance":0.1},"#,
        );
        assert!(serde_json::from_str::<TrainConfig>(&typo).is_err());
        c.sampler.photometric.blur = 2.0;
        assert!(c
            .validate()
            .unwrap_err()
            .contains("sampler.photometric.blur"));
        c.sampler.photometric.blur = 0.5;
        c.sampler.photometric.noise = -0.1;
        assert!(c
            .validate()
            .unwrap_err()
            .contains("sampler.photometric.noise"));
    }

    #[test]
    fn weight_averaging_parses_is_checked_and_is_not_written_when_absent() {
        let mut c = cfg();
        // Configs of earlier builds (no "average") keep their serialisation.
        let json = serde_json::to_string(&c).unwrap();
        assert!(!json.contains("average"));
        let given = json.replace(
            r#""steps":100"#,
            r#""steps":100,"average":{"from":60,"every":20}"#,
        );
        let back: TrainConfig = serde_json::from_str(&given).unwrap();
        let a = back.average.expect("an average");
        assert_eq!(
            a,
            WeightAverage {
                from: 60,
                every: 20
            }
        );
        assert!(back.validate().is_ok());
        let taken: Vec<u64> = (1..=100).filter(|&s| a.takes(s)).collect();
        assert_eq!(taken, [60, 80, 100]);
        let typo = given.replace(r#""every""#, r#""evry""#);
        assert!(serde_json::from_str::<TrainConfig>(&typo).is_err());
        for (from, every, msg) in [
            (0, 10, "at least 1"),
            (10, 0, "at least 1"),
            (101, 1, "after the last step"),
        ] {
            c.average = Some(WeightAverage { from, every });
            let e = c.validate().unwrap_err();
            assert!(e.contains("average.") && e.contains(msg), "{e}");
        }
    }

    /// Every stage config of the shipped LM-O CENets loads and validates, and each stage after
    /// the first starts from the stage before's output folder (what `cargo xtask train-lmo` runs),
    /// from the file that stage would ship: its interpolation back to its start where it has
    /// `interpolate_start`, else its tail's mean where it has `average`, else its last weights.
    #[test]
    fn the_shipped_lmo_cenet_configs_load_and_chain() {
        let root = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../assets/lmo/cenet"
        ));
        let mut stages_seen = 0;
        for id in [1, 5, 6, 8, 9, 10, 11, 12] {
            let dir = root.join(format!("obj_{id:06}"));
            let mut shipped_before = "";
            let mut names = vec!["train.json".to_string(), "finetune.json".to_string()];
            names.extend(
                (3..)
                    .map(|k| format!("stage{k}.json"))
                    .take_while(|n| dir.join(n).exists()),
            );
            for (k, name) in names.iter().enumerate() {
                let p = dir.join(name);
                let c = TrainConfig::load(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                c.validate()
                    .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                assert_eq!(c.object, id, "{}", p.display());
                if k > 0 {
                    let before = ["train-lmo", "train-lmo-ft"]
                        .get(k - 1)
                        .map_or(format!("train-lmo-s{k}"), |s| s.to_string());
                    let want = Path::new(&before).join(format!("obj_{id:06}"));
                    let init = c
                        .init_weights
                        .as_ref()
                        .expect("a later stage's init_weights");
                    assert!(
                        init.parent().is_some_and(|d| d.ends_with(&want)),
                        "{}: init_weights {} is not in {}",
                        p.display(),
                        init.display(),
                        want.display()
                    );
                    assert!(
                        init.file_name().is_some_and(|f| f == shipped_before),
                        "{}: init_weights {} is not the {shipped_before} the stage before ships",
                        p.display(),
                        init.display(),
                    );
                }
                shipped_before = if c.interpolate_start.is_some() {
                    "model_interpolated.safetensors"
                } else if c.average.is_some() {
                    "model_average.safetensors"
                } else {
                    "model.safetensors"
                };
                stages_seen += 1;
            }
        }
        assert!(stages_seen >= 16, "{stages_seen} configs");
    }

    #[test]
    fn init_weights_and_a_pretrained_encoder_exclude_each_other() {
        let mut c = cfg();
        c.init_weights = Some("stage1/model.safetensors".into());
        assert!(c.validate().is_ok());
        c.pretrained_encoder = Some("mobilenetv2_features.safetensors".into());
        assert!(c.validate().unwrap_err().contains("exclude each other"));
    }
}
