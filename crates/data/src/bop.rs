//! Typed BOP annotation files: `camera.json`, `scene_camera.json`, `scene_gt.json`,
//! `scene_gt_info.json`, `test_targets_bop19.json` — parsers (from a file or text) and
//! atomic writers producing the BOP keys.
//!
//! Conventions (BOP): rotations are 3x3 row-major, translations in mm, `x_cam = R x_model + t`;
//! boxes are `[x, y, width, height]` in pixels.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use serde_json::Value;

use crate::atomic::write_atomic;
use crate::error::DataError;
use crate::json::{join, parse_json, read_json, Ctx};

/// `camera.json` of a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraInfo {
    /// Principal point x (px).
    pub cx: f64,
    /// Principal point y (px).
    pub cy: f64,
    /// Depth PNG value × `depth_scale` = mm.
    pub depth_scale: f64,
    /// Focal length x (px).
    pub fx: f64,
    /// Focal length y (px).
    pub fy: f64,
    /// Image height (px).
    pub height: u32,
    /// Image width (px).
    pub width: u32,
}

impl CameraInfo {
    /// Row-major 3x3 intrinsic matrix.
    pub fn k(&self) -> [f64; 9] {
        [self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0]
    }
}

/// One image's entry of `scene_camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneCamera {
    /// Row-major 3x3 intrinsics.
    #[serde(rename = "cam_K")]
    pub cam_k: [f64; 9],
    /// Depth PNG value × `depth_scale` = mm.
    pub depth_scale: f64,
    /// Optional world-to-camera rotation (row-major).
    #[serde(rename = "cam_R_w2c", skip_serializing_if = "Option::is_none")]
    pub cam_r_w2c: Option<[f64; 9]>,
    /// Optional world-to-camera translation (mm).
    #[serde(rename = "cam_t_w2c", skip_serializing_if = "Option::is_none")]
    pub cam_t_w2c: Option<[f64; 3]>,
}

impl SceneCamera {
    /// `(fx, fy, cx, cy)` from `cam_K`.
    pub fn intrinsics(&self) -> (f64, f64, f64, f64) {
        (self.cam_k[0], self.cam_k[4], self.cam_k[2], self.cam_k[5])
    }
}

/// One annotated object instance of `scene_gt.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GtPose {
    /// Model-to-camera rotation, row-major.
    #[serde(rename = "cam_R_m2c")]
    pub cam_r_m2c: [f64; 9],
    /// Model-to-camera translation (mm).
    pub cam_t_m2c: [f64; 3],
    /// Object id.
    pub obj_id: u32,
}

/// One instance's entry of `scene_gt_info.json` (same order as in `scene_gt.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GtInfo {
    /// Box of the full projected object `[x, y, w, h]`.
    pub bbox_obj: [i32; 4],
    /// Box of the visible part `[x, y, w, h]` (BOP writes `[-1, -1, -1, -1]` if invisible).
    pub bbox_visib: [i32; 4],
    /// Pixels of the projected object.
    pub px_count_all: u64,
    /// Object pixels with valid depth.
    pub px_count_valid: u64,
    /// Visible object pixels.
    pub px_count_visib: u64,
    /// `px_count_visib / px_count_all`.
    pub visib_fract: f64,
}

/// One entry of `test_targets_bop19.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct TestTarget {
    /// Image id.
    pub im_id: u32,
    /// Number of instances of the object to estimate.
    pub inst_count: u32,
    /// Object id.
    pub obj_id: u32,
    /// Scene id.
    pub scene_id: u32,
}

/// `scene_camera.json`: image id → camera.
pub type SceneCameras = BTreeMap<u32, SceneCamera>;
/// `scene_gt.json`: image id → instances.
pub type SceneGt = BTreeMap<u32, Vec<GtPose>>;
/// `scene_gt_info.json`: image id → instance infos.
pub type SceneGtInfo = BTreeMap<u32, Vec<GtInfo>>;

fn positive(c: &Ctx, v: f64, key: &str) -> Result<f64, DataError> {
    if v > 0.0 && v.is_finite() {
        Ok(v)
    } else {
        Err(c.err(key, format!("must be positive, got {v}")))
    }
}

fn finite(c: &Ctx, v: f64, key: &str) -> Result<f64, DataError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(c.err(key, format!("must be finite, got {v}")))
    }
}

fn positive_u32(c: &Ctx, v: u32, key: &str) -> Result<u32, DataError> {
    if v > 0 {
        Ok(v)
    } else {
        Err(c.err(key, "must be positive, got 0"))
    }
}

fn fmt_values<T: std::fmt::Display>(v: &[T]) -> String {
    let s: Vec<String> = v.iter().map(|x| format!("{x}")).collect();
    format!("[{}]", s.join(", "))
}

/// Largest `|RᵀR − I|` entry a rotation read from a file may have. The LM-O ground truth
/// (and results files derived from it) has rotations up to 9.4e-3 from orthonormal, so the
/// bound sits above that; a scaled rotation such as `1.05 R` (1.1e-1) is far outside.
pub const ROTATION_TOLERANCE: f64 = 1.5e-2;

/// `(max |RᵀR − I| entry, det R)` of a row-major 3x3 matrix (NaN if any entry is NaN).
pub fn rotation_defect(r: &[f64; 9]) -> (f64, f64) {
    let mut worst = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let d: f64 = (0..3).map(|k| r[3 * k + i] * r[3 * k + j]).sum();
            let e = (d - if i == j { 1.0 } else { 0.0 }).abs();
            worst = if e.is_nan() || worst.is_nan() {
                f64::NAN
            } else {
                worst.max(e)
            };
        }
    }
    let det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6])
        + r[2] * (r[3] * r[7] - r[4] * r[6]);
    (worst, det)
}

/// Whether `r` (row-major) is a rotation within [`ROTATION_TOLERANCE`]: finite,
/// `max |RᵀR − I| < tol` and `det R > 0`.
pub fn is_rotation(r: &[f64; 9]) -> bool {
    let (defect, det) = rotation_defect(r);
    r.iter().all(|v| v.is_finite()) && defect < ROTATION_TOLERANCE && det > 0.0
}

fn rotation(c: &Ctx, r: [f64; 9], key: &str) -> Result<[f64; 9], DataError> {
    if is_rotation(&r) {
        return Ok(r);
    }
    let (defect, det) = rotation_defect(&r);
    Err(c.err(
        key,
        format!(
            "not a rotation matrix (max |RᵀR − I| = {defect:.3e}, det = {det:.6}): {}",
            fmt_values(&r)
        ),
    ))
}

fn finite_vec<const N: usize>(c: &Ctx, v: [f64; N], key: &str) -> Result<[f64; N], DataError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(v)
    } else {
        Err(c.err(key, format!("must be finite, got {}", fmt_values(&v))))
    }
}

/// Checks a row-major intrinsic matrix: finite, `fx > 0`, `fy > 0`, bottom row `[0, 0, 1]`,
/// `K[1][0] = 0`.
fn intrinsics(c: &Ctx, k: [f64; 9], key: &str) -> Result<[f64; 9], DataError> {
    let bad = |why: &str| {
        Err(c.err(
            key,
            format!("invalid camera matrix ({why}): {}", fmt_values(&k)),
        ))
    };
    if k.iter().any(|v| !v.is_finite()) {
        return bad("non-finite value");
    }
    if k[0] <= 0.0 {
        return bad(&format!("fx = K[0][0] = {} must be positive", k[0]));
    }
    if k[4] <= 0.0 {
        return bad(&format!("fy = K[1][1] = {} must be positive", k[4]));
    }
    if k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || (k[8] - 1.0).abs() > 1e-9 {
        return bad("expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]]");
    }
    Ok(k)
}

fn camera_from(v: &Value, c: &Ctx) -> Result<CameraInfo, DataError> {
    let m = c.object(v, "")?;
    let f = |name: &str| finite(c, c.f64(c.field(m, name, "")?, name)?, name);
    let u = |name: &str| positive_u32(c, c.u32(c.field(m, name, "")?, name)?, name);
    Ok(CameraInfo {
        cx: f("cx")?,
        cy: f("cy")?,
        depth_scale: positive(c, f("depth_scale")?, "depth_scale")?,
        fx: positive(c, f("fx")?, "fx")?,
        fy: positive(c, f("fy")?, "fy")?,
        height: u("height")?,
        width: u("width")?,
    })
}

/// Parses `camera.json` text.
pub fn parse_camera(text: &str, path: &Path) -> Result<CameraInfo, DataError> {
    camera_from(&parse_json(text, path)?, &Ctx { path })
}

/// Reads `camera.json`.
pub fn load_camera(path: &Path) -> Result<CameraInfo, DataError> {
    camera_from(&read_json(path)?, &Ctx { path })
}

/// Iterates a top-level object keyed by image id.
fn per_image<T>(
    v: &Value,
    c: &Ctx,
    mut f: impl FnMut(&Value, &str) -> Result<T, DataError>,
) -> Result<BTreeMap<u32, T>, DataError> {
    let m = c.object(v, "")?;
    let mut out = BTreeMap::new();
    for (k, e) in m {
        let id = c.id_key(k)?;
        out.insert(id, f(e, &format!("\"{k}\""))?);
    }
    Ok(out)
}

fn scene_camera_from(v: &Value, c: &Ctx) -> Result<SceneCameras, DataError> {
    per_image(v, c, |e, key| {
        let m = c.object(e, key)?;
        let opt9 = match m.get("cam_R_w2c") {
            Some(x) => {
                let k = join(key, "cam_R_w2c");
                Some(rotation(c, c.f64_array::<9>(x, &k)?, &k)?)
            }
            None => None,
        };
        let opt3 = match m.get("cam_t_w2c") {
            Some(x) => {
                let k = join(key, "cam_t_w2c");
                Some(finite_vec(c, c.f64_array::<3>(x, &k)?, &k)?)
            }
            None => None,
        };
        let ds_key = join(key, "depth_scale");
        let k_key = join(key, "cam_K");
        Ok(SceneCamera {
            cam_k: intrinsics(
                c,
                c.f64_array::<9>(c.field(m, "cam_K", key)?, &k_key)?,
                &k_key,
            )?,
            depth_scale: positive(c, c.f64(c.field(m, "depth_scale", key)?, &ds_key)?, &ds_key)?,
            cam_r_w2c: opt9,
            cam_t_w2c: opt3,
        })
    })
}

/// Parses `scene_camera.json` text.
pub fn parse_scene_camera(text: &str, path: &Path) -> Result<SceneCameras, DataError> {
    scene_camera_from(&parse_json(text, path)?, &Ctx { path })
}

/// Reads `scene_camera.json`.
pub fn load_scene_camera(path: &Path) -> Result<SceneCameras, DataError> {
    scene_camera_from(&read_json(path)?, &Ctx { path })
}

fn per_instance<T>(
    v: &Value,
    c: &Ctx,
    f: impl Fn(&serde_json::Map<String, Value>, &str) -> Result<T, DataError>,
) -> Result<BTreeMap<u32, Vec<T>>, DataError> {
    per_image(v, c, |e, key| {
        c.array(e, key)?
            .iter()
            .enumerate()
            .map(|(i, inst)| {
                let k = format!("{key}[{i}]");
                f(c.object(inst, &k)?, &k)
            })
            .collect()
    })
}

fn scene_gt_from(v: &Value, c: &Ctx) -> Result<SceneGt, DataError> {
    per_instance(v, c, |m, key| {
        let rk = join(key, "cam_R_m2c");
        let tk = join(key, "cam_t_m2c");
        Ok(GtPose {
            cam_r_m2c: rotation(
                c,
                c.f64_array::<9>(c.field(m, "cam_R_m2c", key)?, &rk)?,
                &rk,
            )?,
            cam_t_m2c: finite_vec(
                c,
                c.f64_array::<3>(c.field(m, "cam_t_m2c", key)?, &tk)?,
                &tk,
            )?,
            obj_id: c.u32(c.field(m, "obj_id", key)?, &join(key, "obj_id"))?,
        })
    })
}

/// Parses `scene_gt.json` text.
pub fn parse_scene_gt(text: &str, path: &Path) -> Result<SceneGt, DataError> {
    scene_gt_from(&parse_json(text, path)?, &Ctx { path })
}

/// Reads `scene_gt.json`.
pub fn load_scene_gt(path: &Path) -> Result<SceneGt, DataError> {
    scene_gt_from(&read_json(path)?, &Ctx { path })
}

/// A box `[x, y, w, h]` with `w, h >= 0`, or BOP's `[-1, -1, -1, -1]` (invisible).
fn gt_box(c: &Ctx, b: [i32; 4], key: &str) -> Result<[i32; 4], DataError> {
    if b == [-1; 4] || (b[2] >= 0 && b[3] >= 0) {
        Ok(b)
    } else {
        Err(c.err(
            key,
            format!(
                "box [x, y, w, h] must have a non-negative width and height (or be [-1, -1, -1, -1]), got {}",
                fmt_values(&b)
            ),
        ))
    }
}

fn scene_gt_info_from(v: &Value, c: &Ctx) -> Result<SceneGtInfo, DataError> {
    per_instance(v, c, |m, key| {
        let count = |name: &str| {
            c.int(c.field(m, name, key)?, &join(key, name), 0, i64::MAX)
                .map(|x| x as u64)
        };
        let bbox = |name: &str| {
            let k = join(key, name);
            gt_box(c, c.i32_array::<4>(c.field(m, name, key)?, &k)?, &k)
        };
        let vk = join(key, "visib_fract");
        let visib_fract = c.f64(c.field(m, "visib_fract", key)?, &vk)?;
        // Up to 1 % over 1 is tolerated: renderers that count the full silhouette in a pass of
        // its own (as dpod did before clamping) can count a few more visible pixels than it.
        if !(visib_fract.is_finite() && (0.0..=1.01).contains(&visib_fract)) {
            return Err(c.err(&vk, format!("must be in [0, 1], got {visib_fract}")));
        }
        Ok(GtInfo {
            bbox_obj: bbox("bbox_obj")?,
            bbox_visib: bbox("bbox_visib")?,
            px_count_all: count("px_count_all")?,
            px_count_valid: count("px_count_valid")?,
            px_count_visib: count("px_count_visib")?,
            visib_fract,
        })
    })
}

/// Parses `scene_gt_info.json` text.
pub fn parse_scene_gt_info(text: &str, path: &Path) -> Result<SceneGtInfo, DataError> {
    scene_gt_info_from(&parse_json(text, path)?, &Ctx { path })
}

/// Reads `scene_gt_info.json`.
pub fn load_scene_gt_info(path: &Path) -> Result<SceneGtInfo, DataError> {
    scene_gt_info_from(&read_json(path)?, &Ctx { path })
}

fn test_targets_from(v: &Value, c: &Ctx) -> Result<Vec<TestTarget>, DataError> {
    c.array(v, "")?
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let key = format!("[{i}]");
            let m = c.object(e, &key)?;
            let u = |name: &str| c.u32(c.field(m, name, &key)?, &join(&key, name));
            Ok(TestTarget {
                im_id: u("im_id")?,
                inst_count: u("inst_count")?,
                obj_id: u("obj_id")?,
                scene_id: u("scene_id")?,
            })
        })
        .collect()
}

/// Parses `test_targets_bop19.json` text.
pub fn parse_test_targets(text: &str, path: &Path) -> Result<Vec<TestTarget>, DataError> {
    test_targets_from(&parse_json(text, path)?, &Ctx { path })
}

/// Reads `test_targets_bop19.json`.
pub fn load_test_targets(path: &Path) -> Result<Vec<TestTarget>, DataError> {
    test_targets_from(&read_json(path)?, &Ctx { path })
}

/// Serialises any annotation value as pretty JSON (integer map keys become strings, in
/// numeric order). Non-finite floats become `null` (JSON has no NaN).
pub fn to_json_string<T: Serialize + ?Sized>(value: &T) -> String {
    let mut s = serde_json::to_string_pretty(value).unwrap_or_else(|_| "null".to_string());
    s.push('\n');
    s
}

fn write_json<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), DataError> {
    write_atomic(path, to_json_string(value).as_bytes())
}

/// Writes `camera.json` atomically.
pub fn write_camera(path: &Path, cam: &CameraInfo) -> Result<(), DataError> {
    write_json(path, cam)
}

/// Writes `scene_camera.json` atomically.
pub fn write_scene_camera(path: &Path, cams: &SceneCameras) -> Result<(), DataError> {
    write_json(path, cams)
}

/// Writes `scene_gt.json` atomically.
pub fn write_scene_gt(path: &Path, gt: &SceneGt) -> Result<(), DataError> {
    write_json(path, gt)
}

/// Writes `scene_gt_info.json` atomically.
pub fn write_scene_gt_info(path: &Path, info: &SceneGtInfo) -> Result<(), DataError> {
    write_json(path, info)
}

/// Writes `test_targets_bop19.json` atomically.
pub fn write_test_targets(path: &Path, targets: &[TestTarget]) -> Result<(), DataError> {
    write_json(path, targets)
}
