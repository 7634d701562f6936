//! Triangle meshes for dpod: loaders for BOP PLY (ASCII / binary), Wavefront OBJ and
//! glTF/GLB, a PLY writer, and BOP `models_info.json` (diameter, bounding box = NOCS frame,
//! symmetries).
//!
//! Units are millimetres throughout (glTF metres are converted on load). See [`Mesh`] for
//! the UV convention.

mod error;
mod gltf_load;
mod mesh;
mod models_info;
mod obj;
mod ply;
pub mod primitives;
mod simplify;
mod util;

use std::path::Path;

pub use error::{MeshError, ValidationError};
pub use gltf_load::{load_gltf, load_gltf_from_bytes};
pub use mesh::{Mesh, Texture};
pub use models_info::{
    diameter, load_models_info, models_info_to_string, parse_models_info, write_models_info,
    ContinuousSymmetry, ModelInfo, ModelsInfoError,
};
pub use obj::{load_obj, load_obj_from_bytes};
pub use ply::{
    load_ply, load_ply_from_bytes, ply_ascii_string, ply_binary_bytes, write_ply_ascii,
    write_ply_binary,
};
pub use simplify::{simplify, simplify_colored, Simplified};
pub use util::write_atomic;

/// The ids of every BOP model file `obj_NNNNNN.ply` in `dir`, ascending.
pub fn model_ids(dir: &Path) -> std::io::Result<Vec<u32>> {
    let mut ids = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let name = e?.file_name().to_string_lossy().to_string();
        if let Some(id) = name
            .strip_prefix("obj_")
            .and_then(|s| s.strip_suffix(".ply"))
            .and_then(|s| s.parse::<u32>().ok())
        {
            ids.push(id);
        }
    }
    ids.sort_unstable();
    Ok(ids)
}

/// Loads a mesh, choosing the reader by extension (case-insensitive): `.ply`, `.obj`,
/// `.gltf`/`.glb`. Anything else is [`MeshError::Unsupported`].
pub fn load_mesh(path: &Path) -> Result<Mesh, MeshError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "ply" => load_ply(path),
        "obj" => load_obj(path),
        "gltf" | "glb" => load_gltf(path),
        other => Err(MeshError::Unsupported {
            path: path.to_path_buf(),
            what: format!("mesh file extension {other:?} (expected ply, obj, gltf or glb)"),
        }),
    }
}

/// Like [`load_mesh`] but from memory; `path` gives the extension, names the file in errors
/// and is the base directory for referenced textures.
pub fn load_mesh_from_bytes(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "ply" => load_ply_from_bytes(bytes, path),
        "obj" => load_obj_from_bytes(bytes, path),
        "gltf" | "glb" => load_gltf_from_bytes(bytes, path),
        other => Err(MeshError::Unsupported {
            path: path.to_path_buf(),
            what: format!("mesh file extension {other:?} (expected ply, obj, gltf or glb)"),
        }),
    }
}
