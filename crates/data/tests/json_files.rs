//! BOP JSON parsing, writing and malformed-input tests.

use crate::common;

use std::collections::BTreeMap;
use std::path::Path;

use dpod_data::{
    load_scene_camera, load_scene_gt, load_scene_gt_info, load_test_targets, parse_camera,
    parse_scene_camera, parse_scene_gt, parse_scene_gt_info, parse_test_targets, to_json_string,
    write_camera, write_scene_camera, write_scene_gt, write_scene_gt_info, write_test_targets,
    CameraInfo, DataError, GtInfo, GtPose, SceneCamera, TestTarget,
};

fn gt() -> BTreeMap<u32, Vec<GtPose>> {
    let mut m = BTreeMap::new();
    m.insert(
        10,
        vec![GtPose {
            cam_r_m2c: [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0],
            cam_t_m2c: [1.5, -2.25, 1000.125],
            obj_id: 5,
        }],
    );
    m.insert(2, vec![]);
    m
}

fn gt_info() -> BTreeMap<u32, Vec<GtInfo>> {
    let mut m = BTreeMap::new();
    m.insert(
        3,
        vec![
            GtInfo {
                bbox_obj: [388, 164, 34, 45],
                bbox_visib: [-1, -1, -1, -1],
                px_count_all: 1127,
                px_count_valid: 1105,
                px_count_visib: 0,
                visib_fract: 0.0,
            },
            GtInfo {
                bbox_obj: [0, 0, 640, 480],
                bbox_visib: [1, 2, 3, 4],
                px_count_all: 4330,
                px_count_valid: 4283,
                px_count_visib: 4165,
                visib_fract: 0.9618937644341802,
            },
        ],
    );
    m
}

fn cams() -> BTreeMap<u32, SceneCamera> {
    let mut m = BTreeMap::new();
    let k = [
        572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0,
    ];
    m.insert(
        1,
        SceneCamera {
            cam_k: k,
            depth_scale: 0.1,
            cam_r_w2c: None,
            cam_t_w2c: None,
        },
    );
    m.insert(
        11,
        SceneCamera {
            cam_k: k,
            depth_scale: 1.0,
            cam_r_w2c: Some([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
            cam_t_w2c: Some([0.0, 0.0, 5.0]),
        },
    );
    m
}

#[test]
fn write_read_roundtrips_with_bop_keys() {
    let dir = common::temp_dir("json_rt");
    let p = dir.join("scene_gt.json");
    write_scene_gt(&p, &gt()).expect("write");
    let text = std::fs::read_to_string(&p).expect("read");
    assert!(
        text.contains("\"cam_R_m2c\"")
            && text.contains("\"cam_t_m2c\"")
            && text.contains("\"obj_id\"")
    );
    // Numeric key order ("2" before "10").
    assert!(text.find("\"2\"").expect("2") < text.find("\"10\"").expect("10"));
    assert_eq!(load_scene_gt(&p).expect("load"), gt());

    let p = dir.join("scene_gt_info.json");
    write_scene_gt_info(&p, &gt_info()).expect("write");
    let text = std::fs::read_to_string(&p).expect("read");
    for k in [
        "bbox_obj",
        "bbox_visib",
        "px_count_all",
        "px_count_valid",
        "px_count_visib",
        "visib_fract",
    ] {
        assert!(text.contains(&format!("\"{k}\"")), "{k}");
    }
    assert_eq!(load_scene_gt_info(&p).expect("load"), gt_info());

    let p = dir.join("scene_camera.json");
    write_scene_camera(&p, &cams()).expect("write");
    let text = std::fs::read_to_string(&p).expect("read");
    assert!(
        text.contains("\"cam_K\"")
            && text.contains("\"cam_R_w2c\"")
            && text.contains("\"cam_t_w2c\"")
    );
    assert_eq!(text.matches("cam_R_w2c").count(), 1, "None is omitted");
    assert_eq!(load_scene_camera(&p).expect("load"), cams());

    let targets = vec![
        TestTarget {
            im_id: 3,
            inst_count: 1,
            obj_id: 5,
            scene_id: 2,
        },
        TestTarget {
            im_id: 4,
            inst_count: 2,
            obj_id: 1,
            scene_id: 2,
        },
    ];
    let p = dir.join("test_targets_bop19.json");
    write_test_targets(&p, &targets).expect("write");
    assert_eq!(load_test_targets(&p).expect("load"), targets);

    let cam = CameraInfo {
        cx: 325.2611,
        cy: 242.04899,
        depth_scale: 1.0,
        fx: 572.4114,
        fy: 573.57043,
        height: 480,
        width: 640,
    };
    let p = dir.join("camera.json");
    write_camera(&p, &cam).expect("write");
    let back = parse_camera(&std::fs::read_to_string(&p).expect("read"), &p).expect("parse");
    assert_eq!(back, cam);
    assert_eq!(cam.k()[2], 325.2611);
    let tmp_left = std::fs::read_dir(&dir)
        .expect("dir")
        .filter_map(Result::ok)
        .any(|e| e.file_name().to_string_lossy().ends_with(".tmp"));
    assert!(!tmp_left, "temporary files left behind");
    let _ = std::fs::remove_dir_all(dir);
}

fn err_text(r: Result<impl std::fmt::Debug, DataError>) -> String {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(e) => {
            let s = e.to_string();
            assert!(s.contains("f.json"), "error does not name the file: {s}");
            s
        }
    }
}

fn f() -> &'static Path {
    Path::new("f.json")
}

#[test]
fn truncated_json_every_cut() {
    let texts = [
        to_json_string(&gt()),
        to_json_string(&gt_info()),
        to_json_string(&cams()),
    ];
    for t in &texts {
        let t = t.trim_end();
        for cut in 0..t.len() - 1 {
            // Every strict prefix of a JSON object is invalid JSON.
            let prefix = &t[..cut];
            assert!(
                matches!(parse_scene_gt(prefix, f()), Err(DataError::Json { .. })),
                "cut {cut}"
            );
            assert!(parse_scene_gt_info(prefix, f()).is_err());
            assert!(parse_scene_camera(prefix, f()).is_err());
        }
    }
    let s = err_text(parse_test_targets("[{\"im_id\": 3,", f()));
    assert!(s.contains("line 1"), "{s}");
}

#[test]
fn wrong_types_and_missing_keys_name_the_key() {
    let s = err_text(parse_scene_gt(
        r#"{"3":[{"cam_R_m2c":[1,0,0,0,1,0,0,0,1],"cam_t_m2c":[0,0,1]}]}"#,
        f(),
    ));
    assert!(
        s.contains("\"3\"[0].obj_id") && s.contains("missing"),
        "{s}"
    );
    let s = err_text(parse_scene_gt(
        r#"{"3":[{"cam_R_m2c":[1,0,0,0,1,0,0,0],"cam_t_m2c":[0,0,1],"obj_id":1}]}"#,
        f(),
    ));
    assert!(s.contains("cam_R_m2c") && s.contains("expected 9"), "{s}");
    let s = err_text(parse_scene_gt(
        r#"{"3":[{"cam_R_m2c":[1,0,0,0,1,0,0,0,"x"],"cam_t_m2c":[0,0,1],"obj_id":1}]}"#,
        f(),
    ));
    assert!(s.contains("cam_R_m2c[8]") && s.contains("number"), "{s}");
    let s = err_text(parse_scene_gt(
        r#"{"3":[{"cam_R_m2c":[1,0,0,0,1,0,0,0,1],"cam_t_m2c":[0,0,1],"obj_id":-1}]}"#,
        f(),
    ));
    assert!(s.contains("obj_id") && s.contains("out of range"), "{s}");
    let s = err_text(parse_scene_gt(
        r#"{"3":[{"cam_R_m2c":[1,0,0,0,1,0,0,0,1],"cam_t_m2c":[0,0,1],"obj_id":1.5}]}"#,
        f(),
    ));
    assert!(s.contains("obj_id") && s.contains("integer"), "{s}");
    let s = err_text(parse_scene_gt(r#"{"3":{"obj_id":1}}"#, f()));
    assert!(s.contains("\"3\"") && s.contains("array"), "{s}");
    let s = err_text(parse_scene_gt(r#"{"abc":[]}"#, f()));
    assert!(s.contains("\"abc\"") && s.contains("not an id"), "{s}");
    let s = err_text(parse_scene_gt("[]", f()));
    assert!(s.contains("top level"), "{s}");

    let s = err_text(parse_scene_camera(
        r#"{"1":{"cam_K":[1,0,0,0,1,0,0,0,1]}}"#,
        f(),
    ));
    assert!(
        s.contains("\"1\".depth_scale") && s.contains("missing"),
        "{s}"
    );
    let s = err_text(parse_scene_camera(
        r#"{"1":{"cam_K":[1,0,0,0,1,0,0,0,1],"depth_scale":0}}"#,
        f(),
    ));
    assert!(s.contains("depth_scale") && s.contains("positive"), "{s}");
    let s = err_text(parse_scene_camera(
        r#"{"1":{"cam_K":[1,0,0,0,1,0,0,0,1],"depth_scale":1,"cam_t_w2c":[1,2]}}"#,
        f(),
    ));
    assert!(s.contains("cam_t_w2c"), "{s}");

    let s = err_text(parse_scene_gt_info(
        r#"{"1":[{"bbox_obj":[1,2,3,4],"bbox_visib":[1,2,3,4],"px_count_all":1,"px_count_valid":1,"px_count_visib":"1","visib_fract":1}]}"#,
        f(),
    ));
    assert!(s.contains("px_count_visib"), "{s}");
    let s = err_text(parse_scene_gt_info(
        r#"{"1":[{"bbox_obj":[1,2,3,4],"bbox_visib":[1,2,3,4],"px_count_all":1,"px_count_valid":1,"px_count_visib":1}]}"#,
        f(),
    ));
    assert!(
        s.contains("\"1\"[0].visib_fract") && s.contains("missing"),
        "{s}"
    );
    let s = err_text(parse_scene_gt_info(
        r#"{"1":[{"bbox_obj":[1,2,3.5,4],"bbox_visib":[1,2,3,4],"px_count_all":1,"px_count_valid":1,"px_count_visib":1,"visib_fract":1}]}"#,
        f(),
    ));
    assert!(s.contains("bbox_obj[2]"), "{s}");

    let s = err_text(parse_camera(
        r#"{"cx":1,"cy":1,"fx":1,"fy":1,"width":640,"height":480}"#,
        f(),
    ));
    assert!(s.contains("depth_scale") && s.contains("missing"), "{s}");
    let s = err_text(parse_camera(
        r#"{"cx":1,"cy":1,"fx":1,"fy":1,"width":"640","height":480,"depth_scale":1}"#,
        f(),
    ));
    assert!(s.contains("width"), "{s}");

    let s = err_text(parse_test_targets(
        r#"[{"im_id":3,"inst_count":1,"obj_id":1}]"#,
        f(),
    ));
    assert!(s.contains("[0].scene_id") && s.contains("missing"), "{s}");
    let s = err_text(parse_test_targets(r#"{"im_id":3}"#, f()));
    assert!(s.contains("array"), "{s}");

    // Extra keys are allowed (BOP files carry more than we read).
    let c = parse_scene_camera(
        r#"{"1":{"cam_K":[1,0,0,0,1,0,0,0,1],"depth_scale":1,"elev":45,"mode":0}}"#,
        f(),
    )
    .expect("extra ok");
    assert_eq!(c.len(), 1);
    // Integral floats are accepted for integer fields.
    let t = parse_test_targets(
        r#"[{"im_id":3.0,"inst_count":1,"obj_id":1,"scene_id":2}]"#,
        f(),
    )
    .expect("3.0 ok");
    assert_eq!(t[0].im_id, 3);
}

#[test]
fn missing_file_is_io_error() {
    match load_scene_gt(Path::new("/nonexistent/scene_gt.json")) {
        Err(DataError::Io { path, .. }) => assert!(path.ends_with("scene_gt.json")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn invalid_values_are_refused_naming_file_key_and_value() {
    // Camera matrices: an all-zero or negative-focal K gave "0 poses" with exit 0.
    let cam = |k: &str| format!(r#"{{"4":{{"cam_K":{k},"depth_scale":1}}}}"#);
    let s = err_text(parse_scene_camera(&cam("[0,0,0,0,0,0,0,0,0]"), f()));
    assert!(
        s.contains("\"4\".cam_K") && s.contains("fx = K[0][0] = 0 must be positive"),
        "{s}"
    );
    let s = err_text(parse_scene_camera(
        &cam("[500,0,320,0,-500,240,0,0,1]"),
        f(),
    ));
    assert!(s.contains("cam_K") && s.contains("-500"), "{s}");
    let s = err_text(parse_scene_camera(&cam("[500,0,320,0,500,240,0,0,0]"), f()));
    assert!(s.contains("cam_K") && s.contains("[0, 0, 1]"), "{s}");
    let s = err_text(parse_scene_camera(&cam("[500,0,320,0,500,240,1,0,1]"), f()));
    assert!(s.contains("cam_K"), "{s}");
    let s = err_text(parse_scene_camera(
        r#"{"4":{"cam_K":[500,0,320,0,500,240,0,0,1],"depth_scale":-0.1}}"#,
        f(),
    ));
    assert!(s.contains("\"4\".depth_scale") && s.contains("-0.1"), "{s}");
    let s = err_text(parse_scene_camera(
        r#"{"4":{"cam_K":[500,0,320,0,500,240,0,0,1],"depth_scale":1,"cam_R_w2c":[2,0,0,0,1,0,0,0,1]}}"#,
        f(),
    ));
    assert!(
        s.contains("\"4\".cam_R_w2c") && s.contains("not a rotation"),
        "{s}"
    );
    let s = err_text(parse_camera(
        r#"{"cx":1,"cy":1,"fx":-3,"fy":1,"width":640,"height":480,"depth_scale":1}"#,
        f(),
    ));
    assert!(s.contains("fx") && s.contains("-3"), "{s}");
    let s = err_text(parse_camera(
        r#"{"cx":1,"cy":1,"fx":3,"fy":1,"width":0,"height":480,"depth_scale":1}"#,
        f(),
    ));
    assert!(s.contains("width") && s.contains("positive"), "{s}");

    // Ground-truth rotations: 1.05 R is not a rotation; nor is a reflection.
    let s = err_text(parse_scene_gt(
        r#"{"3":[{"cam_R_m2c":[1.05,0,0,0,1.05,0,0,0,1.05],"cam_t_m2c":[0,0,1],"obj_id":1}]}"#,
        f(),
    ));
    assert!(
        s.contains("\"3\"[0].cam_R_m2c") && s.contains("not a rotation") && s.contains("1.05"),
        "{s}"
    );
    let s = err_text(parse_scene_gt(
        r#"{"3":[{"cam_R_m2c":[-1,0,0,0,1,0,0,0,1],"cam_t_m2c":[0,0,1],"obj_id":1}]}"#,
        f(),
    ));
    assert!(s.contains("det = -1"), "{s}");

    // Boxes: negative sizes are refused, BOP's [-1, -1, -1, -1] (invisible) is not.
    let info = |b: &str, fract: &str| {
        format!(
            r#"{{"1":[{{"bbox_obj":{b},"bbox_visib":[-1,-1,-1,-1],"px_count_all":1,"px_count_valid":1,"px_count_visib":0,"visib_fract":{fract}}}]}}"#
        )
    };
    let s = err_text(parse_scene_gt_info(&info("[1,2,-3,4]", "0"), f()));
    assert!(
        s.contains("\"1\"[0].bbox_obj") && s.contains("[1, 2, -3, 4]"),
        "{s}"
    );
    let s = err_text(parse_scene_gt_info(&info("[1,2,3,4]", "1.5"), f()));
    assert!(s.contains("visib_fract") && s.contains("1.5"), "{s}");
    assert!(parse_scene_gt_info(&info("[1,2,3,4]", "0"), f()).is_ok());
}
