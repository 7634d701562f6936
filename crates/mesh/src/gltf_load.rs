//! glTF 2.0 / GLB reader (via the `gltf` crate).
//!
//! Loads every triangle primitive (modes `TRIANGLES`, `TRIANGLE_STRIP`, `TRIANGLE_FAN`;
//! points and lines are skipped) of every mesh instance in the default scene (or the first
//! scene; without scenes, every mesh untransformed), with node transforms applied
//! (normals by the inverse transpose, winding flipped for mirroring transforms).
//!
//! **Units:** glTF is in metres; positions (after the node transform) are multiplied by
//! **1000** to give millimetres.
//!
//! Attributes: `POSITION`, `NORMAL`, `TEXCOORD_0`, `COLOR_0` and indices. The output has
//! normals/uvs only if every primitive has them; colours if any primitive has them (the
//! others get white). The base-colour texture of the first textured material is loaded
//! (embedded GLB/data-URI images, or external files next to the `.gltf` when loading from a
//! path); `v` is flipped (`v' = 1 - v`) to the crate's bottom-left UV convention.

use std::path::Path;

use gltf::mesh::{Mode, Semantic};

use crate::error::MeshError;
use crate::mesh::{Mesh, Texture};

type M4 = [[f32; 4]; 4];

fn mul(a: &M4, b: &M4) -> M4 {
    // Column-major: c[col][row] = sum_k a[k][row] * b[col][k].
    let mut c = [[0.0f32; 4]; 4];
    for (col, cc) in c.iter_mut().enumerate() {
        for (row, v) in cc.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[k][row] * b[col][k]).sum();
        }
    }
    c
}

const IDENTITY: M4 = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// Loads a `.gltf` (with external or embedded buffers) or `.glb` file.
pub fn load_gltf(path: &Path) -> Result<Mesh, MeshError> {
    let bytes = std::fs::read(path).map_err(|e| MeshError::io(path, e))?;
    let base = path.parent().unwrap_or(Path::new("./"));
    import(&bytes, Some(base), path)
}

/// Loads a GLB or self-contained glTF (data URIs) from memory; `path` names it in errors.
pub fn load_gltf_from_bytes(bytes: &[u8], path: &Path) -> Result<Mesh, MeshError> {
    import(bytes, None, path)
}

/// `gltf::import` step by step, with the checks the `gltf` crate leaves out (it panics on
/// them): attribute accessor indices are checked before its validation runs, relative URIs
/// must percent-decode to UTF-8, and every buffer must hold its `byteLength`. A panic of the
/// importer that slips through is turned into an error naming the file.
fn import(bytes: &[u8], base: Option<&Path>, path: &Path) -> Result<Mesh, MeshError> {
    let gltf_err = |source| MeshError::Gltf {
        path: path.to_path_buf(),
        source,
    };
    // A GLB header whose total length is below the header's 12 bytes (the crate subtracts).
    if let Some(h) = bytes.strip_prefix(b"glTF").filter(|h| h.len() >= 8) {
        let length = u32::from_le_bytes([h[4], h[5], h[6], h[7]]);
        if length < 12 || length as usize > bytes.len() {
            return Err(MeshError::parse(
                path,
                "GLB header",
                format!(
                    "length {length} is outside 12..={} (the file's size)",
                    bytes.len()
                ),
            ));
        }
    }
    let run = || -> Result<Mesh, MeshError> {
        let g = gltf::Gltf::from_slice_without_validation(bytes).map_err(gltf_err)?;
        let gltf::Gltf { document, blob } = g;
        precheck(document.as_json(), path)?;
        let doc = gltf::Document::from_json(document.into_json()).map_err(gltf_err)?;
        let buffers = gltf::import_buffers(&doc, base, blob).map_err(gltf_err)?;
        for b in doc.buffers() {
            let have = buffers.get(b.index()).map_or(0, |d| d.0.len());
            if have < b.length() {
                return Err(MeshError::parse(
                    path,
                    format!("buffer {}", b.index()),
                    format!("byteLength is {} but the data has {have} bytes", b.length()),
                ));
            }
        }
        // The crate computes `offset + stride * (count - 1)` unchecked: a count of 0 (the spec
        // says at least 1) or beyond the buffer data wraps around in release builds.
        let total: usize = buffers.iter().map(|d| d.0.len()).sum();
        for a in doc.accessors() {
            if a.count() == 0 || a.count() > total {
                return Err(MeshError::parse(
                    path,
                    format!("accessor {}", a.index()),
                    format!(
                        "count {} is not in 1..={total} (the bytes of buffer data)",
                        a.count()
                    ),
                ));
            }
        }
        let images = gltf::import_images(&doc, base, &buffers).map_err(gltf_err)?;
        convert(&doc, &buffers, &images, path)
    };
    match std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)) {
        Ok(r) => r,
        Err(p) => {
            let msg = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            Err(MeshError::parse(
                path,
                "glTF",
                format!("the glTF importer failed on this file: {msg}"),
            ))
        }
    }
}

/// Checks of the raw JSON that `gltf` would otherwise panic on.
fn precheck(root: &gltf::json::Root, path: &Path) -> Result<(), MeshError> {
    let n = root.accessors.len();
    for (mi, m) in root.meshes.iter().enumerate() {
        for (pi, p) in m.primitives.iter().enumerate() {
            for (sem, idx) in &p.attributes {
                if idx.value() >= n {
                    return Err(MeshError::parse(
                        path,
                        format!("mesh {mi} primitive {pi}"),
                        format!(
                            "attribute {sem:?} names accessor {} but there are {n} accessors",
                            idx.value()
                        ),
                    ));
                }
            }
        }
    }
    let uris = root
        .buffers
        .iter()
        .enumerate()
        .filter_map(|(i, b)| b.uri.as_deref().map(|u| (format!("buffer {i}"), u)))
        .chain(
            root.images
                .iter()
                .enumerate()
                .filter_map(|(i, im)| im.uri.as_deref().map(|u| (format!("image {i}"), u))),
        );
    for (at, uri) in uris {
        if !uri.contains(':') && percent_decode(uri).is_none() {
            return Err(MeshError::parse(
                path,
                at,
                format!("URI {uri:?} does not percent-decode to UTF-8"),
            ));
        }
    }
    Ok(())
}

/// Percent-decodes a URI (invalid escapes are kept as they are); `None` if the result is not
/// UTF-8.
fn percent_decode(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let hex = |c: u8| (c as char).to_digit(16);
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' && i + 2 < b.len() {
            if let (Some(h), Some(l)) = (hex(b[i + 1]), hex(b[i + 2])) {
                out.push((h * 16 + l) as u8);
                i += 3;
                continue;
            }
        }
        out.push(b[i]);
        i += 1;
    }
    String::from_utf8(out).ok()
}

struct Acc<'a> {
    mesh: Mesh,
    normals: Vec<[f32; 3]>,
    colors: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    all_normals: bool,
    all_uvs: bool,
    any_colors: bool,
    texture: Option<usize>,
    buffers: &'a [gltf::buffer::Data],
    path: &'a Path,
}

fn convert(
    doc: &gltf::Document,
    buffers: &[gltf::buffer::Data],
    images: &[gltf::image::Data],
    path: &Path,
) -> Result<Mesh, MeshError> {
    let mut acc = Acc {
        mesh: Mesh::default(),
        normals: Vec::new(),
        colors: Vec::new(),
        uvs: Vec::new(),
        all_normals: true,
        all_uvs: true,
        any_colors: false,
        texture: None,
        buffers,
        path,
    };
    let scene = doc.default_scene().or_else(|| doc.scenes().next());
    match scene {
        Some(s) => {
            for node in s.nodes() {
                visit(&node, &IDENTITY, &mut acc, 0)?;
            }
        }
        None => {
            for m in doc.meshes() {
                add_mesh(&m, &IDENTITY, &mut acc)?;
            }
        }
    }
    if acc.mesh.triangles.is_empty() {
        return Err(MeshError::parse(path, "scene", "no triangle primitives"));
    }
    let n = acc.mesh.positions.len();
    let mut mesh = acc.mesh;
    mesh.normals = (acc.all_normals && acc.normals.len() == n).then_some(acc.normals);
    mesh.uvs = (acc.all_uvs && acc.uvs.len() == n).then_some(acc.uvs);
    mesh.colors = (acc.any_colors && acc.colors.len() == n).then_some(acc.colors);
    if mesh.uvs.is_some() {
        if let Some(ti) = acc.texture {
            let img = doc
                .textures()
                .nth(ti)
                .map(|t| t.source().index())
                .and_then(|i| images.get(i))
                .ok_or_else(|| {
                    MeshError::parse(path, format!("texture {ti}"), "image not found")
                })?;
            mesh.texture = Some(to_texture(img));
        }
    }
    mesh.validate().map_err(|source| MeshError::Invalid {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(mesh)
}

fn visit(node: &gltf::Node, parent: &M4, acc: &mut Acc, depth: usize) -> Result<(), MeshError> {
    if depth > 64 {
        return Err(MeshError::parse(
            acc.path,
            format!("node {}", node.index()),
            "node hierarchy too deep",
        ));
    }
    let world = mul(parent, &node.transform().matrix());
    if let Some(m) = node.mesh() {
        add_mesh(&m, &world, acc)?;
    }
    for c in node.children() {
        visit(&c, &world, acc, depth + 1)?;
    }
    Ok(())
}

fn add_mesh(m: &gltf::Mesh, world: &M4, acc: &mut Acc) -> Result<(), MeshError> {
    // Normal matrix: cofactor matrix of the upper 3x3 (= det * inverse transpose).
    let a = |r: usize, c: usize| world[c][r];
    let cof = [
        [
            a(1, 1) * a(2, 2) - a(1, 2) * a(2, 1),
            a(1, 2) * a(2, 0) - a(1, 0) * a(2, 2),
            a(1, 0) * a(2, 1) - a(1, 1) * a(2, 0),
        ],
        [
            a(0, 2) * a(2, 1) - a(0, 1) * a(2, 2),
            a(0, 0) * a(2, 2) - a(0, 2) * a(2, 0),
            a(0, 1) * a(2, 0) - a(0, 0) * a(2, 1),
        ],
        [
            a(0, 1) * a(1, 2) - a(0, 2) * a(1, 1),
            a(0, 2) * a(1, 0) - a(0, 0) * a(1, 2),
            a(0, 0) * a(1, 1) - a(0, 1) * a(1, 0),
        ],
    ];
    let det = a(0, 0) * cof[0][0] + a(0, 1) * cof[0][1] + a(0, 2) * cof[0][2];
    let flip = det < 0.0;
    for prim in m.primitives() {
        let at = || format!("mesh {} primitive {}", m.index(), prim.index());
        let mode = prim.mode();
        if !matches!(
            mode,
            Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
        ) {
            continue;
        }
        check_accessor_types(&prim, acc.path, &at())?;
        let reader = prim.reader(|b| acc.buffers.get(b.index()).map(|d| &d.0[..]));
        let pos_accessor = prim
            .get(&Semantic::Positions)
            .ok_or_else(|| MeshError::parse(acc.path, at(), "no POSITION attribute"))?;
        let pos: Vec<[f32; 3]> = reader
            .read_positions()
            .ok_or_else(|| unreadable(acc.path, &at(), "POSITION"))?
            .collect();
        if pos.len() != pos_accessor.count() {
            return Err(MeshError::parse(
                acc.path,
                at(),
                format!(
                    "POSITION accessor {} has count {} but its buffer view holds {}",
                    pos_accessor.index(),
                    pos_accessor.count(),
                    pos.len()
                ),
            ));
        }
        // An attribute that is there but cannot be read is an error, not a missing attribute.
        for (sem, readable) in [
            (Semantic::Normals, reader.read_normals().is_some()),
            (Semantic::TexCoords(0), reader.read_tex_coords(0).is_some()),
            (Semantic::Colors(0), reader.read_colors(0).is_some()),
        ] {
            if prim.get(&sem).is_some() && !readable {
                return Err(unreadable(acc.path, &at(), &format!("{sem:?}")));
            }
        }
        if prim.indices().is_some() && reader.read_indices().is_none() {
            return Err(unreadable(acc.path, &at(), "indices"));
        }
        let base = acc.mesh.positions.len();
        let nv = pos.len();
        for p in &pos {
            let mut q = [0.0f32; 3];
            for (r, qr) in q.iter_mut().enumerate() {
                *qr = (a(r, 0) * p[0] + a(r, 1) * p[1] + a(r, 2) * p[2] + a(r, 3)) * 1000.0;
            }
            if q.iter().any(|v| !v.is_finite()) {
                return Err(MeshError::parse(acc.path, at(), "non-finite position"));
            }
            acc.mesh.positions.push(q);
        }
        match reader.read_normals() {
            Some(it) => {
                for n in it {
                    let mut q = [0.0f32; 3];
                    for (r, qr) in q.iter_mut().enumerate() {
                        *qr = cof[r][0] * n[0] + cof[r][1] * n[1] + cof[r][2] * n[2];
                    }
                    let len = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
                    let s = if det < 0.0 { -1.0 } else { 1.0 } / if len > 0.0 { len } else { 1.0 };
                    acc.normals.push(q.map(|v| v * s));
                }
            }
            None => {
                acc.all_normals = false;
                acc.normals.extend(std::iter::repeat_n([0.0, 0.0, 1.0], nv));
            }
        }
        match reader.read_tex_coords(0) {
            Some(it) => acc.uvs.extend(it.into_f32().map(|[u, v]| [u, 1.0 - v])),
            None => {
                acc.all_uvs = false;
                acc.uvs.extend(std::iter::repeat_n([0.0, 0.0], nv));
            }
        }
        match reader.read_colors(0) {
            Some(it) => {
                acc.any_colors = true;
                acc.colors.extend(it.into_rgb_f32());
            }
            None => acc.colors.extend(std::iter::repeat_n([1.0, 1.0, 1.0], nv)),
        }
        if acc.normals.len() != acc.mesh.positions.len()
            || acc.uvs.len() != acc.mesh.positions.len()
            || acc.colors.len() != acc.mesh.positions.len()
        {
            return Err(MeshError::parse(
                acc.path,
                at(),
                "attribute counts differ from POSITION count",
            ));
        }
        if acc.texture.is_none() {
            if let Some(info) = prim
                .material()
                .pbr_metallic_roughness()
                .base_color_texture()
            {
                acc.texture = Some(info.texture().index());
            }
        }
        let idx: Vec<u32> = match reader.read_indices() {
            Some(it) => it.into_u32().collect(),
            None => (0..nv as u32).collect(),
        };
        if let Some(a) = prim.indices() {
            if idx.len() != a.count() {
                return Err(MeshError::parse(
                    acc.path,
                    at(),
                    format!(
                        "indices accessor {} has count {} but its buffer view holds {}",
                        a.index(),
                        a.count(),
                        idx.len()
                    ),
                ));
            }
        }
        if let Some(&bad) = idx.iter().find(|&&i| i as usize >= nv) {
            return Err(MeshError::parse(
                acc.path,
                at(),
                format!("index {bad} out of range ({nv} vertices)"),
            ));
        }
        let mut tris: Vec<[u32; 3]> = Vec::new();
        match mode {
            Mode::Triangles => tris.extend(idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]])),
            Mode::TriangleStrip => {
                for k in 0..idx.len().saturating_sub(2) {
                    let t = if k % 2 == 0 {
                        [idx[k], idx[k + 1], idx[k + 2]]
                    } else {
                        [idx[k + 1], idx[k], idx[k + 2]]
                    };
                    tris.push(t);
                }
            }
            _ => {
                for k in 1..idx.len().saturating_sub(1) {
                    tris.push([idx[0], idx[k], idx[k + 1]]);
                }
            }
        }
        for t in tris {
            let t = t.map(|i| i + base as u32);
            acc.mesh
                .triangles
                .push(if flip { [t[0], t[2], t[1]] } else { t });
        }
    }
    Ok(())
}

fn unreadable(path: &Path, at: &str, what: &str) -> MeshError {
    MeshError::parse(
        path,
        at,
        format!("the {what} accessor cannot be read (no buffer view, or outside its buffer)"),
    )
}

/// The `gltf` readers assume these component types and dimensions (they read a `VEC2`
/// position as `VEC3` in release builds, and panic on other index types): anything else is
/// an error naming the accessor.
fn check_accessor_types(prim: &gltf::Primitive, path: &Path, at: &str) -> Result<(), MeshError> {
    use gltf::accessor::{DataType as T, Dimensions as D};
    let want: [(Semantic, &[T], &[D]); 4] = [
        (Semantic::Positions, &[T::F32], &[D::Vec3]),
        (Semantic::Normals, &[T::F32], &[D::Vec3]),
        (Semantic::TexCoords(0), &[T::F32, T::U8, T::U16], &[D::Vec2]),
        (
            Semantic::Colors(0),
            &[T::F32, T::U8, T::U16],
            &[D::Vec3, D::Vec4],
        ),
    ];
    let check = |what: String, a: gltf::Accessor, types: &[T], dims: &[D]| {
        if types.contains(&a.data_type()) && dims.contains(&a.dimensions()) {
            Ok(())
        } else {
            Err(MeshError::parse(
                path,
                at,
                format!(
                    "{what} accessor {} is {:?} {:?}, expected one of {types:?} and one of {dims:?}",
                    a.index(),
                    a.data_type(),
                    a.dimensions()
                ),
            ))
        }
    };
    for (sem, types, dims) in want {
        if let Some(a) = prim.get(&sem) {
            check(format!("{sem:?}"), a, types, dims)?;
        }
    }
    if let Some(a) = prim.indices() {
        check("indices".into(), a, &[T::U8, T::U16, T::U32], &[D::Scalar])?;
    }
    Ok(())
}

fn to_texture(img: &gltf::image::Data) -> Texture {
    use gltf::image::Format as F;
    let n = img.width as usize * img.height as usize;
    let p = &img.pixels;
    let u16at = |i: usize| (u16::from_ne_bytes([p[2 * i], p[2 * i + 1]]) >> 8) as u8;
    let f32at = |i: usize| {
        let v = f32::from_ne_bytes([p[4 * i], p[4 * i + 1], p[4 * i + 2], p[4 * i + 3]]);
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    };
    let (ch, get): (usize, Box<dyn Fn(usize) -> u8>) = match img.format {
        F::R8 => (1, Box::new(|i| p[i])),
        F::R8G8 => (2, Box::new(|i| p[i])),
        F::R8G8B8 => (3, Box::new(|i| p[i])),
        F::R8G8B8A8 => (4, Box::new(|i| p[i])),
        F::R16 => (1, Box::new(u16at)),
        F::R16G16 => (2, Box::new(u16at)),
        F::R16G16B16 => (3, Box::new(u16at)),
        F::R16G16B16A16 => (4, Box::new(u16at)),
        F::R32G32B32FLOAT => (3, Box::new(f32at)),
        F::R32G32B32A32FLOAT => (4, Box::new(f32at)),
    };
    let size = match img.format {
        F::R8 | F::R8G8 | F::R8G8B8 | F::R8G8B8A8 => 1,
        F::R16 | F::R16G16 | F::R16G16B16 | F::R16G16B16A16 => 2,
        _ => 4,
    };
    let mut rgba = Vec::with_capacity(n * 4);
    for i in 0..n {
        if (i * ch + ch) * size > p.len() {
            rgba.extend_from_slice(&[0, 0, 0, 255]);
            continue;
        }
        let c = |k: usize| get(i * ch + k);
        match ch {
            1 => rgba.extend_from_slice(&[c(0), c(0), c(0), 255]),
            2 => rgba.extend_from_slice(&[c(0), c(0), c(0), c(1)]),
            3 => rgba.extend_from_slice(&[c(0), c(1), c(2), 255]),
            _ => rgba.extend_from_slice(&[c(0), c(1), c(2), c(3)]),
        }
    }
    Texture {
        width: img.width,
        height: img.height,
        rgba,
    }
}
