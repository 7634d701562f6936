//! Named f32 tensors in safetensors files (the `safetensors` crate does the parsing).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::{NnError, Result};

/// All tensors of one safetensors file, loaded into memory. f32 tensors are available through
/// [`TensorFile::get`]; tensors of other dtypes are listed but reading them is an error.
pub struct TensorFile {
    path: PathBuf,
    tensors: BTreeMap<String, Entry>,
}

/// Shape and data of one tensor (an error message for dtypes other than F32).
type Entry = (Vec<usize>, Result<Vec<f32>, String>);

impl TensorFile {
    /// Reads and parses `path`.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| NnError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Parses the bytes of a safetensors file; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let io = |message: String| NnError::Io {
            path: path.display().to_string(),
            message,
        };
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| io(format!("not a safetensors file: {e}")))?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let data = if view.dtype() == Dtype::F32 {
                Ok(view
                    .data()
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect())
            } else {
                Err(format!("dtype {:?}, expected F32", view.dtype()))
            };
            tensors.insert(name, (view.shape().to_vec(), data));
        }
        Ok(Self { path, tensors })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Tensor names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(String::as_str)
    }

    fn err(&self, name: &str, message: String) -> NnError {
        NnError::Tensor {
            path: self.path.display().to_string(),
            name: name.to_string(),
            message,
        }
    }

    /// The shape of `name`.
    pub fn shape(&self, name: &str) -> Result<&[usize]> {
        self.tensors
            .get(name)
            .map(|(s, _)| s.as_slice())
            .ok_or_else(|| self.err(name, "no such tensor".into()))
    }

    /// Shape and data (row-major) of the f32 tensor `name`.
    pub fn get(&self, name: &str) -> Result<(&[usize], &[f32])> {
        let (shape, data) = self
            .tensors
            .get(name)
            .ok_or_else(|| self.err(name, "no such tensor".into()))?;
        let data = data.as_ref().map_err(|m| self.err(name, m.clone()))?;
        Ok((shape, data))
    }

    /// Data of `name`, which must have shape `expected`.
    pub fn get_shaped(&self, name: &str, expected: &[usize]) -> Result<&[f32]> {
        let (shape, data) = self.get(name)?;
        if shape != expected {
            return Err(self.err(name, format!("shape {shape:?}, expected {expected:?}")));
        }
        Ok(data)
    }
}

/// Writes named f32 tensors `(name, shape, data)` to `path`.
pub fn save(path: impl AsRef<Path>, tensors: &[(&str, &[usize], &[f32])]) -> Result<()> {
    let path = path.as_ref();
    let io = |message: String| NnError::Io {
        path: path.display().to_string(),
        message,
    };
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, d)| d.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let mut views = Vec::new();
    for ((name, shape, data), b) in tensors.iter().zip(&bytes) {
        if shape.iter().product::<usize>() != data.len() {
            return Err(NnError::Tensor {
                path: path.display().to_string(),
                name: name.to_string(),
                message: format!("{} elements for shape {shape:?}", data.len()),
            });
        }
        let view = TensorView::new(Dtype::F32, shape.to_vec(), b).map_err(|e| io(e.to_string()))?;
        views.push((name.to_string(), view));
    }
    let out = safetensors::serialize(views, None).map_err(|e| io(e.to_string()))?;
    std::fs::write(path, out).map_err(|e| io(e.to_string()))
}
