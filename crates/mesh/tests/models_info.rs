//! models_info.json and ModelInfo tests.

use crate::common;

use std::collections::BTreeMap;
use std::path::Path;

use dpod_mesh::{
    diameter, load_models_info, models_info_to_string, parse_models_info, write_models_info,
    ContinuousSymmetry, Mesh, ModelInfo, ModelsInfoError,
};

fn sample() -> BTreeMap<u32, ModelInfo> {
    let mut m = BTreeMap::new();
    m.insert(
        2,
        ModelInfo {
            diameter: 10.5,
            min: [-1.0, -2.0, -3.25],
            size: [2.0, 4.0, 6.5],
            symmetries_discrete: vec![[
                -1.0, 0.0, 0.0, 0.1, 0.0, -1.0, 0.0, 0.2, 0.0, 0.0, 1.0, 0.3, 0.0, 0.0, 0.0, 1.0,
            ]],
            symmetries_continuous: vec![ContinuousSymmetry {
                axis: [0.0, 0.0, 1.0],
                offset: [0.0, 0.0, 0.0],
            }],
        },
    );
    m.insert(
        10,
        ModelInfo {
            diameter: 1.0,
            min: [0.0; 3],
            size: [1.0; 3],
            symmetries_discrete: vec![],
            symmetries_continuous: vec![],
        },
    );
    m
}

#[test]
fn write_and_read_back() {
    let dir = common::temp_dir("models_info");
    let path = dir.join("models_info.json");
    write_models_info(&path, &sample()).expect("write");
    let text = std::fs::read_to_string(&path).expect("read");
    assert!(
        text.contains("\"min_x\"")
            && text.contains("\"size_z\"")
            && text.contains("\"symmetries_discrete\"")
    );
    let v: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert!(
        v["10"].get("symmetries_discrete").is_none(),
        "empty lists are omitted"
    );
    assert_eq!(v["2"]["symmetries_continuous"][0]["axis"][2], 1.0);
    assert_eq!(load_models_info(&path).expect("read"), sample());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn nocs_frame() {
    let m = &sample()[&2];
    assert_eq!(m.nocs_min_size(), ([-1.0, -2.0, -3.25], [2.0, 4.0, 6.5]));
    assert_eq!(m.to_nocs([-1.0, -2.0, -3.25]), [0.0; 3]);
    assert_eq!(m.to_nocs([1.0, 2.0, 3.25]), [1.0; 3]);
    assert_eq!(m.from_nocs([0.5; 3]), [0.0, 0.0, 0.0]);
    assert_eq!(m.max(), [1.0, 2.0, 3.25]);
}

fn expect_err(text: &str, needles: &[&str]) {
    match parse_models_info(text, Path::new("mi.json")) {
        Ok(_) => panic!("expected error for {text}"),
        Err(e) => {
            let s = e.to_string();
            assert!(s.contains("mi.json"), "{s}");
            for n in needles {
                assert!(s.contains(n), "{s:?} lacks {n:?}");
            }
        }
    }
}

#[test]
fn malformed_models_info() {
    let good = models_info_to_string(&sample());
    for cut in [0, 1, good.len() / 3, good.len() - 3] {
        match parse_models_info(&good[..cut], Path::new("mi.json")) {
            Err(ModelsInfoError::Json { .. }) => {}
            other => panic!("truncation at {cut}: {other:?}"),
        }
    }
    let full = r#""diameter":1,"min_x":0,"min_y":0,"min_z":0,"size_x":1,"size_y":1"#;
    expect_err(
        &format!(r#"{{"3":{{{full}}}}}"#),
        &["object 3", "size_z", "missing"],
    );
    expect_err(
        &format!(r#"{{"3":{{{full},"size_z":"big"}}}}"#),
        &["object 3", "size_z", "number"],
    );
    expect_err(
        &format!(r#"{{"x3":{{{full},"size_z":1}}}}"#),
        &["object x3", "not an object id"],
    );
    expect_err(
        &format!(r#"{{"3":{{{full},"size_z":1,"symmetries_discrete":[[1,0,0]]}}}}"#),
        &["symmetries_discrete[0]", "16"],
    );
    expect_err(
        &format!(r#"{{"3":{{{full},"size_z":1,"symmetries_continuous":[{{"axis":[0,0,1]}}]}}}}"#),
        &["symmetries_continuous[0].offset", "missing"],
    );
    expect_err("[1,2]", &["top level"]);
    expect_err(r#"{"1": 5}"#, &["object 1", "entry must be an object"]);
    let e = load_models_info(Path::new("/nonexistent/mi.json")).expect_err("missing file");
    assert!(matches!(e, ModelsInfoError::Io { .. }));
}

#[test]
fn diameter_matches_brute_force() {
    let mut rng = common::Rng(12345);
    for n in [2usize, 3, 10, 200, 1500] {
        let pts: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                [
                    rng.f32() * 100.0 - 30.0,
                    rng.f32() * 50.0,
                    rng.f32() * 10.0 - 5.0,
                ]
            })
            .collect();
        let mut best = 0.0f64;
        for i in 0..n {
            for j in i + 1..n {
                let d: f64 = (0..3)
                    .map(|k| (f64::from(pts[i][k]) - f64::from(pts[j][k])).powi(2))
                    .sum();
                best = best.max(d.sqrt());
            }
        }
        assert!((diameter(&pts) - best).abs() < 1e-9, "n={n}");
    }
    assert_eq!(diameter(&[]), 0.0);
    assert_eq!(diameter(&[[1.0, 2.0, 3.0]]), 0.0);
}

#[test]
fn from_mesh_box() {
    let mut positions = Vec::new();
    for i in 0..8 {
        positions.push([
            (i & 1) as f32 * 3.0 - 1.0,
            ((i >> 1) & 1) as f32 * 4.0,
            ((i >> 2) & 1) as f32 * 12.0 + 2.0,
        ]);
    }
    let m = Mesh {
        positions,
        triangles: vec![[0, 1, 2]],
        ..Mesh::default()
    };
    let info = ModelInfo::from_mesh(&m);
    assert_eq!(info.min, [-1.0, 0.0, 2.0]);
    assert_eq!(info.size, [3.0, 4.0, 12.0]);
    assert!((info.diameter - 13.0).abs() < 1e-9);
    assert!(info.symmetries_discrete.is_empty());
}

#[test]
fn invalid_values_are_refused_naming_file_key_and_value() {
    let entry = |diameter: &str, extra: &str| {
        format!(
            r#"{{"7":{{"diameter":{diameter},"min_x":-1,"min_y":-2,"min_z":-3,"size_x":2,"size_y":4,"size_z":6{extra}}}}}"#
        )
    };
    // A negative diameter made `dpod eval` report perfect scores.
    expect_err(
        &entry("-5", ""),
        &["mi.json", "object 7", "diameter", "positive", "-5"],
    );
    expect_err(&entry("0", ""), &["object 7", "diameter", "got 0"]);
    let negative_size = r#"{"7":{"diameter":3,"min_x":-1,"min_y":-2,"min_z":-3,"size_x":2,"size_y":-4,"size_z":6}}"#;
    expect_err(negative_size, &["object 7", "size_y", "non-negative", "-4"]);
    // 1.05 · identity is not a rotation.
    expect_err(
        &entry(
            "3",
            r#","symmetries_discrete":[[1.05,0,0,0,0,1.05,0,0,0,0,1.05,0,0,0,0,1]]"#,
        ),
        &[
            "object 7",
            "symmetries_discrete[0]",
            "not a rotation",
            "1.05",
        ],
    );
    // A reflection (det -1) is not a rotation either.
    expect_err(
        &entry(
            "3",
            r#","symmetries_discrete":[[-1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]]"#,
        ),
        &["symmetries_discrete[0]", "det = -1"],
    );
    expect_err(
        &entry(
            "3",
            r#","symmetries_continuous":[{"axis":[0,0,0],"offset":[0,0,0]}]"#,
        ),
        &["symmetries_continuous[0].axis", "non-zero", "[0, 0, 0]"],
    );
    // Valid symmetries pass.
    let ok = entry(
        "3",
        r#","symmetries_discrete":[[-1,0,0,0,0,-1,0,0,0,0,1,0,0,0,0,1]],"symmetries_continuous":[{"axis":[0,0,2],"offset":[0,0,0]}]"#,
    );
    assert!(parse_models_info(&ok, Path::new("mi.json")).is_ok());
}
