//! OBJ reader tests.

use crate::common;

use std::path::Path;

use dpod_mesh::{load_mesh, load_obj_from_bytes};

fn p() -> &'static Path {
    Path::new("test.obj")
}

#[test]
fn positions_only_and_polygon_fan() {
    let m = load_obj_from_bytes(
        b"# quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",
        p(),
    )
    .expect("parse");
    assert_eq!(m.positions.len(), 4);
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    assert!(m.normals.is_none() && m.uvs.is_none() && m.colors.is_none());
}

#[test]
fn all_index_forms_and_negative_indices() {
    let text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n\
f 1/1/1 2/2/1 3/3/1\nf -3/-3/-1 -2/-2/-1 -1/-1/-1\n";
    let m = load_obj_from_bytes(text.as_bytes(), p()).expect("parse");
    // Both faces reference the same corners -> shared vertices.
    assert_eq!(m.positions.len(), 3);
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 1, 2]]);
    assert_eq!(m.uvs.as_ref().expect("uvs")[1], [1.0, 0.0]);
    assert_eq!(m.normals.as_ref().expect("normals")[2], [0.0, 0.0, 1.0]);

    let m = load_obj_from_bytes(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\n",
        p(),
    )
    .expect("v//vn");
    assert!(m.normals.is_some() && m.uvs.is_none());
    let m = load_obj_from_bytes(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nf 1/1 2/2 3/1\n",
        p(),
    )
    .expect("v/vt");
    assert!(m.normals.is_none() && m.uvs.is_some());
    // Mixed forms: uvs only on some corners -> no uvs.
    let m =
        load_obj_from_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2 3\n", p()).expect("mixed");
    assert!(m.uvs.is_none());
    // Same position with different uvs -> separate vertices.
    let m = load_obj_from_bytes(
        b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 1\nf 1/1 2/1 3/1\nf 1/2 3/2 2/2\n",
        p(),
    )
    .expect("split");
    assert_eq!(m.positions.len(), 6);
}

#[test]
fn vertex_colors_and_comments() {
    let text = "o thing\ng g1\ns off\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0 # comment\nv 0 1 0 0 0 1\nusemtl none\nf 1 2 3\nl 1 2\n";
    let m = load_obj_from_bytes(text.as_bytes(), p()).expect("parse");
    assert_eq!(m.colors.as_ref().expect("colors")[1], [0.0, 1.0, 0.0]);
    assert!(m.texture.is_none());
}

#[test]
fn mtllib_map_kd_texture() {
    let dir = common::temp_dir("obj_tex");
    std::fs::write(
        dir.join("t.png"),
        common::png_rgba(1, 2, &[1, 2, 3, 4, 5, 6, 7, 8]),
    )
    .expect("png");
    std::fs::write(
        dir.join("m.mtl"),
        "newmtl other\nKd 1 1 1\nnewmtl mat\nmap_Kd -s 1 1 1 t.png\n",
    )
    .expect("mtl");
    std::fs::write(
        dir.join("m.obj"),
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl mat\nf 1/1 2/2 3/3\n",
    )
    .expect("obj");
    let m = load_mesh(&dir.join("m.obj")).expect("load");
    let t = m.texture.as_ref().expect("texture");
    assert_eq!((t.width, t.height), (1, 2));
    assert_eq!(t.rgba, vec![1, 2, 3, 4, 5, 6, 7, 8]);
    // Missing .mtl -> no texture, not an error.
    std::fs::write(
        dir.join("n.obj"),
        "mtllib none.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
    )
    .expect("obj");
    assert!(load_mesh(&dir.join("n.obj"))
        .expect("load")
        .texture
        .is_none());
    // Existing .mtl naming a missing image -> error naming the image.
    std::fs::write(dir.join("bad.mtl"), "newmtl a\nmap_Kd gone.png\n").expect("mtl");
    std::fs::write(
        dir.join("b.obj"),
        "mtllib bad.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nusemtl a\nf 1/1 2/1 3/1\n",
    )
    .expect("obj");
    let e = load_mesh(&dir.join("b.obj")).expect_err("missing image");
    assert!(e.to_string().contains("gone.png"), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}

fn expect_err(text: &str, needle: &str) {
    match load_obj_from_bytes(text.as_bytes(), Path::new("bad.obj")) {
        Ok(_) => panic!("expected error containing {needle:?}"),
        Err(e) => {
            let s = e.to_string();
            assert!(
                s.contains("bad.obj") && s.contains(needle),
                "{s:?} lacks {needle:?}"
            );
        }
    }
}

#[test]
fn malformed_obj() {
    expect_err("v 0 0 0\nv 1 0 0\nf 1 2 3\n", "line 3");
    expect_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "out of range");
    expect_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 0\n", "out of range");
    expect_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n", "out of range");
    expect_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/5 2 3\n", "texcoord index");
    expect_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1//2 2 3\n", "normal index");
    expect_err("v 0 0 0\nv 1 0 0\nf 1 2\n", "cannot be triangulated");
    expect_err("v 0 nan 0\n", "non-finite");
    expect_err("v 0 inf 0\n", "line 1");
    expect_err("v 0 0\n", "missing z");
    expect_err("v 0 0 zz\n", "cannot parse");
    expect_err("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", "bad vertex index");
    match load_obj_from_bytes(&[b'v', b' ', 0xff, 0xfe], Path::new("bad.obj")) {
        Err(e) => assert!(e.to_string().contains("UTF-8")),
        Ok(_) => panic!("invalid UTF-8 accepted"),
    }
}

#[test]
fn truncations_never_panic() {
    let text = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvn 0 0 1\nf 1/1/1 2/2/1 3/1/1\n";
    for cut in 0..text.len() {
        let _ = load_obj_from_bytes(&text[..cut], p());
    }
}
