//! End to end with the shipped demo model: a `dpod synth` scene of the demo object → crops →
//! the bundled CENet → PnP-RANSAC (RGB) or Kabsch-RANSAC on the depth (RGB + D-Kabsch) → BOP
//! results → `dpod eval`, as `dpod demo` runs it. The floors sit just below what the shipped
//! model measured on this scene (8 images, 16 instances, seed 101): RGB ADD(-S) recall 0.062
//! (1 of 16) and AR 0.488; RGB + D-Kabsch ADD(-S) 1.000 and AR 0.924 (see
//! `assets/demo/cenet/README.md`). With point-to-plane ICP against the rendered depth
//! (`--refine icp`) the same scene measured RGB ADD(-S) 0.438 / AR 0.507 and RGB + D-Kabsch
//! ADD(-S) 1.000 / AR 0.996.
use std::path::PathBuf;

use dpod::demo::{default_config, run_demo};
use dpod::pipeline::Variant;
use dpod_tests::gpu;

const ICP_RGB_ADD_FLOOR: f64 = 0.3;
const ICP_RGB_AR_FLOOR: f64 = 0.45;
const ICP_DKABSCH_ADD_FLOOR: f64 = 0.95;
const ICP_DKABSCH_AR_FLOOR: f64 = 0.95;

fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn the_shipped_demo_model_finds_the_demo_object() {
    let ctx = gpu();
    for (variant, icp, add_floor, ar_floor) in [
        (Variant::Rgb, false, 0.05, 0.4),
        (Variant::RgbDKabsch, false, 0.85, 0.8),
        (Variant::Rgb, true, ICP_RGB_ADD_FLOOR, ICP_RGB_AR_FLOOR),
        (
            Variant::RgbDKabsch,
            true,
            ICP_DKABSCH_ADD_FLOOR,
            ICP_DKABSCH_AR_FLOOR,
        ),
    ] {
        let mut cfg = default_config(&root());
        cfg.out = std::env::temp_dir().join(format!(
            "dpod-demo-test-{variant:?}-{icp}-{}",
            std::process::id()
        ));
        cfg.images = 8;
        cfg.seed = 101;
        cfg.variant = variant;
        cfg.icp = icp;
        let r = run_demo(&ctx, &cfg).unwrap();
        let posed = r.instances.iter().filter(|i| i.errors.is_some()).count();
        eprintln!(
            "{variant:?} (ICP {icp}): ADD(-S) recall {:.3}, AR {:.3}, {posed}/{} instances posed",
            r.report.add_recall,
            r.report.ar,
            r.instances.len()
        );
        assert!(
            r.report.add_recall >= add_floor,
            "{variant:?} (ICP {icp}): ADD(-S) recall {} below the floor {add_floor}",
            r.report.add_recall
        );
        assert!(
            r.report.ar >= ar_floor,
            "{variant:?} (ICP {icp}): AR {} below the floor {ar_floor}",
            r.report.ar
        );
        assert_eq!(r.overlays.len(), cfg.images);
        let _ = std::fs::remove_dir_all(&cfg.out);
    }
}

/// AR with the built-in detector's boxes (`assets/demo/detector`) must stay within this of the
/// AR with ground-truth boxes (the paper's "GT" vs "YOLO" rows) on the same scenes, RGB +
/// D-Kabsch: measured 0.924 with ground-truth boxes, 0.889 with the detector's.
const BUILTIN_AR_GAP: f64 = BUILTIN_GAP_MEASURED + 0.1;
const BUILTIN_GAP_MEASURED: f64 = 0.035;

#[test]
fn builtin_detections_against_ground_truth_boxes() {
    let ctx = gpu();
    let mut ar = Vec::new();
    for builtin in [false, true] {
        let mut cfg = default_config(&root());
        cfg.out = std::env::temp_dir().join(format!(
            "dpod-demo-test-det-{builtin}-{}",
            std::process::id()
        ));
        cfg.images = 8;
        cfg.seed = 101;
        cfg.variant = Variant::RgbDKabsch;
        cfg.builtin_detector = builtin;
        let r = run_demo(&ctx, &cfg).unwrap();
        let posed = r.instances.iter().filter(|i| i.errors.is_some()).count();
        eprintln!(
            "{} boxes: ADD(-S) recall {:.3}, AR {:.3}, {posed}/{} instances posed, detector {:.0} ms \
             per image",
            if builtin { "built-in" } else { "ground-truth" },
            r.report.add_recall,
            r.report.ar,
            r.instances.len(),
            1e3 * r.times.detect / r.times.images.max(1) as f64
        );
        if builtin {
            assert!(r.times.detect > 0.0, "the detector ran");
        }
        ar.push(r.report.ar);
        let _ = std::fs::remove_dir_all(&cfg.out);
    }
    assert!(
        ar[1] >= ar[0] - BUILTIN_AR_GAP,
        "AR {} with built-in boxes, {} with ground-truth boxes",
        ar[1],
        ar[0]
    );
}
