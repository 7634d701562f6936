//! The detector's layers and parameters: deterministic initialisation and safetensors load /
//! save with the config in the metadata.
//!
//! Tensor names: `{layer}.conv.weight` (OIHW) and `{layer}.bn.{weight, bias, running_mean,
//! running_var}` for the conv + batch norm + ReLU layers `backbone.0` … `backbone.5` (plain
//! backbone) or `neck.context` (MobileNetV2), `neck.reduce`, `neck.fuse`; `{head}.weight` and
//! `{head}.bias` for the heads `head16` and `head32`; the MobileNetV2 backbone's tensors keep
//! torchvision's names (`features.N.…`).
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use dpod_cenet::layout::{mobilenet_v2, ConvDesc, EncoderLayout, InvertedResidual};

use crate::config::{Backbone, DetectorConfig, CONFIG_METADATA_KEY};
use crate::DetectError;

/// One convolution of the network.
#[derive(Clone, Debug, PartialEq)]
pub struct LayerDesc {
    pub name: String,
    pub cin: usize,
    pub cout: usize,
    pub kernel: usize,
    pub stride: usize,
    /// Conv + batch norm + ReLU (else a head: conv with bias, no activation).
    pub norm: bool,
}

impl LayerDesc {
    pub fn weight_shape(&self) -> [usize; 4] {
        [self.cout, self.cin, self.kernel, self.kernel]
    }

    pub fn weight_name(&self) -> String {
        if self.norm {
            format!("{}.conv.weight", self.name)
        } else {
            format!("{}.weight", self.name)
        }
    }
}

/// Positions in [`layers`] of the layers after the backbone.
pub(crate) struct NeckIdx {
    pub context: usize,
    pub reduce: usize,
    pub fuse: usize,
    pub head16: usize,
    pub head32: usize,
}

pub(crate) fn neck_idx(c: &DetectorConfig) -> NeckIdx {
    let o = if c.backbone.is_plain() { 5 } else { 0 };
    NeckIdx {
        context: o,
        reduce: o + 1,
        fuse: o + 2,
        head16: o + 3,
        head32: o + 4,
    }
}

/// Output of `features.13` (stride 16) in [`mobilenet_backbone`]'s feature list (stem = 0).
pub(crate) const MOBILENET_STRIDE16: usize = 13;
/// Channels of the MobileNetV2 features at strides 16 and 32.
const MOBILENET_CHANNELS: [usize; 2] = [96, 320];

/// The MobileNetV2 backbone's layers, torchvision names: the stem (`features.0`) and the
/// inverted residual blocks `features.1`–`features.17`.
pub fn mobilenet_backbone() -> (ConvDesc, Vec<InvertedResidual>) {
    match mobilenet_v2(3, 1.0).0 {
        EncoderLayout::MobilenetV2 { stem, blocks, .. } => (stem, blocks),
        EncoderLayout::Resnet { .. } => unreachable!("mobilenet_v2 lays out a MobileNetV2"),
    }
}

/// Every convolution of the MobileNetV2 backbone in execution order (none for the plain one).
pub fn backbone_convs(c: &DetectorConfig) -> Vec<ConvDesc> {
    if c.backbone.is_plain() {
        return Vec::new();
    }
    let (stem, blocks) = mobilenet_backbone();
    let mut v = vec![stem];
    for b in blocks {
        v.extend(b.expand);
        v.push(b.depthwise);
        v.push(b.project);
    }
    v
}

/// The plain layers in execution order (see [`DetectorConfig`]): the plain backbone's five
/// stages and its stride-32 conv (`backbone.0`–`backbone.5`), or for MobileNetV2 the stride-32
/// conv alone (`neck.context`), then `neck.reduce`, `neck.fuse`, `head16`, `head32`.
pub fn layers(c: &DetectorConfig) -> Vec<LayerDesc> {
    let l = |name: String, cin, cout, kernel, stride, norm| LayerDesc {
        name,
        cin,
        cout,
        kernel,
        stride,
        norm,
    };
    let w = c.widths;
    let mut v = Vec::new();
    let stage16 = match c.backbone {
        Backbone::Plain => {
            let mut cin = 3;
            for (i, &cout) in w.iter().enumerate() {
                v.push(l(format!("backbone.{i}"), cin, cout, 3, 2, true));
                cin = cout;
            }
            v.push(l("backbone.5".into(), w[4], w[4], 3, 1, true));
            w[3]
        }
        Backbone::MobilenetV2 => {
            let [c16, c32] = MOBILENET_CHANNELS;
            v.push(l("neck.context".into(), c32, w[4], 3, 1, true));
            c16
        }
    };
    v.push(l("neck.reduce".into(), w[4], w[3], 1, 1, true));
    v.push(l("neck.fuse".into(), w[3] + stage16, w[3], 3, 1, true));
    v.push(l("head16".into(), w[3], c.head_channels(), 1, 1, false));
    v.push(l("head32".into(), w[4], c.head_channels(), 1, 1, false));
    v
}

/// The values of tensor `name` of the file at `path`, which must be F32 and, with `finite`,
/// free of NaN and infinities (such weights made every detection vanish: 0 poses, exit 0).
fn f32_values(
    path: &Path,
    name: &str,
    view: &TensorView<'_>,
    finite: bool,
) -> Result<Vec<f32>, DetectError> {
    if view.dtype() != Dtype::F32 {
        return Err(DetectError::file(
            path,
            format!("tensor {name:?} is {:?}, not F32", view.dtype()),
        ));
    }
    let data: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if finite {
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(DetectError::file(
                path,
                format!(
                    "tensor {name:?} has a non-finite value {} at index {i}",
                    data[i]
                ),
            ));
        }
    }
    Ok(data)
}

/// Initial objectness bias: a prior of 1 % (keeps the first steps from being dominated by the
/// many background slots).
const OBJECTNESS_PRIOR: f64 = 0.01;

/// All parameters of a detector with its config.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectorWeights {
    pub config: DetectorConfig,
    /// name → (shape, row-major data).
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

/// Tensors of a file that are not part of the network (e.g. a checkpoint's optimiser state),
/// and its metadata.
pub type Extra = (
    BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    HashMap<String, String>,
);

impl DetectorWeights {
    /// Deterministic training start from `seed`: conv weights Kaiming-uniform (std
    /// `sqrt(2 / fan_in)`), head weights uniform with std 0.01, batch norm 1 / 0, running
    /// statistics 0 / 1, head biases 0 except objectness (prior 1 %).
    pub fn init(config: &DetectorConfig, seed: u64) -> Result<Self, DetectError> {
        config.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut tensors = BTreeMap::new();
        for l in layers(config) {
            let fan_in = l.cin * l.kernel * l.kernel;
            let std = if l.norm {
                (2.0 / fan_in as f64).sqrt()
            } else {
                0.01
            };
            let bound = std * 3f64.sqrt();
            let n: usize = l.weight_shape().iter().product();
            let w: Vec<f32> = (0..n)
                .map(|_| rng.random_range(-bound..bound) as f32)
                .collect();
            tensors.insert(l.weight_name(), (l.weight_shape().to_vec(), w));
            if l.norm {
                let c = l.cout;
                for (s, v) in [
                    ("weight", 1.0),
                    ("bias", 0.0),
                    ("running_mean", 0.0),
                    ("running_var", 1.0),
                ] {
                    tensors.insert(format!("{}.bn.{s}", l.name), (vec![c], vec![v; c]));
                }
            } else {
                let per = config.per_anchor();
                let prior = (OBJECTNESS_PRIOR / (1.0 - OBJECTNESS_PRIOR)).ln() as f32;
                let b: Vec<f32> = (0..l.cout)
                    .map(|i| if i % per == 4 { prior } else { 0.0 })
                    .collect();
                tensors.insert(format!("{}.bias", l.name), (vec![l.cout], b));
            }
        }
        for d in backbone_convs(config) {
            let [co, ci, kh, kw] = d.weight_shape();
            let bound = (2.0 / (ci * kh * kw) as f64).sqrt() * 3f64.sqrt();
            let w: Vec<f32> = (0..co * ci * kh * kw)
                .map(|_| rng.random_range(-bound..bound) as f32)
                .collect();
            tensors.insert(d.weight.clone(), (d.weight_shape().to_vec(), w));
            let norm = d.norm.as_deref().expect("MobileNetV2 convs have norms");
            for (s, v) in [
                ("weight", 1.0),
                ("bias", 0.0),
                ("running_mean", 0.0),
                ("running_var", 1.0),
            ] {
                tensors.insert(format!("{norm}.{s}"), (vec![co], vec![v; co]));
            }
        }
        Ok(Self {
            config: config.clone(),
            tensors,
        })
    }

    /// Replaces the MobileNetV2 backbone's tensors by those of a torchvision-named file (the
    /// pretrained MobileNetV2 `features`). Every backbone tensor must be present with its shape
    /// and finite; `features.18.*` (unused here), `classifier.*` and `*.num_batches_tracked`
    /// are ignored, any other extra tensor is an error. Returns the number of tensors loaded.
    pub fn load_backbone(&mut self, path: &Path) -> Result<usize, DetectError> {
        if self.config.backbone.is_plain() {
            return Err(DetectError::Config(format!(
                "{}: the plain backbone has no pretrained weights to load",
                path.display()
            )));
        }
        let bytes = std::fs::read(path).map_err(|e| DetectError::file(path, e))?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| DetectError::file(path, e))?;
        let mut n = 0;
        for (name, view) in st.tensors() {
            if name.ends_with("num_batches_tracked")
                || name.starts_with("features.18.")
                || name.starts_with("classifier.")
            {
                continue;
            }
            let slot = match self.tensors.get_mut(&name) {
                Some(s) if name.starts_with("features.") => s,
                _ => {
                    return Err(DetectError::file(
                        path,
                        format!("tensor {name:?} is not part of the MobileNetV2 backbone"),
                    ))
                }
            };
            if slot.0 != view.shape() {
                return Err(DetectError::file(
                    path,
                    format!(
                        "tensor {name:?} has shape {:?}, the backbone needs {:?}",
                        view.shape(),
                        slot.0
                    ),
                ));
            }
            slot.1 = f32_values(path, &name, &view, true)?;
            n += 1;
        }
        let want = self
            .tensors
            .keys()
            .filter(|k| k.starts_with("features."))
            .count();
        if n != want {
            let missing: Vec<&String> = self
                .tensors
                .keys()
                .filter(|k| k.starts_with("features.") && st.tensor(k).is_err())
                .collect();
            return Err(DetectError::file(
                path,
                format!("missing backbone tensors {missing:?}"),
            ));
        }
        Ok(n)
    }

    pub fn get(&self, name: &str) -> Result<&[f32], DetectError> {
        self.tensors
            .get(name)
            .map(|t| t.1.as_slice())
            .ok_or_else(|| DetectError::Config(format!("no tensor {name:?}")))
    }

    /// Writes the weights (and `extra` tensors and metadata) to `path` atomically.
    pub fn save_with(
        &self,
        path: &Path,
        extra: &BTreeMap<String, (Vec<usize>, Vec<f32>)>,
        meta: &HashMap<String, String>,
    ) -> Result<(), DetectError> {
        let owned: Vec<(&String, &Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .chain(extra.iter())
            .map(|(n, (s, d))| (n, s, bytemuck::cast_slice::<f32, u8>(d).to_vec()))
            .collect();
        let mut views = Vec::new();
        for (n, s, b) in &owned {
            let v = TensorView::new(Dtype::F32, s.to_vec(), b)
                .map_err(|e| DetectError::file(path, e))?;
            views.push((n.to_string(), v));
        }
        let mut meta = meta.clone();
        meta.insert(CONFIG_METADATA_KEY.to_string(), self.config.to_json());
        let bytes =
            safetensors::serialize(views, Some(meta)).map_err(|e| DetectError::file(path, e))?;
        dpod_mesh::write_atomic(path, &bytes).map_err(|e| DetectError::file(path, e))
    }

    pub fn save(&self, path: &Path) -> Result<(), DetectError> {
        self.save_with(path, &BTreeMap::new(), &HashMap::new())
    }

    /// Reads a file written by [`DetectorWeights::save_with`]: every network tensor must be
    /// present with its shape; tensors whose names start with one of `extra_prefixes` are
    /// returned apart, any other unknown tensor is an error.
    pub fn load_with(path: &Path, extra_prefixes: &[&str]) -> Result<(Self, Extra), DetectError> {
        let bytes = std::fs::read(path).map_err(|e| DetectError::file(path, e))?;
        let (_, m) = SafeTensors::read_metadata(&bytes).map_err(|e| DetectError::file(path, e))?;
        let meta = m.metadata().clone().unwrap_or_default();
        let cfg = meta.get(CONFIG_METADATA_KEY).ok_or_else(|| {
            DetectError::file(path, format!("no {CONFIG_METADATA_KEY:?} in the metadata"))
        })?;
        let config =
            DetectorConfig::from_json(cfg).map_err(|e| DetectError::file(path, e.to_string()))?;
        let mut w = Self::init(&config, 0)?;
        let st = SafeTensors::deserialize(&bytes).map_err(|e| DetectError::file(path, e))?;
        let mut extra = BTreeMap::new();
        let mut seen = 0;
        for (name, view) in st.tensors() {
            if extra_prefixes.iter().any(|p| name.starts_with(p)) {
                let data = f32_values(path, &name, &view, false)?;
                extra.insert(name, (view.shape().to_vec(), data));
                continue;
            }
            let slot = w.tensors.get_mut(&name).ok_or_else(|| {
                DetectError::file(path, format!("tensor {name:?} is not part of the network"))
            })?;
            if slot.0 != view.shape() {
                return Err(DetectError::file(
                    path,
                    format!(
                        "tensor {name:?} has shape {:?}, the config needs {:?}",
                        view.shape(),
                        slot.0
                    ),
                ));
            }
            slot.1 = f32_values(path, &name, &view, true)?;
            seen += 1;
        }
        if seen != w.tensors.len() {
            let missing: Vec<&String> =
                w.tensors.keys().filter(|k| st.tensor(k).is_err()).collect();
            return Err(DetectError::file(
                path,
                format!("missing tensors {missing:?}"),
            ));
        }
        Ok((w, (extra, meta)))
    }

    pub fn load(path: &Path) -> Result<Self, DetectError> {
        Ok(Self::load_with(path, &[])?.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_weights_are_refused_naming_file_and_tensor() {
        let config = DetectorConfig {
            input_width: 96,
            input_height: 64,
            backbone: Default::default(),
            widths: [4, 8, 8, 12, 16],
            objects: vec![4, 2],
            anchors: vec![
                [6.0, 8.0],
                [10.0, 9.0],
                [14.0, 16.0],
                [20.0, 22.0],
                [30.0, 26.0],
                [44.0, 40.0],
            ],
        };
        let mut w = DetectorWeights::init(&config, 1).unwrap();
        let name = w.tensors.keys().next().unwrap().clone();
        w.tensors.get_mut(&name).unwrap().1[1] = f32::NAN;
        let dir = std::env::temp_dir().join(format!("dpod-detect-nan-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("nan_detector.safetensors");
        w.save(&p).unwrap();
        let e = DetectorWeights::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("nan_detector.safetensors")
                && e.contains(&format!("{name:?}"))
                && e.contains("non-finite value NaN at index 1"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(dir);
    }

    /// A torchvision-named file fills exactly the MobileNetV2 backbone's tensors; a missing,
    /// misshapen or foreign tensor, or a plain backbone, is an error naming the file.
    #[test]
    fn load_backbone_takes_torchvision_tensors_and_refuses_bad_files() {
        let mut config = DetectorConfig {
            input_width: 96,
            input_height: 64,
            backbone: Backbone::MobilenetV2,
            widths: [4, 8, 8, 12, 16],
            objects: vec![4, 2],
            anchors: vec![[8.0, 8.0]; 6],
        };
        let source = DetectorWeights::init(&config, 1).unwrap();
        let mut file: BTreeMap<String, (Vec<usize>, Vec<f32>)> = source
            .tensors
            .iter()
            .filter(|(k, _)| k.starts_with("features."))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        file.insert("features.18.0.weight".into(), (vec![2], vec![1.0, 2.0]));
        file.insert(
            "features.0.1.num_batches_tracked".into(),
            (vec![1], vec![3.0]),
        );
        let dir = std::env::temp_dir().join(format!("dpod-detect-bb-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A file of just these tensors (`save` adds the config metadata, which
        // `load_backbone` does not read).
        let write = |name: &str, t: &BTreeMap<String, (Vec<usize>, Vec<f32>)>| {
            let p = dir.join(name);
            let file = DetectorWeights {
                config: config.clone(),
                tensors: t.clone(),
            };
            file.save(&p).unwrap();
            p
        };
        let good = write("mobilenet.safetensors", &file);
        let mut w = DetectorWeights::init(&config, 2).unwrap();
        let n = w.load_backbone(&good).unwrap();
        assert_eq!(n, file.len() - 2);
        for (k, v) in &w.tensors {
            let want = if k.starts_with("features.") {
                &source.tensors[k]
            } else {
                &DetectorWeights::init(&config, 2).unwrap().tensors[k]
            };
            assert!(v == want, "{k}");
        }
        let mut missing = file.clone();
        missing.remove("features.5.conv.1.1.running_var");
        let mut shape = file.clone();
        shape.get_mut("features.3.conv.2.weight").unwrap().0.push(1);
        let mut foreign = file.clone();
        foreign.insert("neck.fuse.conv.weight".into(), (vec![1], vec![0.0]));
        for (name, t, want) in [
            (
                "missing.safetensors",
                &missing,
                "features.5.conv.1.1.running_var",
            ),
            ("shape.safetensors", &shape, "features.3.conv.2.weight"),
            (
                "foreign.safetensors",
                &foreign,
                "not part of the MobileNetV2 backbone",
            ),
        ] {
            let p = write(name, t);
            let e = DetectorWeights::init(&config, 2)
                .unwrap()
                .load_backbone(&p)
                .unwrap_err()
                .to_string();
            assert!(e.contains(name) && e.contains(want), "{e}");
        }
        config.backbone = Backbone::Plain;
        let e = DetectorWeights::init(&config, 2)
            .unwrap()
            .load_backbone(&good)
            .unwrap_err()
            .to_string();
        assert!(e.contains("plain backbone"), "{e}");
        let _ = std::fs::remove_dir_all(dir);
    }
}
