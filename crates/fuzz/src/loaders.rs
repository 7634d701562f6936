//! Fuzz targets for the file formats and readers: PLY / OBJ / glTF meshes, `models_info.json`,
//! the BOP JSON files, the results CSV, safetensors and CENet weights.
//!
//! Every target parses the input from memory under a path in a folder that does not exist (so
//! a texture or material a mutated file names is never read from disk) and, when the input is
//! accepted, checks what the reader promises: meshes are valid (indices in range, finite
//! values, one attribute per vertex) and survive a write / read round trip; the BOP files hold
//! only the values their readers validate (rotations, camera matrices, boxes, positive
//! diameters) and survive a write / read round trip; results rows hold rotations; safetensors
//! tensors have as many values as their shape says. A broken check is a wrong answer.
use std::path::Path;
use std::sync::Arc;

use crate::{Target, Verdict};

/// The loader targets.
pub fn targets() -> Vec<Arc<dyn Target>> {
    vec![
        Arc::new(Ply),
        Arc::new(Obj),
        Arc::new(Gltf),
        Arc::new(ModelsInfo),
        Arc::new(SceneCameraT),
        Arc::new(CameraT),
        Arc::new(SceneGtT),
        Arc::new(SceneGtInfoT),
        Arc::new(TestTargetsT),
        Arc::new(ResultsCsv),
        Arc::new(Safetensors),
        Arc::new(CenetWeightsT),
    ]
}

/// A folder that does not exist: files named by a fuzzed input are never found.
const NOWHERE: &str = "/nonexistent-dpod-fuzz";

fn fuzz_path(name: &str) -> std::path::PathBuf {
    Path::new(NOWHERE).join(name)
}

/// `Ok(Rejected)` for an error, else runs `check` on the accepted value.
fn verdict<T, E: std::fmt::Display>(
    r: Result<T, E>,
    name: &str,
    check: impl FnOnce(T) -> Result<(), String>,
) -> Result<Verdict, String> {
    match r {
        Err(e) => {
            // Errors must name the file (issue 18): the input, or a file it refers to (every
            // one of them lies in the fuzz folder).
            let msg = e.to_string();
            if !msg.contains(name) && !msg.contains(NOWHERE) {
                return Err(format!("error does not name the file {name:?}: {msg}"));
            }
            Ok(Verdict::Rejected)
        }
        Ok(v) => check(v).map(|()| Verdict::Accepted),
    }
}

/// Like [`verdict`] but for `anyhow` errors (the file name may be in any context layer).
fn verdict_anyhow<T>(
    r: anyhow::Result<T>,
    name: &str,
    check: impl FnOnce(T) -> Result<(), String>,
) -> Result<Verdict, String> {
    match r {
        Err(e) => {
            let msg = format!("{e:#}");
            if !msg.contains(name) && !msg.contains(NOWHERE) {
                return Err(format!("error does not name the file {name:?}: {msg}"));
            }
            Ok(Verdict::Rejected)
        }
        Ok(v) => check(v).map(|()| Verdict::Accepted),
    }
}

// ---------------------------------------------------------------------------------------------
// Meshes

fn cube() -> dpod_mesh::Mesh {
    let mut positions = Vec::new();
    let mut normals = Vec::new();
    let mut colors = Vec::new();
    let mut uvs = Vec::new();
    for i in 0..8 {
        let p = [
            (i & 1) as f32 * 10.0 - 5.0,
            ((i >> 1) & 1) as f32 * 10.0 - 5.0,
            ((i >> 2) & 1) as f32 * 10.0 - 5.0,
        ];
        let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        positions.push(p);
        normals.push(p.map(|v| v / n));
        colors.push([(i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32]);
        uvs.push([(i & 1) as f32, ((i >> 1) & 1) as f32]);
    }
    let triangles = vec![
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    dpod_mesh::Mesh {
        positions,
        normals: Some(normals),
        colors: Some(colors),
        uvs: Some(uvs),
        texture: None,
        triangles,
    }
}

/// The checks of an accepted mesh: [`dpod_mesh::Mesh::validate`] and that writing it as binary
/// PLY and reading it back gives the same positions, normals, uvs and triangles.
fn check_mesh(m: &dpod_mesh::Mesh) -> Result<(), String> {
    m.validate()
        .map_err(|e| format!("accepted an invalid mesh: {e}"))?;
    if m.texture.is_some() {
        return Err("a texture was loaded from a folder that does not exist".into());
    }
    let bytes = dpod_mesh::ply_binary_bytes(m, None);
    let back = dpod_mesh::load_ply_from_bytes(&bytes, &fuzz_path("round_trip.ply"))
        .map_err(|e| format!("the accepted mesh does not read back from PLY: {e}"))?;
    if back.positions != m.positions
        || back.triangles != m.triangles
        || back.normals != m.normals
        || back.uvs != m.uvs
    {
        return Err("the accepted mesh changes in a PLY write / read round trip".into());
    }
    Ok(())
}

struct Ply;

const PLY_HAND: &str = "ply\nformat ascii 1.0\ncomment a quad with an extra element\n\
element vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\n\
element face 1\nproperty list uchar int vertex_indices\n\
element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n\
0 0 0 255 0 0\n1 0 0 0 255 0\n1 1 0 0 0 255\n0 1 0 255 255 255\n4 0 1 2 3\n0 1\n";

const PLY_TEXCOORD: &str = "ply\nformat ascii 1.0\nelement vertex 3\nproperty double x\n\
property double y\nproperty double z\nproperty float nx\nproperty float ny\nproperty float nz\n\
element face 1\nproperty list uchar uint vertex_indices\nproperty list uchar float texcoord\n\
end_header\n0 0 0 0 0 1\n1 0 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2 6 0 0 1 0 0 1\n";

impl Target for Ply {
    fn name(&self) -> &'static str {
        "ply"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        let m = cube();
        let mut plain = m.clone();
        plain.normals = None;
        plain.colors = None;
        plain.uvs = None;
        let mut be = dpod_mesh::ply_binary_bytes(&plain, None);
        // The same cube as big-endian: swap every 4-byte value of the body.
        let text = String::from_utf8_lossy(&be).into_owned();
        if let Some(h) = text.find("end_header\n") {
            let start = h + "end_header\n".len();
            let head = text[..start].replace("binary_little_endian", "binary_big_endian");
            let mut body = be[start..].to_vec();
            // Vertices: 8 x 3 floats; faces: 1 count byte + 3 ints each.
            for c in body[..8 * 12].chunks_exact_mut(4) {
                c.reverse();
            }
            for f in body[8 * 12..].chunks_exact_mut(13) {
                for c in f[1..].chunks_exact_mut(4) {
                    c.reverse();
                }
            }
            let mut out = head.into_bytes();
            out.extend_from_slice(&body);
            be = out;
        }
        vec![
            dpod_mesh::ply_ascii_string(&m, None).into_bytes(),
            dpod_mesh::ply_binary_bytes(&m, None),
            dpod_mesh::ply_binary_bytes(&plain, None),
            be,
            PLY_HAND.as_bytes().to_vec(),
            PLY_TEXCOORD.as_bytes().to_vec(),
        ]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        let p = fuzz_path("fuzz.ply");
        verdict(dpod_mesh::load_ply_from_bytes(input, &p), "fuzz.ply", |m| {
            check_mesh(&m)
        })
    }
}

struct Obj;

const OBJ_CUBE: &str = "# a cube\nmtllib cube.mtl\no cube\n\
v -5 -5 -5 1 0 0\nv 5 -5 -5 0 1 0\nv -5 5 -5 0 0 1\nv 5 5 -5 1 1 0\n\
v -5 -5 5 1 0 1\nv 5 -5 5 0 1 1\nv -5 5 5 1 1 1\nv 5 5 5 0 0 0\n\
vt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nvn 0 0 -1\nvn 0 0 1\nvn 1 0 0\n\
usemtl red\ns off\n\
f 1/1/1 3/3/1 4/4/1 2/2/1\nf 5/1/2 6/2/2 8/4/2 7/3/2\n\
f 2/1/3 4/2/3 8/4/3 6/3/3\nf -8/1/1 -7/2/1 -3/4/1 -4/3/1\n\
f 3//1 7//1 8//1\nf 1 2 5\ng rest\nl 1 2\n";

const OBJ_PLAIN: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1.5e2\nf 1 2 3\nf 1 3 4\nf -1 -2 -3\n";

impl Target for Obj {
    fn name(&self) -> &'static str {
        "obj"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![OBJ_CUBE.as_bytes().to_vec(), OBJ_PLAIN.as_bytes().to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        let p = fuzz_path("fuzz.obj");
        verdict(dpod_mesh::load_obj_from_bytes(input, &p), "fuzz.obj", |m| {
            check_mesh(&m)
        })
    }
}

struct Gltf;

fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::new();
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(A[(n >> (18 - 6 * k)) as usize & 63] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// A two-triangle quad: positions, normals, uvs (f32) and u16 indices in one buffer.
fn gltf_buffer() -> Vec<u8> {
    let mut b = Vec::new();
    let pos = [
        [0.0f32, 0.0, 0.0],
        [0.1, 0.0, 0.0],
        [0.1, 0.1, 0.0],
        [0.0, 0.1, 0.0],
    ];
    for p in pos {
        p.iter().for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
    }
    for _ in 0..4 {
        [0.0f32, 0.0, 1.0]
            .iter()
            .for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
    }
    for uv in [[0.0f32, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]] {
        uv.iter()
            .for_each(|v| b.extend_from_slice(&v.to_le_bytes()));
    }
    for i in [0u16, 1, 2, 0, 2, 3] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    b
}

fn gltf_json(uri: Option<&str>, buffer_len: usize) -> String {
    let uri = uri.map_or(String::new(), |u| format!(r#""uri":"{u}","#));
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
"nodes":[{{"children":[1],"scale":[1,1,-1]}},{{"mesh":0,"translation":[0.01,0,0.5],"rotation":[0,0,0.3826834,0.9238795]}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"NORMAL":1,"TEXCOORD_0":2}},"indices":3,"mode":4}}]}}],
"buffers":[{{{uri}"byteLength":{buffer_len}}}],
"bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":48}},{{"buffer":0,"byteOffset":48,"byteLength":48}},
{{"buffer":0,"byteOffset":96,"byteLength":32}},{{"buffer":0,"byteOffset":128,"byteLength":12}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3","min":[0,0,0],"max":[0.1,0.1,0]}},
{{"bufferView":1,"componentType":5126,"count":4,"type":"VEC3"}},
{{"bufferView":2,"componentType":5126,"count":4,"type":"VEC2"}},
{{"bufferView":3,"componentType":5123,"count":6,"type":"SCALAR"}}]}}"#
    )
}

fn glb(json: &str, bin: &[u8]) -> Vec<u8> {
    let mut j = json.as_bytes().to_vec();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + 8 + b.len();
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    out
}

impl Target for Gltf {
    fn name(&self) -> &'static str {
        "gltf"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        let buf = gltf_buffer();
        let uri = format!("data:application/octet-stream;base64,{}", base64(&buf));
        let strip = r#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":0},"mode":5}]}],
"buffers":[{"byteLength":48}],"bufferViews":[{"buffer":0,"byteLength":48}],
"accessors":[{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3","min":[0,0,0],"max":[0.1,0.1,0]}]}"#;
        vec![
            gltf_json(Some(&uri), buf.len()).into_bytes(),
            glb(&gltf_json(None, buf.len()), &buf),
            glb(strip, &buf[..48]),
        ]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        let p = fuzz_path("fuzz.glb");
        let r = dpod_mesh::load_gltf_from_bytes(input, &p);
        // The loader turns a panic of the `gltf` crate into an error; for the fuzzer it is a
        // failure to look at (a check the loader should make before calling it).
        if let Err(e) = &r {
            if e.to_string().contains("the glTF importer failed") {
                return Err(format!("the gltf crate panicked: {e}"));
            }
        }
        verdict(r, "fuzz.glb", |m| {
            if m.triangles.is_empty() {
                return Err("accepted a glTF without triangles".into());
            }
            check_mesh(&m)
        })
    }
}

// ---------------------------------------------------------------------------------------------
// models_info.json

struct ModelsInfo;

const MODELS_INFO: &str = r#"{
  "1": {"diameter": 102.099, "min_x": -37.9343, "min_y": -38.7996, "min_z": -45.8845,
        "size_x": 75.8686, "size_y": 77.5992, "size_z": 91.769},
  "10": {"diameter": 164.628, "min_x": -50.3958, "min_y": -90.8979, "min_z": -96.867,
         "size_x": 100.792, "size_y": 181.796, "size_z": 193.734,
         "symmetries_discrete": [[-0.999964, -0.00333777, -0.0077452, 0.232611, 0.00321462,
            -0.999869, 0.0158593, 0.694388, -0.00779712, 0.0158338, 0.999844, -0.0792063,
            0, 0, 0, 1]]},
  "11": {"diameter": 175.889, "min_x": -36.0, "min_y": -77.5, "min_z": -85.0,
         "size_x": 72.0, "size_y": 155.0, "size_z": 170.0,
         "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}
}"#;

fn check_info(id: u32, m: &dpod_mesh::ModelInfo) -> Result<(), String> {
    let bad = |what: String| Err(format!("object {id}: accepted {what}"));
    if !(m.diameter > 0.0 && m.diameter.is_finite()) {
        return bad(format!("diameter {}", m.diameter));
    }
    if m.min.iter().any(|v| !v.is_finite()) {
        return bad(format!("min {:?}", m.min));
    }
    if m.size.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
        return bad(format!("size {:?}", m.size));
    }
    for t in &m.symmetries_discrete {
        let r = [t[0], t[1], t[2], t[4], t[5], t[6], t[8], t[9], t[10]];
        if !dpod_data::is_rotation(&r) || t.iter().any(|v| !v.is_finite()) {
            return bad(format!("discrete symmetry {t:?}"));
        }
    }
    for c in &m.symmetries_continuous {
        let n = c.axis.iter().map(|v| v * v).sum::<f64>();
        if !(n > 0.0 && n.is_finite()) || c.offset.iter().any(|v| !v.is_finite()) {
            return bad(format!("continuous symmetry {c:?}"));
        }
    }
    Ok(())
}

impl Target for ModelsInfo {
    fn name(&self) -> &'static str {
        "models_info"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![MODELS_INFO.as_bytes().to_vec(), b"{}".to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        let Ok(text) = std::str::from_utf8(input) else {
            return Ok(Verdict::Rejected);
        };
        let p = fuzz_path("models_info.json");
        verdict(
            dpod_mesh::parse_models_info(text, &p),
            "models_info.json",
            |infos| {
                for (id, m) in &infos {
                    check_info(*id, m)?;
                }
                let back =
                    dpod_mesh::parse_models_info(&dpod_mesh::models_info_to_string(&infos), &p)
                        .map_err(|e| format!("the accepted file does not read back: {e}"))?;
                let as_json = |m: &std::collections::BTreeMap<u32, dpod_mesh::ModelInfo>| {
                    serde_json::from_str::<serde_json::Value>(&dpod_mesh::models_info_to_string(m))
                        .ok()
                };
                let same = match (as_json(&back), as_json(&infos)) {
                    (Some(a), Some(b)) => json_close(&a, &b),
                    _ => false,
                };
                if !same || back.len() != infos.len() {
                    return Err("models_info changes in a write / read round trip".into());
                }
                Ok(())
            },
        )
    }
}

// ---------------------------------------------------------------------------------------------
// BOP annotation files

/// Parses `input` with `parse`, checks accepted values with `check`, and that
/// `to_json_string` → `parse` gives them back.
fn bop_target<T: PartialEq + serde::Serialize>(
    input: &[u8],
    name: &str,
    parse: impl Fn(&str, &Path) -> Result<T, dpod_data::DataError>,
    check: impl FnOnce(&T) -> Result<(), String>,
) -> Result<Verdict, String> {
    let Ok(text) = std::str::from_utf8(input) else {
        return Ok(Verdict::Rejected);
    };
    let p = fuzz_path(name);
    verdict(parse(text, &p), name, |v| {
        check(&v)?;
        let back = parse(&dpod_data::to_json_string(&v), &p)
            .map_err(|e| format!("the accepted file does not read back: {e}"))?;
        if !same_json(&back, &v) {
            return Err(format!("{name} changes in a write / read round trip"));
        }
        Ok(())
    })
}

/// Whether two JSON values are equal up to a relative 1e-12 in numbers: serde_json (without
/// its `float_roundtrip` feature) may read a long decimal one unit in the last place away from
/// the nearest double, so a write / read round trip is exact only up to that.
fn json_close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => match (x.as_f64(), y.as_f64()) {
            (Some(x), Some(y)) => x == y || (x - y).abs() <= 1e-12 * x.abs().max(y.abs()),
            _ => x == y,
        },
        (V::Array(x), V::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(a, b)| json_close(a, b))
        }
        (V::Object(x), V::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .zip(y)
                    .all(|((ka, a), (kb, b))| ka == kb && json_close(a, b))
        }
        _ => a == b,
    }
}

fn same_json<T: serde::Serialize>(a: &T, b: &T) -> bool {
    match (serde_json::to_value(a), serde_json::to_value(b)) {
        (Ok(a), Ok(b)) => json_close(&a, &b),
        _ => false,
    }
}

fn check_k(k: &[f64; 9]) -> Result<(), String> {
    let ok = k.iter().all(|v| v.is_finite())
        && k[0] > 0.0
        && k[4] > 0.0
        && k[3] == 0.0
        && k[6] == 0.0
        && k[7] == 0.0
        && k[8] == 1.0;
    if ok {
        Ok(())
    } else {
        Err(format!("accepted the camera matrix {k:?}"))
    }
}

fn check_rt(r: &[f64; 9], t: &[f64; 3]) -> Result<(), String> {
    if !dpod_data::is_rotation(r) {
        return Err(format!("accepted the rotation {r:?}"));
    }
    if t.iter().any(|v| !v.is_finite()) {
        return Err(format!("accepted the translation {t:?}"));
    }
    Ok(())
}

fn positive(v: f64, what: &str) -> Result<(), String> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(format!("accepted {what} {v}"))
    }
}

struct SceneCameraT;

const SCENE_CAMERA: &str = r#"{
  "3": {"cam_K": [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0],
        "depth_scale": 0.1, "elev": 45, "mode": 0},
  "7": {"cam_K": [1075.65, 0, 641.068, 0, 1073.9, 507.217, 0, 0, 1], "depth_scale": 1.0,
        "cam_R_w2c": [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        "cam_t_w2c": [10.5, -3.25, 800.0]}
}"#;

impl Target for SceneCameraT {
    fn name(&self) -> &'static str {
        "scene_camera"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![SCENE_CAMERA.as_bytes().to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        bop_target(
            input,
            "scene_camera.json",
            dpod_data::parse_scene_camera,
            |cams| {
                for c in cams.values() {
                    check_k(&c.cam_k)?;
                    positive(c.depth_scale, "depth_scale")?;
                    check_rt(
                        &c.cam_r_w2c
                            .unwrap_or([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
                        &c.cam_t_w2c.unwrap_or_default(),
                    )?;
                }
                Ok(())
            },
        )
    }
}

struct CameraT;

const CAMERA: &str = r#"{"cx": 325.2611, "cy": 242.04899, "depth_scale": 1.0, "fx": 572.4114,
"fy": 573.57043, "height": 480, "width": 640}"#;

impl Target for CameraT {
    fn name(&self) -> &'static str {
        "camera"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![CAMERA.as_bytes().to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        bop_target(input, "camera.json", dpod_data::parse_camera, |c| {
            check_k(&c.k())?;
            positive(c.depth_scale, "depth_scale")?;
            if c.width == 0 || c.height == 0 {
                return Err(format!("accepted a {}x{} image", c.width, c.height));
            }
            Ok(())
        })
    }
}

struct SceneGtT;

const SCENE_GT: &str = r#"{
  "3": [{"cam_R_m2c": [0.0963063, 0.99404401, 0.0510079, 0.57332098, -0.0135081, -0.81922001,
         -0.81365103, 0.10814, -0.57120699], "cam_t_m2c": [-105.3577515, -117.52119142,
         1014.8770132], "obj_id": 1},
        {"cam_R_m2c": [1, 0, 0, 0, -1, 0, 0, 0, -1], "cam_t_m2c": [0, 0, 500], "obj_id": 5}],
  "4": []
}"#;

impl Target for SceneGtT {
    fn name(&self) -> &'static str {
        "scene_gt"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![SCENE_GT.as_bytes().to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        bop_target(input, "scene_gt.json", dpod_data::parse_scene_gt, |gt| {
            for g in gt.values().flatten() {
                check_rt(&g.cam_r_m2c, &g.cam_t_m2c)?;
            }
            Ok(())
        })
    }
}

struct SceneGtInfoT;

const SCENE_GT_INFO: &str = r#"{
  "3": [{"bbox_obj": [388, 164, 34, 45], "bbox_visib": [-1, -1, -1, -1], "px_count_all": 1127,
         "px_count_valid": 1105, "px_count_visib": 0, "visib_fract": 0.0},
        {"bbox_obj": [0, 0, 640, 480], "bbox_visib": [1, 2, 3, 4], "px_count_all": 4330,
         "px_count_valid": 4283, "px_count_visib": 4165, "visib_fract": 0.9618937644341802}]
}"#;

fn check_box(b: &[i32; 4]) -> Result<(), String> {
    if *b == [-1; 4] || (b[2] >= 0 && b[3] >= 0) {
        Ok(())
    } else {
        Err(format!("accepted the box {b:?}"))
    }
}

impl Target for SceneGtInfoT {
    fn name(&self) -> &'static str {
        "scene_gt_info"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![SCENE_GT_INFO.as_bytes().to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        bop_target(
            input,
            "scene_gt_info.json",
            dpod_data::parse_scene_gt_info,
            |info| {
                for i in info.values().flatten() {
                    check_box(&i.bbox_obj)?;
                    check_box(&i.bbox_visib)?;
                    if !(i.visib_fract.is_finite() && i.visib_fract >= 0.0 && i.visib_fract <= 1.01)
                    {
                        return Err(format!("accepted visib_fract {}", i.visib_fract));
                    }
                }
                Ok(())
            },
        )
    }
}

struct TestTargetsT;

const TEST_TARGETS: &str = r#"[{"im_id": 3, "inst_count": 1, "obj_id": 1, "scene_id": 2},
{"im_id": 3, "inst_count": 2, "obj_id": 5, "scene_id": 2},
{"im_id": 7.0, "inst_count": 1, "obj_id": 12, "scene_id": 48}]"#;

impl Target for TestTargetsT {
    fn name(&self) -> &'static str {
        "test_targets"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![TEST_TARGETS.as_bytes().to_vec(), b"[]".to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        bop_target(
            input,
            "test_targets_bop19.json",
            dpod_data::parse_test_targets,
            |_| Ok(()),
        )
    }
}

// ---------------------------------------------------------------------------------------------
// Results CSV

struct ResultsCsv;

const RESULTS: &str = "scene_id,im_id,obj_id,score,R,t,time\n\
2,3,1,0.93,0.0963063 0.99404401 0.0510079 0.57332098 -0.0135081 -0.81922001 -0.81365103 0.10814 -0.57120699,-105.35 -117.52 1014.87,0.25\n\
2,3,5,0.5,1 0 0 0 -1 0 0 0 -1,0 0 500,-1\n\n\
48,1,12,1e-3,0 -1 0 1 0 0 0 0 1,10.5 -3.25 800\n";

impl Target for ResultsCsv {
    fn name(&self) -> &'static str {
        "results_csv"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![RESULTS.as_bytes().to_vec()]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        let Ok(text) = std::str::from_utf8(input) else {
            return Ok(Verdict::Rejected);
        };
        let p = fuzz_path("results.csv");
        verdict_anyhow(dpod_eval::parse_results(text, &p), "results.csv", |ests| {
            if ests.is_empty() {
                return Err("accepted a results file without rows".into());
            }
            for e in &ests {
                check_rt(&e.r, &e.t)?;
                if !e.score.is_finite() || !e.time.is_finite() {
                    return Err(format!("accepted score {} time {}", e.score, e.time));
                }
            }
            let back = dpod_eval::parse_results(&dpod_eval::results_csv::to_csv_string(&ests), &p)
                .map_err(|e| format!("the accepted file does not read back: {e:#}"))?;
            if back != ests {
                return Err("results change in a write / read round trip".into());
            }
            Ok(())
        })
    }
}

// ---------------------------------------------------------------------------------------------
// safetensors

/// A safetensors file from `(name, dtype, shape, data)` and optional metadata.
fn safetensors_bytes(
    tensors: &[(&str, &str, Vec<usize>, Vec<u8>)],
    metadata: &[(&str, &str)],
) -> Vec<u8> {
    let mut header = String::from("{");
    let mut data = Vec::new();
    let esc = |s: &str| s.replace('\\', "\\\\").replace('"', "\\\"");
    if !metadata.is_empty() {
        let m: Vec<String> = metadata
            .iter()
            .map(|(k, v)| format!("\"{}\":\"{}\"", esc(k), esc(v)))
            .collect();
        header += &format!("\"__metadata__\":{{{}}}", m.join(","));
    }
    for (i, (name, dtype, shape, bytes)) in tensors.iter().enumerate() {
        if i > 0 || !metadata.is_empty() {
            header.push(',');
        }
        let shape: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
        header += &format!(
            "\"{name}\":{{\"dtype\":\"{dtype}\",\"shape\":[{}],\"data_offsets\":[{},{}]}}",
            shape.join(","),
            data.len(),
            data.len() + bytes.len()
        );
        data.extend_from_slice(bytes);
    }
    header.push('}');
    while !header.len().is_multiple_of(8) {
        header.push(' ');
    }
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&data);
    out
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

struct Safetensors;

impl Target for Safetensors {
    fn name(&self) -> &'static str {
        "safetensors"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![
            safetensors_bytes(
                &[
                    (
                        "conv.weight",
                        "F32",
                        vec![2, 3],
                        f32_bytes(&[1.0, -2.0, 0.5, 0.0, 3.25, -1e-3]),
                    ),
                    ("conv.bias", "F32", vec![2], f32_bytes(&[0.1, 0.2])),
                ],
                &[],
            ),
            safetensors_bytes(
                &[
                    ("a", "F32", vec![], f32_bytes(&[7.0])),
                    ("b", "BF16", vec![2], vec![0x80, 0x3f, 0x00, 0x40]),
                    ("n", "I64", vec![1], 5i64.to_le_bytes().to_vec()),
                    ("z", "F32", vec![0, 4], Vec::new()),
                ],
                &[("format", "pt")],
            ),
        ]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        let p = fuzz_path("fuzz.safetensors");
        verdict(
            dpod_nn::io::TensorFile::from_bytes(input, &p),
            "fuzz.safetensors",
            |f| {
                let names: Vec<String> = f.names().map(str::to_string).collect();
                for name in &names {
                    let shape = f.shape(name).map_err(|e| e.to_string())?.to_vec();
                    let Ok((s, data)) = f.get(name) else {
                        continue;
                    };
                    let n = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
                    if s != shape.as_slice() || n != Some(data.len()) {
                        return Err(format!(
                            "tensor {name:?} of shape {shape:?} has {} values",
                            data.len()
                        ));
                    }
                    if f.get_shaped(name, &shape).is_err() {
                        return Err(format!("tensor {name:?}: get_shaped refuses its own shape"));
                    }
                }
                Ok(())
            },
        )
    }
}

// ---------------------------------------------------------------------------------------------
// CENet weights

struct CenetWeightsT;

impl Target for CenetWeightsT {
    fn name(&self) -> &'static str {
        "cenet_weights"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        // A whole network is too big for a seed: a valid config with a few tensors (refused
        // as incomplete, but the config and tensor checks run), and a broken config.
        let cfg =
            dpod_cenet::CenetConfig::small(dpod_cenet::EncoderKind::MobilenetV2, 0.25, 64, 16);
        let json = cfg.to_json();
        let w = dpod_cenet::CenetWeights::init(&cfg, 1, dpod_cenet::InitMode::Kaiming).ok();
        let mut tensors = Vec::new();
        if let Some(w) = &w {
            for (name, (shape, data)) in w
                .tensors
                .iter()
                .filter(|(_, (_, d))| d.len() <= 256)
                .take(6)
            {
                tensors.push((name.as_str(), "F32", shape.clone(), f32_bytes(data)));
            }
        }
        vec![
            safetensors_bytes(&tensors, &[(dpod_cenet::CONFIG_METADATA_KEY, &json)]),
            safetensors_bytes(
                &[(
                    "features.0.0.weight",
                    "F32",
                    vec![1],
                    f32_bytes(&[f32::NAN]),
                )],
                &[(dpod_cenet::CONFIG_METADATA_KEY, "{\"encoder\": 3}")],
            ),
        ]
    }
    fn run(&self, input: &[u8]) -> Result<Verdict, String> {
        let p = fuzz_path("cenet.safetensors");
        verdict(
            dpod_cenet::CenetWeights::load_from_bytes(input, &p),
            "cenet.safetensors",
            |w| {
                for (name, (shape, data)) in &w.tensors {
                    if data.iter().any(|v| !v.is_finite()) {
                        return Err(format!("accepted non-finite values in {name:?}"));
                    }
                    if shape.iter().product::<usize>() != data.len() {
                        return Err(format!(
                            "tensor {name:?} of shape {shape:?} has {} values",
                            data.len()
                        ));
                    }
                }
                Ok(())
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_are_accepted_where_they_should_be() {
        for t in targets() {
            let seeds = t.seeds();
            assert!(!seeds.is_empty(), "{}: no seeds", t.name());
            for (i, s) in seeds.iter().enumerate() {
                assert!(s.len() < 50_000, "{} seed {i}: {} bytes", t.name(), s.len());
                let v = t
                    .run(s)
                    .unwrap_or_else(|e| panic!("{} seed {i}: {e}", t.name()));
                if t.name() != "cenet_weights" {
                    assert_eq!(v, Verdict::Accepted, "{} seed {i} is refused", t.name());
                }
            }
        }
    }

    #[test]
    fn base64_encodes() {
        assert_eq!(base64(b"Man"), "TWFu");
        assert_eq!(base64(b"Ma"), "TWE=");
        assert_eq!(base64(b"M"), "TQ==");
    }
}
