//! BOP `models_info.json`: per-object diameter, bounding box and symmetries.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde_json::{Map, Value};

use crate::mesh::Mesh;
use crate::util::write_atomic_mesh as write_atomic;

/// A continuous rotational symmetry: rotation about `axis` through `offset` (mm).
#[derive(Debug, Clone, PartialEq)]
pub struct ContinuousSymmetry {
    /// Rotation axis (model frame).
    pub axis: [f64; 3],
    /// A point on the axis (mm).
    pub offset: [f64; 3],
}

/// One object's entry of `models_info.json` (all lengths in mm).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelInfo {
    /// Largest distance between two model vertices.
    pub diameter: f64,
    /// Bounding-box minimum corner (`min_x`, `min_y`, `min_z`).
    pub min: [f64; 3],
    /// Bounding-box size (`size_x`, `size_y`, `size_z`).
    pub size: [f64; 3],
    /// Discrete symmetries as 4x4 row-major model-to-model transforms (translation in mm).
    pub symmetries_discrete: Vec<[f64; 16]>,
    /// Continuous symmetries.
    pub symmetries_continuous: Vec<ContinuousSymmetry>,
}

/// Errors of reading or writing `models_info.json`; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum ModelsInfoError {
    /// File could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Not valid JSON (includes line and column).
    #[error("{}: invalid JSON: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// Valid JSON but a key or field is missing or has the wrong type.
    #[error("{}: object {object}: {field}: {message}", path.display())]
    Field {
        /// The file.
        path: PathBuf,
        /// The object id key (as written in the file), or `-` for the top level.
        object: String,
        /// The field name.
        field: String,
        /// What is wrong.
        message: String,
    },
}

impl ModelInfo {
    /// The continuous symmetries as `(axis, offset)` pairs, the form
    /// `dpod_geometry::Symmetries::from_bop` takes.
    pub fn continuous_symmetry_pairs(&self) -> Vec<([f64; 3], [f64; 3])> {
        self.symmetries_continuous
            .iter()
            .map(|c| (c.axis, c.offset))
            .collect()
    }

    /// The NOCS frame of the paper (eq. 1-2): `(min, size)` of the bounding box, so that
    /// `nocs = (p - min) / size` lies in `[0, 1]^3`.
    pub fn nocs_min_size(&self) -> ([f64; 3], [f64; 3]) {
        (self.min, self.size)
    }

    /// Maps a model point (mm) to normalised object coordinates in `[0, 1]^3`
    /// (a zero-size axis maps to 0.5).
    pub fn to_nocs(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| {
            if self.size[k] > 0.0 {
                (p[k] - self.min[k]) / self.size[k]
            } else {
                0.5
            }
        })
    }

    /// Inverse of [`ModelInfo::to_nocs`].
    pub fn from_nocs(&self, c: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|k| self.min[k] + c[k] * self.size[k])
    }

    /// Bounding-box maximum corner.
    pub fn max(&self) -> [f64; 3] {
        std::array::from_fn(|k| self.min[k] + self.size[k])
    }

    /// Computes bounding box and exact diameter (max pairwise vertex distance) of a mesh;
    /// no symmetries. Uses branch-and-bound over vertices sorted by distance from the
    /// bounding-box centre (exact; typically far below O(n²)), parallel with rayon.
    pub fn from_mesh(mesh: &Mesh) -> ModelInfo {
        let (lo, hi) = mesh.bounding_box();
        let min = lo.map(f64::from);
        let size = std::array::from_fn(|k| f64::from(hi[k]) - f64::from(lo[k]));
        ModelInfo {
            diameter: diameter(&mesh.positions),
            min,
            size,
            symmetries_discrete: Vec::new(),
            symmetries_continuous: Vec::new(),
        }
    }
}

/// Exact largest pairwise distance between points (0 for fewer than two points).
pub fn diameter(points: &[[f32; 3]]) -> f64 {
    if points.len() < 2 {
        return 0.0;
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(f64::from(p[k]));
            hi[k] = hi[k].max(f64::from(p[k]));
        }
    }
    let c: [f64; 3] = std::array::from_fn(|k| 0.5 * (lo[k] + hi[k]));
    // (distance from centre, point), sorted descending.
    let mut pts: Vec<(f64, [f64; 3])> = points
        .iter()
        .map(|p| {
            let q = p.map(f64::from);
            let d = ((q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2)).sqrt();
            (d, q)
        })
        .collect();
    pts.sort_by(|a, b| b.0.total_cmp(&a.0));
    let d2 = |a: &[f64; 3], b: &[f64; 3]| {
        (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
    };
    // Lower bound from the farthest point and its farthest partner.
    let p0 = pts[0].1;
    let lb = pts.iter().map(|q| d2(&p0, &q.1)).fold(0.0, f64::max).sqrt();
    // Any pair (i, j) has |pi - pj| <= r_i + r_j, so pairs with r_i + r_j < best are skipped.
    let best = pts
        .par_iter()
        .enumerate()
        .map(|(i, (ri, pi))| {
            let mut best = lb;
            if 2.0 * ri < best {
                return best;
            }
            for (rj, pj) in &pts[i + 1..] {
                if ri + rj < best {
                    break;
                }
                let d = d2(pi, pj);
                if d > best * best {
                    best = d.sqrt();
                }
            }
            best
        })
        .reduce(|| lb, f64::max);
    best
}

fn field_err(
    path: &Path,
    object: &str,
    field: &str,
    message: impl Into<String>,
) -> ModelsInfoError {
    ModelsInfoError::Field {
        path: path.to_path_buf(),
        object: object.to_string(),
        field: field.to_string(),
        message: message.into(),
    }
}

fn num(v: &Value, path: &Path, obj: &str, field: &str) -> Result<f64, ModelsInfoError> {
    v.as_f64()
        .ok_or_else(|| field_err(path, obj, field, format!("expected a number, got {v}")))
}

fn num_array<const N: usize>(
    v: &Value,
    path: &Path,
    obj: &str,
    field: &str,
) -> Result<[f64; N], ModelsInfoError> {
    let a = v.as_array().ok_or_else(|| {
        field_err(
            path,
            obj,
            field,
            format!("expected an array of {N} numbers"),
        )
    })?;
    if a.len() != N {
        return Err(field_err(
            path,
            obj,
            field,
            format!("expected {N} numbers, got {}", a.len()),
        ));
    }
    let mut out = [0.0; N];
    for (o, x) in out.iter_mut().zip(a) {
        *o = num(x, path, obj, field)?;
    }
    Ok(out)
}

/// Parses `models_info.json` text; `path` names the file in errors.
pub fn parse_models_info(
    text: &str,
    path: &Path,
) -> Result<BTreeMap<u32, ModelInfo>, ModelsInfoError> {
    let root: Value = serde_json::from_str(text).map_err(|source| ModelsInfoError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    let obj = root.as_object().ok_or_else(|| {
        field_err(
            path,
            "-",
            "-",
            "top level must be an object keyed by object id",
        )
    })?;
    let mut out = BTreeMap::new();
    for (key, v) in obj {
        let id: u32 = key
            .trim()
            .parse()
            .map_err(|_| field_err(path, key, "-", "key is not an object id (unsigned integer)"))?;
        let m = v
            .as_object()
            .ok_or_else(|| field_err(path, key, "-", "entry must be an object"))?;
        let get = |f: &str| -> Result<f64, ModelsInfoError> {
            num(
                m.get(f).ok_or_else(|| field_err(path, key, f, "missing"))?,
                path,
                key,
                f,
            )
        };
        let diameter = get("diameter")?;
        let min = [get("min_x")?, get("min_y")?, get("min_z")?];
        let size = [get("size_x")?, get("size_y")?, get("size_z")?];
        let mut symmetries_discrete = Vec::new();
        if let Some(s) = m.get("symmetries_discrete") {
            let arr = s
                .as_array()
                .ok_or_else(|| field_err(path, key, "symmetries_discrete", "expected an array"))?;
            for (i, t) in arr.iter().enumerate() {
                symmetries_discrete.push(num_array::<16>(
                    t,
                    path,
                    key,
                    &format!("symmetries_discrete[{i}]"),
                )?);
            }
        }
        let mut symmetries_continuous = Vec::new();
        if let Some(s) = m.get("symmetries_continuous") {
            let arr = s.as_array().ok_or_else(|| {
                field_err(path, key, "symmetries_continuous", "expected an array")
            })?;
            for (i, t) in arr.iter().enumerate() {
                let f = format!("symmetries_continuous[{i}]");
                let axis = t
                    .get("axis")
                    .ok_or_else(|| field_err(path, key, &format!("{f}.axis"), "missing"))?;
                let offset = t
                    .get("offset")
                    .ok_or_else(|| field_err(path, key, &format!("{f}.offset"), "missing"))?;
                symmetries_continuous.push(ContinuousSymmetry {
                    axis: num_array::<3>(axis, path, key, &format!("{f}.axis"))?,
                    offset: num_array::<3>(offset, path, key, &format!("{f}.offset"))?,
                });
            }
        }
        let info = ModelInfo {
            diameter,
            min,
            size,
            symmetries_discrete,
            symmetries_continuous,
        };
        validate_info(&info, path, key)?;
        out.insert(id, info);
    }
    Ok(out)
}

/// Largest `|RᵀR − I|` entry a discrete symmetry's rotation part may have.
const ROTATION_TOLERANCE: f64 = 1e-3;

fn fmt_values(v: &[f64]) -> String {
    let s: Vec<String> = v.iter().map(|x| format!("{x}")).collect();
    format!("[{}]", s.join(", "))
}

/// `(max |RᵀR − I| entry, det R)` of a row-major 3x3 matrix.
fn rotation_defect(r: [f64; 9]) -> (f64, f64) {
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let d: f64 = (0..3).map(|k| r[3 * k + i] * r[3 * k + j]).sum();
            let e = (d - if i == j { 1.0 } else { 0.0 }).abs();
            worst = if e.is_nan() { f64::NAN } else { worst.max(e) };
        }
    }
    let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
        + r[2] * (r[3] * r[7] - r[4] * r[6]);
    (worst, det)
}

/// The checks of one parsed entry: a positive finite diameter, a finite box of non-negative
/// size, discrete symmetries whose rotation part is a rotation, continuous symmetries with a
/// finite non-zero axis and a finite offset.
fn validate_info(m: &ModelInfo, path: &Path, key: &str) -> Result<(), ModelsInfoError> {
    if !(m.diameter > 0.0 && m.diameter.is_finite()) {
        return Err(field_err(
            path,
            key,
            "diameter",
            format!("must be positive and finite, got {}", m.diameter),
        ));
    }
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        if !m.min[k].is_finite() {
            return Err(field_err(
                path,
                key,
                &format!("min_{axis}"),
                format!("must be finite, got {}", m.min[k]),
            ));
        }
        if !(m.size[k] >= 0.0 && m.size[k].is_finite()) {
            return Err(field_err(
                path,
                key,
                &format!("size_{axis}"),
                format!("must be non-negative and finite, got {}", m.size[k]),
            ));
        }
    }
    for (i, t) in m.symmetries_discrete.iter().enumerate() {
        let f = format!("symmetries_discrete[{i}]");
        if t.iter().any(|v| !v.is_finite()) {
            return Err(field_err(
                path,
                key,
                &f,
                format!("non-finite value in {}", fmt_values(t)),
            ));
        }
        let r = [t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10]];
        let (defect, det) = rotation_defect(r);
        if !(defect < ROTATION_TOLERANCE && det > 0.0) {
            return Err(field_err(
                path,
                key,
                &f,
                format!(
                    "the rotation part is not a rotation (max |RᵀR − I| = {defect:.3e}, \
                     det = {det:.6}): {}",
                    fmt_values(t)
                ),
            ));
        }
    }
    for (i, c) in m.symmetries_continuous.iter().enumerate() {
        let f = format!("symmetries_continuous[{i}]");
        let norm = (c.axis[0].powi(2) + c.axis[1].powi(2) + c.axis[2].powi(2)).sqrt();
        if !(norm > 1e-12 && norm.is_finite()) {
            return Err(field_err(
                path,
                key,
                &format!("{f}.axis"),
                format!(
                    "must be a finite non-zero vector, got {}",
                    fmt_values(&c.axis)
                ),
            ));
        }
        if c.offset.iter().any(|v| !v.is_finite()) {
            return Err(field_err(
                path,
                key,
                &format!("{f}.offset"),
                format!("must be finite, got {}", fmt_values(&c.offset)),
            ));
        }
    }
    Ok(())
}

/// Reads `models_info.json`.
pub fn load_models_info(path: &Path) -> Result<BTreeMap<u32, ModelInfo>, ModelsInfoError> {
    let text = std::fs::read_to_string(path).map_err(|source| ModelsInfoError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_models_info(&text, path)
}

fn jnum(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// Serialises to the BOP format (keys are id strings; empty symmetry lists are omitted).
/// Non-finite numbers are written as `null`.
pub fn models_info_to_string(infos: &BTreeMap<u32, ModelInfo>) -> String {
    let mut root = Map::new();
    for (id, m) in infos {
        let mut o = Map::new();
        o.insert("diameter".into(), jnum(m.diameter));
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            o.insert(format!("min_{axis}"), jnum(m.min[k]));
            o.insert(format!("size_{axis}"), jnum(m.size[k]));
        }
        if !m.symmetries_discrete.is_empty() {
            let v = m
                .symmetries_discrete
                .iter()
                .map(|t| Value::Array(t.iter().map(|&x| jnum(x)).collect()))
                .collect();
            o.insert("symmetries_discrete".into(), Value::Array(v));
        }
        if !m.symmetries_continuous.is_empty() {
            let v = m
                .symmetries_continuous
                .iter()
                .map(|s| {
                    let mut c = Map::new();
                    c.insert(
                        "axis".into(),
                        Value::Array(s.axis.iter().map(|&x| jnum(x)).collect()),
                    );
                    c.insert(
                        "offset".into(),
                        Value::Array(s.offset.iter().map(|&x| jnum(x)).collect()),
                    );
                    Value::Object(c)
                })
                .collect();
            o.insert("symmetries_continuous".into(), Value::Array(v));
        }
        root.insert(id.to_string(), Value::Object(o));
    }
    let mut s = serde_json::to_string_pretty(&Value::Object(root)).unwrap_or_default();
    s.push('\n');
    s
}

/// Writes `models_info.json` atomically.
pub fn write_models_info(
    path: &Path,
    infos: &BTreeMap<u32, ModelInfo>,
) -> Result<(), ModelsInfoError> {
    write_atomic(path, models_info_to_string(infos).as_bytes()).map_err(|e| match e {
        crate::MeshError::Io { path, source } => ModelsInfoError::Io { path, source },
        other => ModelsInfoError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other(other.to_string()),
        },
    })
}
