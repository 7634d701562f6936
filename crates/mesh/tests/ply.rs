//! PLY reader/writer tests: encodings, types, layouts, textures, malformed inputs.

use crate::common;

use std::path::Path;

use dpod_mesh::{
    load_mesh, load_mesh_from_bytes, load_ply, load_ply_from_bytes, ply_ascii_string,
    ply_binary_bytes, write_ply_ascii, write_ply_binary, Mesh, MeshError, Texture,
};

fn p() -> &'static Path {
    Path::new("test.ply")
}

fn sample_mesh() -> Mesh {
    Mesh {
        positions: vec![
            [0.0, 0.0, 0.0],
            [10.5, 0.0, -1.25],
            [0.0, 20.0, 3.0],
            [1e-3, -7.0, 1e4],
        ],
        normals: Some(vec![
            [0.0, 0.0, 1.0],
            [0.6, 0.8, 0.0],
            [0.0, -1.0, 0.0],
            [1.0, 0.0, 0.0],
        ]),
        colors: Some(vec![
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [128.0 / 255.0, 1.0, 0.2],
        ]),
        uvs: Some(vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.5, 0.25]]),
        texture: None,
        triangles: vec![[0, 1, 2], [0, 2, 3], [1, 3, 2]],
    }
}

fn assert_close_colors(a: &Mesh, b: &Mesh) {
    let (ca, cb) = (
        a.colors.as_ref().expect("colors"),
        b.colors.as_ref().expect("colors"),
    );
    for (x, y) in ca.iter().zip(cb) {
        for k in 0..3 {
            assert!((x[k] - y[k]).abs() <= 0.5 / 255.0 + 1e-6, "{x:?} vs {y:?}");
        }
    }
}

#[test]
fn ascii_with_quad_colors_and_uv() {
    let text = "ply\nformat ascii 1.0\ncomment hi\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\nproperty float s\nproperty float t\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n\
0 0 0 255 0 0 255 0 0\n1 0 0 0 255 0 255 1 0\n1 1 0 0 0 255 255 1 1\n0 1 0 51 51 51 255 0 1\n4 0 1 2 3\n";
    let m = load_ply_from_bytes(text.as_bytes(), p()).expect("parse");
    assert_eq!(m.positions.len(), 4);
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    let c = m.colors.as_ref().expect("colors");
    assert_eq!(c[0], [1.0, 0.0, 0.0]);
    assert!((c[3][0] - 0.2).abs() < 1e-6);
    assert_eq!(m.uvs.as_ref().expect("uvs")[2], [1.0, 1.0]);
    assert!(m.normals.is_none());
}

#[test]
fn crlf_header_and_vertex_index_name() {
    let text = "ply\r\nformat ascii 1.0\r\nelement vertex 3\r\nproperty double z\r\nproperty double y\r\nproperty double x\r\n\
element face 1\r\nproperty list ushort uint vertex_index\r\nend_header\r\n3 2 1\r\n6 5 4\r\n9 8 7\r\n3 2 1 0\r\n";
    let m = load_ply_from_bytes(text.as_bytes(), p()).expect("parse");
    assert_eq!(m.positions[0], [1.0, 2.0, 3.0]);
    assert_eq!(m.positions[2], [7.0, 8.0, 9.0]);
    assert_eq!(m.triangles, vec![[2, 1, 0]]);
}

/// Encodes values in binary for a hand-written header.
#[derive(Clone, Copy)]
enum V {
    I8(i8),
    U8(u8),
    I16(i16),
    U16(u16),
    I32(i32),
    U32(u32),
    F32(f32),
    F64(f64),
}

fn encode(vals: &[V], big: bool) -> Vec<u8> {
    let mut out = Vec::new();
    for v in vals {
        let mut b = match *v {
            V::I8(x) => x.to_le_bytes().to_vec(),
            V::U8(x) => x.to_le_bytes().to_vec(),
            V::I16(x) => x.to_le_bytes().to_vec(),
            V::U16(x) => x.to_le_bytes().to_vec(),
            V::I32(x) => x.to_le_bytes().to_vec(),
            V::U32(x) => x.to_le_bytes().to_vec(),
            V::F32(x) => x.to_le_bytes().to_vec(),
            V::F64(x) => x.to_le_bytes().to_vec(),
        };
        if big {
            b.reverse();
        }
        out.extend(b);
    }
    out
}

/// A binary PLY with every scalar type, unknown properties and unknown elements around
/// the vertex and face elements.
fn all_types_file(big: bool) -> Vec<u8> {
    let fmt = if big {
        "binary_big_endian"
    } else {
        "binary_little_endian"
    };
    let header = format!(
        "ply\nformat {fmt} 1.0\nobj_info whatever\nelement camera 1\nproperty char a\nproperty list int short stuff\n\
element vertex 3\nproperty int8 junk\nproperty double z\nproperty float32 x\nproperty uint16 conf\nproperty float64 y\n\
property float nx\nproperty float ny\nproperty float nz\nproperty ushort red\nproperty uint8 green\nproperty uchar blue\n\
property list uchar float extra\nproperty float texture_u\nproperty float texture_v\n\
element face 2\nproperty uint flags\nproperty list char uint32 vertex_indices\nproperty int16 tail\n\
element edge 1\nproperty int vertex1\nproperty int32 vertex2\nproperty uint8 u8x\nend_header\n"
    );
    let mut body = vec![V::I8(-3), V::I32(2), V::I16(-5), V::I16(7)];
    for i in 0..3 {
        let f = i as f32;
        body.extend([
            V::I8(1),
            V::F64(3.0 * f as f64 + 0.5),
            V::F32(f),
            V::U16(999),
            V::F64(-(f as f64)),
            V::F32(0.0),
            V::F32(0.0),
            V::F32(1.0),
            V::U16(65535),
            V::U8(0),
            V::U8(255),
            V::U8(2),
            V::F32(9.0),
            V::F32(9.0),
            V::F32(0.25 * f),
            V::F32(0.5),
        ]);
    }
    body.extend([
        V::U32(7),
        V::I8(3),
        V::U32(0),
        V::U32(1),
        V::U32(2),
        V::I16(-1),
    ]);
    body.extend([
        V::U32(7),
        V::I8(3),
        V::U32(2),
        V::U32(1),
        V::U32(0),
        V::I16(-1),
    ]);
    body.extend([V::I32(0), V::I32(1), V::U8(5)]);
    let mut out = header.into_bytes();
    out.extend(encode(&body, big));
    out
}

#[test]
fn binary_all_types_both_endians() {
    for big in [false, true] {
        let m = load_ply_from_bytes(&all_types_file(big), p()).expect("parse");
        assert_eq!(
            m.positions,
            vec![[0.0, 0.0, 0.5], [1.0, -1.0, 3.5], [2.0, -2.0, 6.5]]
        );
        assert_eq!(m.triangles, vec![[0, 1, 2], [2, 1, 0]]);
        assert_eq!(m.colors.as_ref().expect("colors")[1], [1.0, 0.0, 1.0]);
        assert_eq!(m.normals.as_ref().expect("normals")[2], [0.0, 0.0, 1.0]);
        assert_eq!(m.uvs.as_ref().expect("uvs")[2], [0.5, 0.5]);
    }
}

#[test]
fn per_face_texcoord_splits_vertices() {
    // Two triangles sharing an edge, with different uvs at the shared vertices for one corner.
    let text = "ply\nformat ascii 1.0\ncomment TextureFile tex.png\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n\
element face 2\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\nend_header\n\
0 0 0\n1 0 0\n1 1 0\n0 1 0\n3 0 1 2 6 0 0 1 0 1 1\n3 0 2 3 6 0.5 0 1 1 0 1\n";
    let dir = common::temp_dir("texcoord");
    std::fs::write(
        dir.join("tex.png"),
        common::png_rgba(2, 1, &[255, 0, 0, 255, 0, 0, 255, 255]),
    )
    .expect("write");
    let path = dir.join("m.ply");
    std::fs::write(&path, text).expect("write");
    let m = load_ply(&path).expect("parse");
    // Vertex 0 appears with two different uvs -> 5 vertices; vertex 2 shares (1,1).
    assert_eq!(m.positions.len(), 5);
    assert_eq!(m.triangles.len(), 2);
    let uvs = m.uvs.as_ref().expect("uvs");
    let t1 = m.triangles[1];
    assert_eq!(uvs[t1[0] as usize], [0.5, 0.0]);
    assert_eq!(m.positions[t1[2] as usize], [0.0, 1.0, 0.0]);
    let tex = m.texture.as_ref().expect("texture");
    assert_eq!((tex.width, tex.height), (2, 1));
    assert_eq!(&tex.rgba[4..8], &[0, 0, 255, 255]);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn missing_texture_file_is_error() {
    let text = "ply\nformat ascii 1.0\ncomment TextureFile nothere.png\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n";
    let e = load_ply_from_bytes(text.as_bytes(), Path::new("/nonexistent/dir/m.ply"))
        .expect_err("must fail");
    assert!(e.to_string().contains("nothere.png"), "{e}");
}

#[test]
fn roundtrip_binary_and_ascii_files() {
    let dir = common::temp_dir("roundtrip");
    let mut mesh = sample_mesh();
    mesh.texture = Some(Texture {
        width: 2,
        height: 2,
        rgba: (0..16).map(|i| (i * 16) as u8).collect(),
    });
    for ascii in [false, true] {
        let path = dir.join(if ascii { "a.ply" } else { "b.ply" });
        if ascii {
            write_ply_ascii(&mesh, &path).expect("write");
        } else {
            write_ply_binary(&mesh, &path).expect("write");
        }
        let back = load_mesh(&path).expect("load");
        assert_eq!(back.positions, mesh.positions);
        assert_eq!(back.normals, mesh.normals);
        assert_eq!(back.uvs, mesh.uvs);
        assert_eq!(back.triangles, mesh.triangles);
        assert_close_colors(&back, &mesh);
        assert_eq!(back.texture, mesh.texture);
    }
    // No temp files left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .expect("read dir")
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn roundtrip_minimal_mesh_in_memory() {
    let mesh = Mesh {
        positions: vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.5]],
        triangles: vec![[0, 1, 2]],
        ..Mesh::default()
    };
    let a = load_ply_from_bytes(ply_ascii_string(&mesh, None).as_bytes(), p()).expect("ascii");
    let b = load_ply_from_bytes(&ply_binary_bytes(&mesh, None), p()).expect("binary");
    assert_eq!(a, mesh);
    assert_eq!(b, mesh);
}

fn expect_parse_err(bytes: &[u8], needle: &str) -> String {
    match load_ply_from_bytes(bytes, Path::new("bad.ply")) {
        Ok(_) => panic!("expected an error containing {needle:?}"),
        Err(e) => {
            let s = e.to_string();
            assert!(s.contains("bad.ply"), "error does not name the file: {s}");
            assert!(
                s.contains(needle),
                "error {s:?} does not contain {needle:?}"
            );
            s
        }
    }
}

#[test]
fn truncated_header() {
    let full = ply_binary_bytes(&sample_mesh(), None);
    let end = full
        .windows(10)
        .position(|w| w == b"end_header")
        .expect("has end_header");
    for cut in [0, 2, 10, end, end + 5] {
        let s = expect_parse_err(&full[..cut], "header");
        assert!(s.contains("header"), "{s}");
    }
}

#[test]
fn truncated_binary_body_every_offset() {
    let full = ply_binary_bytes(&sample_mesh(), None);
    let start = full
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("has end_header")
        + 11;
    for cut in start..full.len() {
        let s = expect_parse_err(&full[..cut], "byte");
        assert!(s.contains("element"), "{s}");
    }
}

#[test]
fn truncated_ascii_body() {
    let full = ply_ascii_string(&sample_mesh(), None);
    let start = full.find("end_header\n").expect("end_header") + 11;
    // Cut at each whitespace boundary (cutting mid-number can still parse as a shorter number).
    for (i, ch) in full.char_indices().skip(start) {
        if ch == ' ' || ch == '\n' {
            if i + 1 >= full.len() {
                continue;
            }
            let s = expect_parse_err(&full.as_bytes()[..i], "line");
            assert!(s.contains("end of file"), "{s}");
        }
    }
}

#[test]
fn wrong_counts() {
    let text = ply_ascii_string(&sample_mesh(), None);
    let more_faces = text.replace("element face 3", "element face 4");
    expect_parse_err(more_faces.as_bytes(), "element face[3]");
    let more_verts = text.replace("element vertex 4", "element vertex 9");
    expect_parse_err(more_verts.as_bytes(), "element");
    // Fewer vertices than indices used -> index out of range.
    let fewer = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 1 1\n3 0 1 2\n";
    expect_parse_err(fewer.as_bytes(), "out of range");
}

#[test]
fn non_finite_values() {
    for bad in ["nan", "inf", "-inf", "NaN"] {
        let text = format!(
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 {bad} 0\n0 1 0\n3 0 1 2\n"
        );
        expect_parse_err(text.as_bytes(), "vertex[1]");
    }
    let mut m = sample_mesh();
    m.normals = None;
    let mut bytes = ply_binary_bytes(&m, None);
    let start = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("hdr")
        + 11;
    // Vertex layout: 12 bytes xyz, 3 colour, 8 uv = 23 bytes; poison vertex 2's y.
    let off = start + 2 * 23 + 4;
    bytes[off..off + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
    expect_parse_err(&bytes, "vertex[2]");
}

#[test]
fn bad_faces_and_indices() {
    let base = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n";
    expect_parse_err(
        format!("{base}2 0 1\n").as_bytes(),
        "cannot be triangulated",
    );
    expect_parse_err(format!("{base}0\n").as_bytes(), "cannot be triangulated");
    expect_parse_err(format!("{base}3 0 1 3\n").as_bytes(), "out of range");
    expect_parse_err(
        format!("{base}3 0 -1 2\n").as_bytes(),
        "invalid vertex index",
    );
    expect_parse_err(format!("{base}3 0 1 x\n").as_bytes(), "cannot parse");
    expect_parse_err(format!("{base}3 0 1 2.5\n").as_bytes(), "cannot parse");
    expect_parse_err(
        format!("{base}300 0 1 2\n").as_bytes(),
        "out of range for its type",
    );
}

#[test]
fn unsupported_headers() {
    expect_parse_err(b"plx\nformat ascii 1.0\nend_header\n", "magic");
    expect_parse_err(
        b"ply\nformat binary_middle_endian 1.0\nend_header\n",
        "unknown format",
    );
    expect_parse_err(
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n",
        "unknown property type",
    );
    expect_parse_err(
        b"ply\nformat ascii 1.0\nproperty float x\nend_header\n",
        "property before any element",
    );
    expect_parse_err(b"ply\nelement vertex 0\nend_header\n", "format");
    expect_parse_err(
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n",
        "missing x, y or z",
    );
    expect_parse_err(
        b"ply\nformat ascii 1.0\nelement face 0\nend_header\n",
        "missing list property",
    );
    expect_parse_err(
        b"ply\nformat ascii 1.0\nelement vertex -1\nend_header\n",
        "bad or missing count",
    );
    expect_parse_err(
        b"ply\nformat ascii 1.0\nfoo bar\nend_header\n",
        "unknown header keyword",
    );
}

#[test]
fn unsupported_extension_and_missing_file() {
    let e = load_mesh(Path::new("model.stl")).expect_err("stl unsupported");
    assert!(matches!(e, MeshError::Unsupported { .. }), "{e}");
    assert!(e.to_string().contains("model.stl"));
    let e = load_mesh_from_bytes(b"", Path::new("x.fbx")).expect_err("fbx unsupported");
    assert!(matches!(e, MeshError::Unsupported { .. }));
    let e = load_mesh(Path::new("/nonexistent/a.ply")).expect_err("missing");
    assert!(matches!(e, MeshError::Io { .. }));
    assert!(e.to_string().contains("/nonexistent/a.ply"));
}

#[test]
fn random_mutations_never_panic() {
    let sources = [
        all_types_file(false),
        all_types_file(true),
        ply_ascii_string(&sample_mesh(), None).into_bytes(),
    ];
    let mut rng = common::Rng(0x9E3779B97F4A7C15);
    for src in &sources {
        for _ in 0..400 {
            let mut b = src.clone();
            let n = 1 + (rng.next_u64() % 4) as usize;
            for _ in 0..n {
                let i = (rng.next_u64() as usize) % b.len();
                b[i] = rng.next_u64() as u8;
            }
            if rng.next_u64().is_multiple_of(3) {
                let cut = (rng.next_u64() as usize) % b.len();
                b.truncate(cut);
            }
            // Either outcome is fine; a loaded mesh must be valid.
            if let Ok(m) = load_ply_from_bytes(&b, p()) {
                m.validate().expect("loaded mesh validates");
            }
        }
    }
}

#[test]
fn huge_counts_in_the_header_fail_fast_without_allocating() {
    // 4 billion vertices (and faces) claimed, a few bytes given: an error, at once, naming the
    // file, the element and the position, without reserving 4 billion entries first.
    for format in ["ascii", "binary_little_endian"] {
        let text = format!(
            "ply\nformat {format} 1.0\nelement vertex 4294967295\nproperty float x\n\
             property float y\nproperty float z\nelement face 4294967295\n\
             property list uchar int vertex_indices\nend_header\n0 0 0\n"
        );
        let t = std::time::Instant::now();
        let e = load_ply_from_bytes(text.as_bytes(), Path::new("huge.ply")).unwrap_err();
        assert!(
            t.elapsed().as_secs_f64() < 1.0,
            "{format}: took {:?}",
            t.elapsed()
        );
        let s = e.to_string();
        assert!(
            s.contains("huge.ply") && s.contains("element vertex[") && s.contains("end of file"),
            "{format}: {s}"
        );
    }
    // An element with a count but no properties holds no bytes: nothing is read or allocated.
    let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                property float z\nelement blob 18446744073709551615\nend_header\n0 0 0\n1 0 0\n0 1 0\n";
    let m = load_ply_from_bytes(text.as_bytes(), Path::new("blob.ply")).expect("empty element");
    assert_eq!(m.vertex_count(), 3);
}
