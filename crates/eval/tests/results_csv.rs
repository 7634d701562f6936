//! Bad results CSVs (`dpod eval --results`, `dpod refine --estimates`) are refused with the
//! file, the line, the field and the value.
use std::path::Path;

use dpod_eval::{load_results, parse_results};

fn err(text: &str) -> String {
    let e = format!(
        "{:#}",
        parse_results(text, Path::new("res.csv")).unwrap_err()
    );
    assert!(e.contains("res.csv"), "no file name: {e}");
    e
}

const HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time\n";

#[test]
fn scaled_rotation_is_refused() {
    // 1.05 R used to be scored as a perfect estimate.
    let e = err(&format!(
        "{HEADER}2,3,5,0.5,1.05 0 0 0 1.05 0 0 0 1.05,1 2 300,-1\n"
    ));
    assert!(
        e.contains("res.csv:2") && e.contains("R: not a rotation") && e.contains("1.05"),
        "{e}"
    );
    let e = err("2,3,5,0.5,-1 0 0 0 1 0 0 0 1,1 2 300,-1\n");
    assert!(e.contains("res.csv:1") && e.contains("det = -1"), "{e}");
    // A rotation written with 6 decimals is fine.
    let ok = "2,3,5,0.5,0.707107 -0.707107 0 0.707107 0.707107 0 0 0 1,1 2 300,-1\n";
    assert_eq!(parse_results(ok, Path::new("res.csv")).unwrap().len(), 1);
}

#[test]
fn non_finite_values_are_refused() {
    let e = err("2,3,5,0.5,1 0 0 0 1 0 0 0 1,1 inf 300,-1\n");
    assert!(e.contains("t: non-finite value inf"), "{e}");
    let e = err("2,3,5,NaN,1 0 0 0 1 0 0 0 1,1 2 300,-1\n");
    assert!(e.contains("score: non-finite value NaN"), "{e}");
    let e = err("2,3,5,0.5,1 0 0 0 1 0 0 0 nan,1 2 300,-1\n");
    assert!(e.contains("R: non-finite value NaN"), "{e}");
    let e = err("2,3,5,0.5,1 0 0 0 1 0 0 0 1,1 2 300,inf\n");
    assert!(e.contains("time: non-finite value inf"), "{e}");
}

#[test]
fn empty_results_are_refused() {
    for text in [
        "",
        HEADER,
        "\n\n",
        "scene_id,im_id,obj_id,score,R,t,time\n\n",
    ] {
        let e = err(text);
        assert!(e.contains("no estimates"), "{e}");
    }
    let dir = std::env::temp_dir().join(format!("dpod-eval-empty-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("empty.csv");
    std::fs::write(&p, HEADER).unwrap();
    let e = format!("{:#}", load_results(&p).unwrap_err());
    assert!(e.contains("empty.csv") && e.contains("no estimates"), "{e}");
    let _ = std::fs::remove_dir_all(dir);
}
