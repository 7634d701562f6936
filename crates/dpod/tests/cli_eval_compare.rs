//! `dpod eval --baseline`: on the real LM-O test targets, results holding the ground-truth
//! pose of every target in the even-numbered images against results holding them in every
//! fourth image. The comparison's point figures are the two runs' own AR (each evaluated
//! alone), the candidate's gain has an interval above zero, the baseline against itself
//! differs by nothing, and the median correspondence error's comparison reads both files.
use std::path::{Path, PathBuf};
use std::process::Command;

fn lmo() -> Option<PathBuf> {
    crate::data_dir().map(|d| d.join("lmo"))
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// A results CSV with the ground-truth pose of every annotated instance of the images whose
/// index (in `scene_gt.json`'s order) `keep` accepts, and the matching correspondence-error
/// CSV (`error` mm for each).
fn truth_results(lmo: &Path, dir: &Path, name: &str, keep: &dyn Fn(usize) -> bool, error: f64) {
    let gt_path = lmo.join("test/000002/scene_gt.json");
    let gt: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&gt_path).unwrap()).unwrap();
    let mut ims: Vec<u32> = gt.keys().map(|k| k.parse().unwrap()).collect();
    ims.sort_unstable();
    let mut csv = String::from("scene_id,im_id,obj_id,score,R,t,time\n");
    let mut corr = String::from("scene_id,im_id,obj_id,corr_err_mm\n");
    for (i, im) in ims.iter().enumerate().filter(|(i, _)| keep(*i)) {
        for inst in gt[&im.to_string()].as_array().unwrap() {
            let nums = |k: &str| -> String {
                let v: Vec<String> = inst[k]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap().to_string())
                    .collect();
                v.join(" ")
            };
            let obj = inst["obj_id"].as_u64().unwrap();
            csv += &format!(
                "2,{im},{obj},1.0,{},{},0.5\n",
                nums("cam_R_m2c"),
                nums("cam_t_m2c")
            );
            corr += &format!("2,{im},{obj},{}\n", error + (i % 3) as f64);
        }
    }
    std::fs::write(dir.join(format!("{name}.csv")), csv).unwrap();
    std::fs::write(dir.join(format!("{name}_corr.csv")), corr).unwrap();
}

fn eval(lmo: &Path, dir: &Path, name: &str, extra: &[&str]) -> serde_json::Value {
    let out = dir.join(format!("{name}_eval.json"));
    let results = dir.join(format!("{name}.csv"));
    let o = Command::new(env!("CARGO_BIN_EXE_dpod"))
        .args([
            "eval",
            "--dataset",
            s(lmo),
            "--split",
            "test",
            "--results",
            s(&results),
            "--out",
            s(&out),
            "--no-vsd",
        ])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "dpod eval failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap()
}

#[test]
fn eval_compares_two_runs_by_the_paired_bootstrap() {
    let Some(lmo) = lmo() else { return };
    let dir = std::env::temp_dir().join(format!("dpod-eval-compare-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    truth_results(&lmo, &dir, "quarter", &|i| i % 4 == 0, 30.0);
    truth_results(&lmo, &dir, "half", &|i| i % 2 == 0, 20.0);
    let quarter = eval(&lmo, &dir, "quarter", &[]);
    let half_alone = eval(&lmo, &dir, "half", &[]);
    let base = dir.join("quarter.csv");
    let base_corr = dir.join("quarter_corr.csv");
    let half_corr = dir.join("half_corr.csv");
    let half = eval(
        &lmo,
        &dir,
        "half",
        &[
            "--baseline",
            s(&base),
            "--correspondences",
            s(&half_corr),
            "--baseline-correspondences",
            s(&base_corr),
        ],
    );
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    let c = &half["comparison"];
    let (ar_q, ar_h) = (f(&quarter["ar"]), f(&half_alone["ar"]));
    assert!(ar_q > 0.1 && ar_h > ar_q + 0.1, "{ar_q} {ar_h}");
    assert!((f(&c["overall"]["baseline"]) - ar_q).abs() < 1e-12);
    assert!((f(&c["overall"]["candidate"]) - ar_h).abs() < 1e-12);
    assert!(f(&c["overall"]["low"]) > 0.0, "{}", c["overall"]);
    assert_eq!(f(&c["overall"]["share_above"]), 1.0);
    assert_eq!(c["images"].as_u64(), Some(50));
    for (obj, d) in c["per_object"].as_object().unwrap() {
        let own = f(&half_alone["per_object"][obj]["ar"]);
        assert!((f(&d["candidate"]) - own).abs() < 1e-12, "object {obj}");
    }
    // Errors 10 mm lower on the candidate's instances (plus the same 0-2 mm pattern).
    let m = &c["correspondence"]["overall"];
    assert!(f(&m["delta"]) < -5.0 && f(&m["high"]) < 0.0, "{m}");
    // The baseline against itself.
    let same = eval(&lmo, &dir, "quarter", &["--baseline", s(&base)]);
    let o = &same["comparison"]["overall"];
    assert_eq!(
        (f(&o["delta"]), f(&o["low"]), f(&o["high"])),
        (0.0, 0.0, 0.0)
    );
    assert!(same["comparison"].get("correspondence").is_none());
    // Without a baseline the report has no comparison.
    assert!(quarter.get("comparison").is_none());
    let _ = std::fs::remove_dir_all(&dir);
}
