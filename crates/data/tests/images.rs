//! Image load/save tests.

use crate::common;

use std::path::Path;

use dpod_data::{
    expect_size, load_depth_mm, load_depth_mm_sized, load_gray16, load_mask, load_rgb,
    load_rgb_sized, save_depth_png_mm, save_gray16_png, save_mask_png, save_rgb_png, DataError,
    DepthImage, RgbImage,
};

#[test]
fn rgb_roundtrip() {
    let dir = common::temp_dir("rgb");
    let img = RgbImage {
        width: 3,
        height: 2,
        data: (0..18).map(|i| (i * 13) as u8).collect(),
    };
    let p = dir.join("a.png");
    save_rgb_png(&p, &img).expect("save");
    assert_eq!(load_rgb(&p).expect("load"), img);
    assert_eq!(img.get(2, 1), [195, 208, 221]);
    let bad = RgbImage {
        width: 3,
        height: 2,
        data: vec![0; 17],
    };
    assert!(matches!(
        save_rgb_png(&dir.join("b.png"), &bad),
        Err(DataError::Format { .. })
    ));
    assert!(!dir.join("b.png").exists());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn depth_roundtrip_rounding_and_clamping() {
    let dir = common::temp_dir("depth");
    let d = DepthImage {
        width: 4,
        height: 2,
        data: vec![
            0.0,
            1.4,
            1.6,
            1000.5,
            70000.0,
            -5.0,
            f32::NAN,
            f32::INFINITY,
        ],
    };
    let p = dir.join("d.png");
    save_depth_png_mm(&p, &d).expect("save");
    let (w, h, raw) = load_gray16(&p).expect("raw");
    assert_eq!((w, h), (4, 2));
    assert_eq!(raw, vec![0, 1, 2, 1001, 65535, 0, 0, 0]);
    let back = load_depth_mm(&p, 1.0).expect("load");
    assert_eq!(
        back.data,
        vec![0.0, 1.0, 2.0, 1001.0, 65535.0, 0.0, 0.0, 0.0]
    );
    assert_eq!(back.get(3, 0), 1001.0);
    // depth_scale 0.1 (YCB-V): value 1001 -> 100.1 mm.
    let s = load_depth_mm(&p, 0.1).expect("load");
    assert!((s.data[3] - 100.1).abs() < 1e-4);
    assert_eq!(s.data[0], 0.0);
    assert!(matches!(
        load_depth_mm(&p, 0.0),
        Err(DataError::Format { .. })
    ));
    // 8-bit PNG is not a depth map.
    let m = dir.join("m.png");
    save_mask_png(&m, 2, 1, &[true, false]).expect("mask");
    match load_depth_mm(&m, 1.0) {
        Err(DataError::Format { path, message }) => {
            assert!(path.ends_with("m.png"));
            assert!(message.contains("16-bit"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn mask_and_gray16() {
    let dir = common::temp_dir("mask");
    let p = dir.join("m.png");
    save_mask_png(&p, 3, 1, &[true, false, true]).expect("save");
    let img = image::open(&p).expect("open").into_luma8();
    assert_eq!(img.as_raw(), &vec![255, 0, 255]);
    assert_eq!(
        load_mask(&p).expect("load"),
        (3, 1, vec![true, false, true])
    );
    let g = dir.join("g.png");
    save_gray16_png(&g, 2, 2, &[0, 1, 256, 65535]).expect("save");
    assert_eq!(
        load_gray16(&g).expect("load"),
        (2, 2, vec![0, 1, 256, 65535])
    );
    assert!(matches!(
        save_gray16_png(&g, 3, 2, &[0; 4]),
        Err(DataError::Format { .. })
    ));
    assert!(matches!(
        save_mask_png(&p, 3, 2, &[true]),
        Err(DataError::Format { .. })
    ));
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn errors_name_the_file() {
    let dir = common::temp_dir("img_err");
    let p = dir.join("broken.png");
    std::fs::write(&p, b"\x89PNG\r\n\x1a\nthis is not a png").expect("write");
    match load_rgb(&p) {
        Err(e @ DataError::Image { .. }) => assert!(e.to_string().contains("broken.png")),
        other => panic!("{other:?}"),
    }
    // Truncated real PNG.
    let good = dir.join("good.png");
    save_rgb_png(
        &good,
        &RgbImage {
            width: 8,
            height: 8,
            data: vec![7; 192],
        },
    )
    .expect("save");
    let bytes = std::fs::read(&good).expect("read");
    for cut in [0, 8, 20, bytes.len() / 2, bytes.len() - 5] {
        std::fs::write(&p, &bytes[..cut]).expect("write");
        let e = load_rgb(&p).expect_err("truncated");
        assert!(e.to_string().contains("broken.png"), "{e}");
    }
    let e = load_rgb(Path::new("/nonexistent/x.png")).expect_err("missing");
    assert!(matches!(e, DataError::Io { .. }));
    // Saving into a missing directory fails with the file named.
    let e = save_mask_png(Path::new("/nonexistent/dir/m.png"), 1, 1, &[true]).expect_err("no dir");
    assert!(e.to_string().contains("/nonexistent/dir/m.png"), "{e}");
    let e = expect_size(Path::new("x.png"), (640, 480), (320, 240)).expect_err("size");
    assert!(
        e.to_string().contains("x.png") && e.to_string().contains("640x480"),
        "{e}"
    );
    assert!(expect_size(Path::new("x.png"), (1, 2), (1, 2)).is_ok());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn wrong_sizes_name_the_file() {
    let dir = common::temp_dir("sizes");
    let p = dir.join("000003.png");
    save_gray16_png(&p, 4, 2, &[1; 8]).expect("save");
    let e = load_depth_mm_sized(&p, 1.0, 640, 480).expect_err("wrong size");
    let s = e.to_string();
    assert!(
        s.contains("000003.png") && s.contains("4x2") && s.contains("640x480"),
        "{s}"
    );
    let e = load_rgb_sized(&p, 640, 480).expect_err("wrong size");
    assert!(e.to_string().contains("000003.png"), "{e}");
    let e = load_depth_mm(&p, f64::NAN).expect_err("bad scale");
    assert!(
        e.to_string().contains("000003.png") && e.to_string().contains("NaN"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(dir);
}
