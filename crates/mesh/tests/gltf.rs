//! glTF / GLB reader tests (files are generated in the test).

use crate::common;

use std::path::Path;

use dpod_mesh::{load_gltf_from_bytes, load_mesh, MeshError};

/// Binary buffer: 3 positions (f32 x3), 3 normals, 3 uvs (f32 x2), 3 u16 indices (+pad).
fn buffer() -> Vec<u8> {
    let mut b = Vec::new();
    for v in [[0.0f32, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.2, 0.0]] {
        v.iter().for_each(|x| b.extend(x.to_le_bytes()));
    }
    for _ in 0..3 {
        [0.0f32, 0.0, 1.0]
            .iter()
            .for_each(|x| b.extend(x.to_le_bytes()));
    }
    for v in [[0.0f32, 0.0], [1.0, 0.0], [0.0, 0.25]] {
        v.iter().for_each(|x| b.extend(x.to_le_bytes()));
    }
    for i in [0u16, 1, 2] {
        b.extend(i.to_le_bytes());
    }
    b.extend([0, 0]);
    b
}

fn json(buffer_uri: Option<&str>, buf_len: usize, node: &str, image: Option<&str>) -> String {
    let uri = buffer_uri
        .map(|u| format!(r#","uri":"{u}""#))
        .unwrap_or_default();
    let (tex, mat) = match image {
        Some(img) => (
            format!(r#","images":[{{"uri":"{img}"}}],"textures":[{{"source":0}}]"#),
            r#","materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}]"#
                .to_string(),
        ),
        None => (String::new(), String::new()),
    };
    let mat_ref = if image.is_some() {
        r#","material":0"#
    } else {
        ""
    };
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0]}}],
"nodes":[{{"children":[1],{node}}},{{"mesh":0}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"NORMAL":1,"TEXCOORD_0":2}},"indices":3{mat_ref}}}]}}],
"buffers":[{{"byteLength":{buf_len}{uri}}}],
"bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":36}},
{{"buffer":0,"byteOffset":72,"byteLength":24}},{{"buffer":0,"byteOffset":96,"byteLength":6}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[0.1,0.2,0]}},
{{"bufferView":1,"componentType":5126,"count":3,"type":"VEC3"}},
{{"bufferView":2,"componentType":5126,"count":3,"type":"VEC2"}},
{{"bufferView":3,"componentType":5123,"count":3,"type":"SCALAR"}}]{mat}{tex}}}"#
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
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(j);
    out.extend((b.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(b);
    out
}

#[test]
fn glb_with_translation_in_mm() {
    let buf = buffer();
    let j = json(None, buf.len(), r#""translation":[1.0,0.0,0.0]"#, None);
    let m = load_gltf_from_bytes(&glb(&j, &buf), Path::new("t.glb")).expect("load");
    assert_eq!(m.triangles, vec![[0, 1, 2]]);
    let expect = [[1000.0, 0.0, 0.0], [1100.0, 0.0, 0.0], [1000.0, 200.0, 0.0]];
    for (a, b) in m.positions.iter().zip(expect) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-3, "{a:?} vs {b:?}");
        }
    }
    // v is flipped to the bottom-left convention.
    assert_eq!(m.uvs.as_ref().expect("uvs")[2], [0.0, 0.75]);
    assert_eq!(m.normals.as_ref().expect("normals")[0], [0.0, 0.0, 1.0]);
}

#[test]
fn rotation_and_mirroring_transforms() {
    let buf = buffer();
    // 90 degrees about z: quaternion (0, 0, sin45, cos45). Normals (0,0,1) stay.
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let j = json(
        None,
        buf.len(),
        &format!(r#""rotation":[0,0,{s},{s}]"#),
        None,
    );
    let m = load_gltf_from_bytes(&glb(&j, &buf), Path::new("r.glb")).expect("load");
    assert!(
        (m.positions[1][0]).abs() < 1e-3 && (m.positions[1][1] - 100.0).abs() < 1e-3,
        "{:?}",
        m.positions[1]
    );
    // Mirror in z: normals flip, winding flips.
    let j = json(None, buf.len(), r#""scale":[1,1,-1]"#, None);
    let m = load_gltf_from_bytes(&glb(&j, &buf), Path::new("m.glb")).expect("load");
    assert_eq!(m.triangles, vec![[0, 2, 1]]);
    assert!((m.normals.as_ref().expect("n")[0][2] + 1.0).abs() < 1e-6);
}

#[test]
fn gltf_file_with_data_uri_buffer_and_embedded_texture() {
    let buf = buffer();
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        common::base64(&buf)
    );
    let png = common::png_rgba(2, 1, &[10, 20, 30, 255, 40, 50, 60, 255]);
    let img = format!("data:image/png;base64,{}", common::base64(&png));
    let j = json(Some(&uri), buf.len(), r#""scale":[1,1,1]"#, Some(&img));
    let dir = common::temp_dir("gltf");
    let path = dir.join("m.gltf");
    std::fs::write(&path, &j).expect("write");
    let m = load_mesh(&path).expect("load");
    let t = m.texture.as_ref().expect("texture");
    assert_eq!((t.width, t.height), (2, 1));
    assert_eq!(&t.rgba[4..8], &[40, 50, 60, 255]);
    assert!((m.positions[2][1] - 200.0).abs() < 1e-3);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn malformed_gltf() {
    let buf = buffer();
    let j = json(None, buf.len(), r#""scale":[1,1,1]"#, None);
    let full = glb(&j, &buf);
    for cut in [0, 5, 12, 30, full.len() / 2, full.len() - 4] {
        let e = load_gltf_from_bytes(&full[..cut], Path::new("cut.glb")).expect_err("truncated");
        assert!(e.to_string().contains("cut.glb"), "{e}");
    }
    // Index out of range.
    let mut bad = buf.clone();
    bad[100..102].copy_from_slice(&7u16.to_le_bytes());
    let e = load_gltf_from_bytes(&glb(&j, &bad), Path::new("idx.glb")).expect_err("index");
    assert!(
        matches!(e, MeshError::Parse { .. } | MeshError::Gltf { .. }),
        "{e}"
    );
    assert!(e.to_string().contains("idx.glb"));
    // NaN position.
    let mut bad = buf.clone();
    bad[12..16].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = load_gltf_from_bytes(&glb(&j, &bad), Path::new("nan.glb")).expect_err("nan");
    assert!(e.to_string().contains("non-finite"), "{e}");
    // Not JSON at all.
    assert!(load_gltf_from_bytes(b"{\"asset\":", Path::new("x.gltf")).is_err());
}

#[test]
fn fuzz_regressions_are_errors_naming_the_file() {
    // Attributes naming accessors that do not exist (the fuzzer renamed "accessors").
    let input = include_bytes!("../../fuzz/regressions/gltf/accessor-index-out-of-range.bin");
    let e = load_gltf_from_bytes(input, Path::new("bad.gltf")).expect_err("must be refused");
    assert!(e.to_string().contains("bad.gltf"), "{e}");
}

#[test]
fn vec2_positions_are_refused_not_misread() {
    // Release builds of the `gltf` crate read a VEC2 POSITION accessor as VEC3 (garbage
    // positions, accepted); debug builds panic. Both must be an error naming the accessor.
    let input = include_bytes!("../../fuzz/regressions/gltf/vec2-positions-read-as-vec3.bin");
    let e = load_gltf_from_bytes(input, Path::new("vec2.glb")).expect_err("must be refused");
    let s = e.to_string();
    assert!(
        s.contains("vec2.glb") && s.contains("Positions accessor 0 is F32 Vec2"),
        "{s}"
    );
}
