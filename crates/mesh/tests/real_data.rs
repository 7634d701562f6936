//! Loads the real BOP models from the data folder (skipped if it is missing).

use crate::common;

use dpod_mesh::{load_mesh, load_models_info, load_ply, ModelInfo};

/// Vertex and face counts from a PLY header.
fn header_counts(path: &std::path::Path) -> (usize, usize) {
    let bytes = std::fs::read(path).expect("read");
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .expect("end_header");
    let text = String::from_utf8_lossy(&bytes[..end]).into_owned();
    let count = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("element {name} ")))
            .and_then(|c| c.trim().parse().ok())
            .expect("count")
    };
    (count("vertex"), count("face"))
}

fn check_dataset(dir: &std::path::Path, expect_models: usize, expect_colors: bool) {
    let info = load_models_info(&dir.join("models_info.json")).expect("models_info");
    assert_eq!(info.len(), expect_models);
    for (&id, mi) in &info {
        let path = dir.join(format!("obj_{id:06}.ply"));
        let m = load_mesh(&path).expect("load");
        let (nv, nf) = header_counts(&path);
        assert_eq!(m.positions.len(), nv, "{}", path.display());
        assert_eq!(m.triangle_count(), nf, "{}", path.display());
        assert!(m.normals.is_some());
        assert_eq!(m.colors.is_some(), expect_colors);
        m.validate().expect("valid");
        let (lo, hi) = m.bounding_box();
        for k in 0..3 {
            assert!(
                (f64::from(lo[k]) - mi.min[k]).abs() < 1e-3,
                "obj {id} min[{k}] {} vs {}",
                lo[k],
                mi.min[k]
            );
            let size = f64::from(hi[k]) - f64::from(lo[k]);
            assert!(
                (size - mi.size[k]).abs() < 1e-3,
                "obj {id} size[{k}] {size} vs {}",
                mi.size[k]
            );
        }
        let own = ModelInfo::from_mesh(&m);
        // BOP diameters are rounded to 3 decimals (and computed on the same vertices).
        assert!(
            (own.diameter - mi.diameter).abs() < 0.05,
            "obj {id} diameter {} vs {}",
            own.diameter,
            mi.diameter
        );
    }
}

#[test]
fn lmo_models_match_header_and_models_info() {
    let Some(data) = common::data_dir() else {
        return;
    };
    check_dataset(&data.join("lmo/models"), 8, true);
    let info = load_models_info(&data.join("lmo/models/models_info.json")).expect("info");
    assert_eq!(
        info.keys().copied().collect::<Vec<_>>(),
        vec![1, 5, 6, 8, 9, 10, 11, 12]
    );
    assert_eq!(info[&10].symmetries_discrete.len(), 1);
    assert_eq!(info[&11].symmetries_discrete.len(), 1);
    assert!(info[&1].symmetries_discrete.is_empty());
    // First vertex colour of obj 1 is (148, 57, 57)/255.
    let m = load_ply(&data.join("lmo/models/obj_000001.ply")).expect("load");
    let c = m.colors.as_ref().expect("colors")[0];
    assert!((c[0] - 148.0 / 255.0).abs() < 1e-6 && (c[1] - 57.0 / 255.0).abs() < 1e-6);
}

#[test]
fn lmo_models_eval_binary() {
    let Some(data) = common::data_dir() else {
        return;
    };
    let dir = data.join("lmo/models_eval");
    for id in [1u32, 5, 6, 8, 9, 10, 11, 12] {
        let path = dir.join(format!("obj_{id:06}.ply"));
        let m = load_ply(&path).expect("load");
        let (nv, nf) = header_counts(&path);
        assert_eq!((m.positions.len(), m.triangle_count()), (nv, nf));
        m.validate().expect("valid");
    }
}

#[test]
fn ycbv_models() {
    let Some(data) = common::data_dir() else {
        return;
    };
    check_dataset(&data.join("ycbv/models"), 21, true);
}
