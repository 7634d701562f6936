//! CENet parameters: deterministic initialisation, safetensors load / save with the config in
//! the metadata, loading torchvision-named encoder weights.
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::layout::{Layout, ParamRole};
use crate::{CenetConfig, NetError, CONFIG_METADATA_KEY};

/// How [`CenetWeights::init`] fills the parameters. Both draw from [`splitmix_uniform`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InitMode {
    /// Training start: conv weights Kaiming-uniform (std `sqrt(2 / fan_in)`), biases 0, norm
    /// weights 1, biases 0, running mean 0, running var 1.
    Kaiming,
    /// Tests / goldens: conv weights as `Kaiming`; conv biases `0.1 r`, norm weights
    /// `1 + 0.25 r`, norm biases `0.1 r`, running mean `0.1 r`, running var `1 + 0.25 r`.
    Random,
}

/// How [`CenetWeights::save_as`] stores the tensors. Loading accepts both and computes in f32.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Storage {
    F32,
    /// bfloat16 (round to nearest even): half the file, f32's range, a relative error of at
    /// most 2⁻⁹ per value; for shipping trained models.
    Bf16,
}

/// `v` rounded to the nearest bfloat16 (ties to even; NaN stays NaN).
pub fn to_bf16(v: f32) -> u16 {
    let b = v.to_bits();
    if v.is_nan() {
        return ((b >> 16) | 0x0040) as u16;
    }
    ((b + 0x7FFF + ((b >> 16) & 1)) >> 16) as u16
}

/// The f32 value of a bfloat16.
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// FNV-1a 64 of a string's UTF-8 bytes.
pub fn fnv1a64(s: &str) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for b in s.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// The documented weight PRNG (also in `tests/reference/cenet/cenet_reference.py`): values
/// `r_i` in [-1, 1) of tensor `name`, i = 0.., from splitmix64 with state
/// `(seed ^ fnv1a64(name)) + (i + 1) · 0x9E3779B97F4A7C15`, `r = 2 · (z >> 11) · 2^-53 − 1`.
pub fn splitmix_uniform(seed: u64, name: &str, count: usize) -> Vec<f64> {
    let base = seed ^ fnv1a64(name);
    (0..count as u64)
        .map(|i| {
            let mut z = base.wrapping_add((i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            2.0 * ((z >> 11) as f64 * (-53f64).exp2()) - 1.0
        })
        .collect()
}

/// All parameters of a CENet with its config. Tensor names: see the crate docs.
#[derive(Clone, Debug)]
pub struct CenetWeights {
    pub config: CenetConfig,
    /// name → (shape, row-major data).
    pub tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

impl CenetWeights {
    /// Deterministic parameters from `seed` (see [`InitMode`]).
    pub fn init(config: &CenetConfig, seed: u64, mode: InitMode) -> Result<Self, NetError> {
        config.validate()?;
        let layout = Layout::new(config);
        let mut tensors = BTreeMap::new();
        for (name, shape, role) in layout.params(config.norm) {
            let count: usize = shape.iter().product();
            let data: Vec<f32> = match (role, mode) {
                (ParamRole::ConvWeight, _) => {
                    let fan_in = (shape[1] * shape[2] * shape[3]) as f64;
                    let s = 3f64.sqrt() * (2.0 / fan_in).sqrt();
                    splitmix_uniform(seed, &name, count)
                        .iter()
                        .map(|r| (r * s) as f32)
                        .collect()
                }
                (ParamRole::NormWeight | ParamRole::RunningVar, InitMode::Kaiming) => {
                    vec![1.0; count]
                }
                (_, InitMode::Kaiming) => vec![0.0; count],
                (role, InitMode::Random) => {
                    let (a, m) = match role {
                        ParamRole::NormWeight | ParamRole::RunningVar => (1.0, 0.25),
                        _ => (0.0, 0.1),
                    };
                    splitmix_uniform(seed, &name, count)
                        .iter()
                        .map(|r| (a + m * r) as f32)
                        .collect()
                }
            };
            tensors.insert(name, (shape, data));
        }
        Ok(Self {
            config: config.clone(),
            tensors,
        })
    }

    /// Shape and data of `name`.
    pub fn get(&self, name: &str) -> Result<(&[usize], &[f32]), NetError> {
        self.tensors
            .get(name)
            .map(|(s, d)| (s.as_slice(), d.as_slice()))
            .ok_or_else(|| NetError::Weights(format!("missing tensor {name:?}")))
    }

    /// Writes a safetensors file with the config JSON in `__metadata__`
    /// ([`CONFIG_METADATA_KEY`]), atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NetError> {
        self.save_as(path, Storage::F32)
    }

    /// [`CenetWeights::save`] with the tensors stored as `storage`.
    pub fn save_as(&self, path: impl AsRef<Path>, storage: Storage) -> Result<(), NetError> {
        let path = path.as_ref();
        let io = |e: String| NetError::Weights(format!("{}: {e}", path.display()));
        let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(n, (s, d))| {
                let b = match storage {
                    Storage::F32 => d.iter().flat_map(|v| v.to_le_bytes()).collect(),
                    Storage::Bf16 => d.iter().flat_map(|&v| to_bf16(v).to_le_bytes()).collect(),
                };
                (n.clone(), s.clone(), b)
            })
            .collect();
        let dtype = match storage {
            Storage::F32 => Dtype::F32,
            Storage::Bf16 => Dtype::BF16,
        };
        let mut views = Vec::new();
        for (n, s, b) in &bytes {
            let v = TensorView::new(dtype, s.clone(), b).map_err(|e| io(e.to_string()))?;
            views.push((n.clone(), v));
        }
        let meta = HashMap::from([(CONFIG_METADATA_KEY.to_string(), self.config.to_json())]);
        let out = safetensors::serialize(views, Some(meta)).map_err(|e| io(e.to_string()))?;
        // Atomically: a temporary file in the same folder, then a rename, so a reader never
        // sees a half-written file and a failed write leaves the old one intact.
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        std::fs::write(&tmp, out).map_err(|e| io(e.to_string()))?;
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            io(e.to_string())
        })
    }

    /// Loads a file written by [`CenetWeights::save`] (config from its metadata).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, NetError> {
        let path = path.as_ref();
        let bytes = read_bytes(path)?;
        Self::load_from_bytes(&bytes, path)
    }

    /// [`CenetWeights::load`] from the bytes of the file; `path` names it in errors.
    pub fn load_from_bytes(bytes: &[u8], path: impl AsRef<Path>) -> Result<Self, NetError> {
        let path = path.as_ref();
        let (meta, tensors) = parse_bytes(bytes, path)?;
        let json = meta.get(CONFIG_METADATA_KEY).ok_or_else(|| {
            NetError::Weights(format!(
                "{}: no {CONFIG_METADATA_KEY:?} in __metadata__",
                path.display()
            ))
        })?;
        let config = CenetConfig::from_json(json).map_err(|e| with_path(path, e))?;
        Self::from_tensors(&config, tensors, path)
    }

    /// Loads a file holding exactly the tensors of `config` (its metadata is ignored).
    pub fn load_with_config(
        path: impl AsRef<Path>,
        config: &CenetConfig,
    ) -> Result<Self, NetError> {
        let (_, tensors) = read_file(path.as_ref())?;
        Self::from_tensors(config, tensors, path.as_ref())
    }

    fn from_tensors(
        config: &CenetConfig,
        mut tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
        path: &Path,
    ) -> Result<Self, NetError> {
        config.validate().map_err(|e| with_path(path, e))?;
        let layout = Layout::new(config);
        let mut out = BTreeMap::new();
        for (name, shape, _) in layout.params(config.norm) {
            let (s, d) = tensors.remove(&name).ok_or_else(|| {
                NetError::Weights(format!("{}: missing tensor {name:?}", path.display()))
            })?;
            check_shape(path, &name, &s, &shape)?;
            check_finite(path, &name, &d)?;
            out.insert(name, (s, d));
        }
        if let Some(extra) = tensors.keys().find(|k| !k.ends_with("num_batches_tracked")) {
            return Err(NetError::Weights(format!(
                "{}: tensor {extra:?} is not part of the config",
                path.display()
            )));
        }
        Ok(Self {
            config: config.clone(),
            tensors: out,
        })
    }

    /// Replaces the encoder's tensors by those of a torchvision-named file (e.g. the pretrained
    /// MobileNetV2 `features`, or a ResNet state dict without `fc.*`). Every encoder tensor of
    /// the config must be present with its shape; `fc.*`, `classifier.*` and
    /// `*.num_batches_tracked` are ignored, any other extra tensor is an error. Returns the
    /// number of tensors loaded.
    pub fn load_encoder(&mut self, path: impl AsRef<Path>) -> Result<usize, NetError> {
        let path = path.as_ref();
        let (_, mut tensors) = read_file(path)?;
        let mut n = 0;
        for (name, (shape, data)) in self.tensors.iter_mut() {
            if name.starts_with("decoder.") || name.starts_with("head.") {
                continue;
            }
            let (s, d) = tensors.remove(name).ok_or_else(|| {
                NetError::Weights(format!("{}: missing tensor {name:?}", path.display()))
            })?;
            check_shape(path, name, &s, shape)?;
            check_finite(path, name, &d)?;
            *data = d;
            n += 1;
        }
        if let Some(extra) = tensors.keys().find(|k| {
            !(k.ends_with("num_batches_tracked")
                || k.starts_with("fc.")
                || k.starts_with("classifier."))
        }) {
            return Err(NetError::Weights(format!(
                "{}: tensor {extra:?} is not part of the {:?} encoder of the config",
                path.display(),
                self.config.encoder
            )));
        }
        Ok(n)
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        self.tensors.values().map(|(_, d)| d.len()).sum()
    }
}

fn check_shape(path: &Path, name: &str, got: &[usize], want: &[usize]) -> Result<(), NetError> {
    if got != want {
        return Err(NetError::Weights(format!(
            "{}: tensor {name:?} has shape {got:?}, the config needs {want:?}",
            path.display()
        )));
    }
    Ok(())
}

/// Puts the file name in front of a config error.
fn with_path(path: &Path, e: NetError) -> NetError {
    match e {
        NetError::Config(m) => NetError::Config(format!("{}: {m}", path.display())),
        other => other,
    }
}

/// Refuses NaN / infinite weights (they made every prediction empty: 0 poses, exit 0).
fn check_finite(path: &Path, name: &str, data: &[f32]) -> Result<(), NetError> {
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(NetError::Weights(format!(
            "{}: tensor {name:?} has a non-finite value {} at index {i}",
            path.display(),
            data[i]
        )));
    }
    Ok(())
}

type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

fn read_bytes(path: &Path) -> Result<Vec<u8>, NetError> {
    std::fs::read(path).map_err(|e| NetError::Weights(format!("{}: {e}", path.display())))
}

fn read_file(path: &Path) -> Result<(HashMap<String, String>, Tensors), NetError> {
    parse_bytes(&read_bytes(path)?, path)
}

fn parse_bytes(bytes: &[u8], path: &Path) -> Result<(HashMap<String, String>, Tensors), NetError> {
    let io = |e: String| NetError::Weights(format!("{}: {e}", path.display()));
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| io(e.to_string()))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| io(e.to_string()))?;
    let mut tensors = BTreeMap::new();
    for (name, view) in st.tensors() {
        let data = match view.dtype() {
            Dtype::F32 => view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
            Dtype::BF16 => view
                .data()
                .chunks_exact(2)
                .map(|b| from_bf16(u16::from_le_bytes([b[0], b[1]])))
                .collect(),
            _ if name.ends_with("num_batches_tracked") => continue,
            d => {
                return Err(io(format!(
                    "tensor {name:?} has dtype {d:?}, expected F32 or BF16"
                )))
            }
        };
        tensors.insert(name, (view.shape().to_vec(), data));
    }
    Ok((meta.metadata().clone().unwrap_or_default(), tensors))
}
