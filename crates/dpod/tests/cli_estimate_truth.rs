//! `dpod estimate --correspondence-errors` renders every object of the dataset as the ground
//! truth, not only those with a network: an annotated object without a network still occludes
//! the others, so a crop's figures do not depend on which networks run. The eggbox's crops of
//! three real LM-O images (two of them with the eggbox partly hidden behind other annotated
//! objects) measured with its network alone and with all eight give the same rows.
use std::path::{Path, PathBuf};
use std::process::Command;

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 path")
}

/// The `corr_err_mm` rows of `dpod estimate --correspondence-errors` with `networks`.
fn correspondence_rows(lmo: &Path, dir: &Path, name: &str, networks: &Path, dets: &Path) -> String {
    let out = dir.join(format!("{name}.csv"));
    let corr = dir.join(format!("{name}_corr.csv"));
    let o = Command::new(env!("CARGO_BIN_EXE_dpod"))
        .args([
            "estimate",
            "--dataset",
            s(lmo),
            "--split",
            "test",
            "--models",
            s(networks),
            "--variant",
            "rgb",
            "--detections",
            s(dets),
            "--out",
            s(&out),
            "--correspondence-errors",
            s(&corr),
        ])
        .output()
        .expect("dpod runs");
    assert!(
        o.status.success(),
        "{name}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::read_to_string(&corr).unwrap()
}

#[test]
fn crop_figures_do_not_depend_on_which_networks_run() {
    let Some(data) = crate::data_dir() else {
        return;
    };
    let lmo = data.join("lmo");
    let root = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    let dir = std::env::temp_dir().join(format!("dpod-estimate-truth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // The eggbox's visible boxes in images 3, 47 and 64 of scene 2 as the detections.
    let info: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(lmo.join("test/000002/scene_gt_info.json")).unwrap(),
    )
    .unwrap();
    let gt: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(lmo.join("test/000002/scene_gt.json")).unwrap(),
    )
    .unwrap();
    let mut dets = Vec::new();
    for im in [3, 47, 64] {
        let key = im.to_string();
        let k = gt[&key]
            .as_array()
            .unwrap()
            .iter()
            .position(|g| g["obj_id"] == 10)
            .expect("the eggbox is annotated");
        let b = &info[&key][k]["bbox_visib"];
        dets.push(serde_json::json!({
            "scene_id": 2, "image_id": im, "category_id": 10, "bbox": b, "score": 1.0
        }));
    }
    let dets_path = dir.join("eggbox_boxes.json");
    std::fs::write(&dets_path, serde_json::to_string(&dets).unwrap()).unwrap();
    let alone = dir.join("eggbox_alone.json");
    let model = root.join("assets/lmo/cenet/obj_000010/model.safetensors");
    std::fs::write(
        &alone,
        serde_json::json!({ "networks": { "10": s(&model) } }).to_string(),
    )
    .unwrap();
    let all = root.join("assets/lmo/cenet/networks.json");
    let a = correspondence_rows(&lmo, &dir, "alone", &alone, &dets_path);
    let b = correspondence_rows(&lmo, &dir, "all", &all, &dets_path);
    assert_eq!(a.lines().count(), 4, "a header and three crops: {a}");
    assert_eq!(
        a, b,
        "the eggbox's crop figures with its network alone and with all eight"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
