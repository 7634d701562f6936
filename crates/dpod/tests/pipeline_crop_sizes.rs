//! Networks of different crop sizes in one pipeline (one object's CENet at 64 px, another's at
//! 32): each detection is cut at its own network's size, served by its own network, and gives
//! the same correspondences as that network run on that crop alone.
use dpod::cenet::{Cenet, CenetConfig, CenetWeights, CropTransform, EncoderKind, InitMode};
use dpod::geometry::{Camera, NocsFrame};
use dpod::pipeline::{
    CenetPredictor, CorrespondencePredictor, Detection, ImageInput, Pipeline, Variant,
};
use glam::DVec3;

fn predictor(
    ctx: &std::sync::Arc<dpod::gpu::GpuContext>,
    sizes: &[(u32, usize)],
) -> CenetPredictor {
    let mut p = CenetPredictor::new();
    // Every pixel decoded, so each crop gives a full set of correspondences to compare.
    p.decode.mask_threshold = 0.0;
    for &(id, size) in sizes {
        let cfg = CenetConfig::small(EncoderKind::MobilenetV2, 0.25, size, 8);
        let w = CenetWeights::init(&cfg, 100 + id as u64, InitMode::Kaiming).unwrap();
        let net = Cenet::new(ctx.clone(), &w).unwrap();
        let frame = NocsFrame::new(DVec3::splat(-50.0), DVec3::splat(100.0)).unwrap();
        p.insert(id, net, frame).unwrap();
    }
    p
}

#[test]
fn each_detection_is_cut_at_its_own_networks_crop_size() {
    let ctx = dpod::gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI)");
    let (width, height) = (160, 120);
    let mut state = 12345u32;
    let rgb: Vec<u8> = (0..width * height * 3)
        .map(|_| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 24) as u8
        })
        .collect();
    let image = ImageInput {
        width,
        height,
        rgb: &rgb,
        depth: None,
        camera: Camera::new(200.0, 200.0, 80.0, 60.0),
    };
    let detections = [
        Detection {
            obj_id: 1,
            bbox: [10.0, 12.0, 50.0, 40.0],
            score: 1.0,
        },
        Detection {
            obj_id: 2,
            bbox: [70.0, 30.0, 37.0, 61.0],
            score: 1.0,
        },
        Detection {
            obj_id: 1,
            bbox: [90.0, 5.0, 24.0, 30.0],
            score: 1.0,
        },
    ];
    let sizes = [(1, 64), (2, 32)];
    let mut pipeline = Pipeline::new(predictor(&ctx, &sizes), Variant::Rgb);
    // Not the size of either network: no crop may be cut at it.
    pipeline.crop_size = 96;
    pipeline.keep_correspondences = true;
    pipeline.estimate(&image, &detections).unwrap();
    let kept = pipeline.last_correspondences.clone();
    assert_eq!(kept.len(), detections.len());
    let mut alone = predictor(&ctx, &sizes);
    for (k, d) in kept.iter().zip(&detections) {
        let want = if d.obj_id == 1 { 64 } else { 32 };
        assert_eq!(k.detection.obj_id, d.obj_id);
        assert_eq!(k.crop.size, want, "object {}'s crop", d.obj_id);
        assert_eq!(k.crop, CropTransform::square(&d.bbox, want, 1.0).unwrap());
        let single = alone.predict(&image, &[(*d, k.crop)]).unwrap();
        assert_eq!(
            single[0].len(),
            want * want,
            "every pixel of the crop decoded"
        );
        assert_eq!(
            single[0], k.correspondences,
            "object {}: the batched run differs from its network alone",
            d.obj_id
        );
    }
    // A crop of the wrong size for its network is refused, naming the object.
    let wrong = CropTransform::square(&detections[1].bbox, 64, 1.0).unwrap();
    let err = alone
        .predict(&image, &[(detections[1], wrong)])
        .unwrap_err();
    assert!(format!("{err:#}").contains("object 2"), "{err:#}");
}
