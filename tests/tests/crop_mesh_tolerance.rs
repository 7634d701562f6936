//! The training crops rendered from simplified meshes (`sampler.mesh_tolerance`, default 0.5 %
//! of the diagonal) against the same crops rendered from the full LM-O meshes: same poses and
//! boxes, and targets that differ by a fraction of a pixel (issue 15, item 5).
use dpod_train::{run_models, run_sampler, TrainConfig};

/// Crops compared per object.
const CROPS: usize = 12;

#[test]
fn simplified_crop_meshes_keep_the_training_targets() {
    let Some(data) = dpod_tests::data_dir() else {
        return;
    };
    let ctx = dpod_tests::gpu();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let infos = dpod_mesh::load_models_info(&data.join("lmo/models/models_info.json")).unwrap();
    let (mut ious, mut nocs_errs, mut rgb_errs) = (Vec::new(), Vec::new(), Vec::new());
    for id in [1u32, 5, 6, 8, 9, 10, 11, 12] {
        let path = root.join(format!("assets/lmo/cenet/obj_{id:06}/train.json"));
        let mut cfg = TrainConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
        cfg.models = data.join("lmo/models");
        cfg.backgrounds = Some(data.join("backgrounds"));
        assert_eq!(
            cfg.sampler.mesh_tolerance,
            dpod_train::SamplerConfig::default().mesh_tolerance,
            "{}: the shipped configs use the default tolerance",
            path.display()
        );
        let sample = |tol: f64| {
            let mut c = cfg.clone();
            c.sampler.mesh_tolerance = tol;
            let models = run_models(&c).expect("models");
            let mut s = run_sampler(ctx.clone(), &c, models).expect("sampler");
            s.sample(77, 0, CROPS).expect("crops")
        };
        let full = sample(0.0);
        let simple = sample(cfg.sampler.mesh_tolerance);
        let size = infos[&id].size;
        let mut obj_iou = Vec::new();
        for (a, b) in full.iter().zip(&simple) {
            assert_eq!(a.pose, b.pose, "object {id}: the same poses");
            let inter = a
                .mask
                .iter()
                .zip(&b.mask)
                .filter(|(x, y)| **x && **y)
                .count();
            let union = a
                .mask
                .iter()
                .zip(&b.mask)
                .filter(|(x, y)| **x || **y)
                .count();
            if union > 0 {
                obj_iou.push(inter as f64 / union as f64);
            }
            for (i, (na, nb)) in a.nocs.iter().zip(&b.nocs).enumerate() {
                if a.mask[i] && b.mask[i] {
                    let d: f64 = (0..3)
                        .map(|k| ((na[k] - nb[k]) as f64 * size[k]).powi(2))
                        .sum();
                    nocs_errs.push(d.sqrt());
                }
            }
            let diff: f64 = a
                .rgb
                .iter()
                .zip(&b.rgb)
                .map(|(x, y)| (*x as f64 - *y as f64).abs())
                .sum();
            rgb_errs.push(diff / a.rgb.len() as f64);
        }
        let mean = obj_iou.iter().sum::<f64>() / obj_iou.len() as f64;
        println!("object {id}: mean visible-mask IoU full vs simplified {mean:.4}");
        ious.extend(obj_iou);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    nocs_errs.sort_by(f64::total_cmp);
    let median = nocs_errs[nocs_errs.len() / 2];
    let p95 = nocs_errs[nocs_errs.len() * 95 / 100];
    println!(
        "{} crops: mask IoU mean {:.4} (min {:.4}); NOCS target difference median {median:.2} mm, \
         95th percentile {p95:.2} mm; mean |RGB difference| {:.2} / 255",
        ious.len(),
        mean(&ious),
        ious.iter().copied().fold(1.0, f64::min),
        mean(&rgb_errs)
    );
    assert!(mean(&ious) > 0.97, "mask IoU {}", mean(&ious));
    assert!(median < 1.0, "median NOCS difference {median} mm");
    assert!(mean(&rgb_errs) < 4.0, "RGB difference {}", mean(&rgb_errs));
}
