//! Training crops: targets agree with the geometry, samples are deterministic per index, both
//! modalities produce finite inputs, view-sphere rotations stay within their bounds, and table
//! crops stand the target on a drawn table, seen within the elevation bounds, with neighbours
//! that occlude it within the occlusion bound.

use crate::common::{checker, model};
use dpod_geometry::{DVec2, DVec3};
use dpod_synth::{
    Backgrounds, CropFraming, CropSample, CropSampler, CropSamplerConfig, CropTable, Modality,
    Photometric, RotationPrior, TableLayout,
};

fn sampler(modality: Modality) -> CropSampler {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let cfg = CropSamplerConfig {
        size: 64,
        modality,
        ..Default::default()
    };
    CropSampler::new(ctx, vec![model(), model()], Backgrounds::procedural(), cfg).unwrap()
}

/// Every crop's NOCS targets reproject onto their own pixels through the sample's pose and
/// crop transform.
fn check_nocs_reprojection(s: &CropSampler, samples: &[CropSample]) {
    let k = s.config.intrinsics;
    let frame = model().frame;
    for (i, smp) in samples.iter().enumerate() {
        let visible = smp.mask.iter().filter(|&&m| m).count();
        assert!(visible > 20, "sample {i}: {visible} visible pixels");
        assert_eq!(smp.input.len(), 3 * 64 * 64);
        assert!(smp.input.iter().all(|v| v.is_finite()));
        let mut worst = 0.0f64;
        for p in (0..64 * 64).filter(|&p| smp.mask[p]) {
            let c = smp.nocs[p];
            assert!(
                c.iter().all(|v| (-1e-6..=1.0 + 1e-6).contains(v)),
                "sample {i} pixel {p}: {c:?}"
            );
            let m = DVec3::new(
                frame.min[0] + c[0] as f64 * frame.size[0],
                frame.min[1] + c[1] as f64 * frame.size[1],
                frame.min[2] + c[2] as f64 * frame.size[2],
            );
            let cam = smp.pose.transform_point(m);
            let image = DVec2::new(k.fx * cam.x / cam.z + k.cx, k.fy * cam.y / cam.z + k.cy);
            let expected = smp
                .crop
                .to_image(DVec2::new((p % 64) as f64, (p / 64) as f64));
            worst = worst.max((image - expected).length() / smp.crop.scale);
        }
        // Within a crop pixel: the NOCS of a pixel is the surface point seen at its centre.
        assert!(
            worst < 0.6,
            "sample {i}: NOCS reprojects {worst} crop pixels off"
        );
    }
}

#[test]
fn nocs_targets_project_back_to_their_pixels() {
    let mut s = sampler(Modality::Rgb);
    let samples = s.sample(3, 0, 8).unwrap();
    check_nocs_reprojection(&s, &samples);
}

/// The longer side of the box of a sample's visible target pixels, in crop pixels.
fn visible_extent(smp: &CropSample) -> usize {
    let s = smp.crop.size;
    let (mut lo, mut hi) = ([usize::MAX; 2], [0usize; 2]);
    for p in (0..s * s).filter(|&p| smp.mask[p]) {
        lo = [lo[0].min(p % s), lo[1].min(p / s)];
        hi = [hi[0].max(p % s + 1), hi[1].max(p / s + 1)];
    }
    (hi[0].saturating_sub(lo[0])).max(hi[1].saturating_sub(lo[1]))
}

#[test]
fn visible_framing_squares_the_crop_around_the_visible_pixels() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let config = |framing| CropSamplerConfig {
        size: 64,
        box_jitter: 0.0,
        occluder_probability: 1.0,
        framing,
        ..Default::default()
    };
    let mut whole = CropSampler::new(
        ctx.clone(),
        vec![model(), model()],
        Backgrounds::procedural(),
        config(CropFraming::Whole),
    )
    .unwrap();
    let mut visible = CropSampler::new(
        ctx,
        vec![model(), model()],
        Backgrounds::procedural(),
        config(CropFraming::Visible),
    )
    .unwrap();
    let (w, v) = (
        whole.sample(7, 0, 12).unwrap(),
        visible.sample(7, 0, 12).unwrap(),
    );
    check_nocs_reprojection(&visible, &v);
    let (mut w_sum, mut v_sum) = (0, 0);
    for (i, (a, b)) in w.iter().zip(&v).enumerate() {
        // The same scene either way; only the crop around it differs.
        assert_eq!(a.pose, b.pose, "sample {i}");
        let (ea, eb) = (visible_extent(a), visible_extent(b));
        // Without jitter the visible pixels span the square crop's longer side, up to the
        // first render's pixel rounding (a pixel of the whole-box crop on each side).
        let rounding = 2.0 * a.crop.scale / b.crop.scale;
        assert!(
            eb as f64 >= 64.0 - rounding - 1.0 && eb <= 64,
            "sample {i}: the visible pixels span {eb} of 64 (whole-box framing: {ea})"
        );
        // The visible box lies in the whole one, up to that rounding.
        assert!(
            b.crop.scale <= a.crop.scale * (1.0 + 2.0 / 64.0) + 1e-9,
            "sample {i}: crop scale {} with visible framing, {} with whole-box framing",
            b.crop.scale,
            a.crop.scale
        );
        w_sum += ea;
        v_sum += eb;
    }
    // Occlusion shrinks the visible box in some samples, which the whole-box framing leaves
    // smaller than the crop.
    assert!(v_sum > w_sum, "visible {v_sum} against whole {w_sum}");
}

#[test]
fn samples_depend_only_on_seed_and_index() {
    let mut s = sampler(Modality::Rgb);
    let batch = s.sample(11, 100, 5).unwrap();
    let single = s.sample(11, 103, 1).unwrap();
    assert_eq!(batch[3], single[0]);
    let other = s.sample(12, 103, 1).unwrap();
    assert_ne!(other[0].rgb, single[0].rgb);
}

#[test]
fn depth_crops_are_finite_and_zero_mean_locally() {
    let mut s = sampler(Modality::Depth);
    for smp in s.sample(5, 0, 4).unwrap() {
        assert_eq!(smp.channels, 1);
        assert_eq!(smp.input.len(), 64 * 64);
        assert!(smp.input.iter().all(|v| v.is_finite()));
        // Eq. 8 removes the distance: values are offsets of at most a few object sizes.
        assert!(smp.input.iter().all(|v| v.abs() < 1000.0));
    }
}

#[test]
fn view_sphere_crops_keep_the_camera_within_the_elevation_and_roll_bounds() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let cfg = CropSamplerConfig {
        size: 32,
        rotations: RotationPrior::ViewSphere {
            elevation: (20.0, 50.0),
            roll: 30.0,
        },
        occluder_probability: 0.0,
        ..Default::default()
    };
    let mut s = CropSampler::new(ctx, vec![model()], Backgrounds::procedural(), cfg).unwrap();
    for (i, smp) in s.sample(5, 0, 24).unwrap().iter().enumerate() {
        // The optical axis in model coordinates, and the model's +z in the camera.
        let axis = smp.pose.r.transpose() * DVec3::Z;
        let elevation = (-axis.z).asin().to_degrees();
        let up = smp.pose.r * DVec3::Z;
        let roll = up.x.atan2(-up.y).to_degrees();
        assert!(
            (20.0 - 1e-9..=50.0 + 1e-9).contains(&elevation),
            "sample {i}: elevation {elevation}"
        );
        assert!(roll.abs() <= 30.0 + 1e-9, "sample {i}: roll {roll}");
    }
}

#[test]
fn an_invalid_view_sphere_is_refused() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let cfg = CropSamplerConfig {
        rotations: RotationPrior::ViewSphere {
            elevation: (50.0, 20.0),
            roll: 30.0,
        },
        ..Default::default()
    };
    let err = CropSampler::new(ctx, vec![model()], Backgrounds::procedural(), cfg)
        .err()
        .expect("low > high must be refused")
        .to_string();
    assert!(err.contains("elevation"), "{err}");
}

#[test]
fn sampler_ranges_that_would_panic_are_refused() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    type Edit = fn(&mut CropSamplerConfig);
    let cases: [(&str, Edit); 6] = [
        ("distance", |c| c.distance = (400.0, f64::NAN)),
        ("distance", |c| c.distance = (400.0, f64::INFINITY)),
        ("box_jitter", |c| c.box_jitter = -0.1),
        ("occluder_probability", |c| c.occluder_probability = 2.0),
        ("max_occlusion", |c| c.max_occlusion = f64::NAN),
        ("intrinsics", |c| c.intrinsics.fx = 0.0),
    ];
    for (key, edit) in cases {
        let mut cfg = CropSamplerConfig::default();
        edit(&mut cfg);
        let err = CropSampler::new(ctx.clone(), vec![model()], Backgrounds::procedural(), cfg)
            .err()
            .unwrap_or_else(|| panic!("{key} accepted"))
            .to_string();
        assert!(err.contains(key), "{key}: {err}");
    }
}

#[test]
fn camera_resolution_and_white_balance_change_only_the_pixels() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let make = |distance: (f64, f64), camera_resolution: bool, white_balance: f32| {
        let mut cfg = CropSamplerConfig {
            size: 64,
            distance,
            camera_resolution,
            ..Default::default()
        };
        cfg.photometric.white_balance = white_balance;
        CropSampler::new(
            ctx.clone(),
            vec![model(), model()],
            Backgrounds::procedural(),
            cfg,
        )
        .unwrap()
    };
    // Far away the demo object spans fewer camera pixels than the crop has (scale < 1).
    let far = (1500.0, 2000.0);
    let plain = make(far, false, 0.0).sample(5, 0, 6).unwrap();
    let coarse = make(far, true, 0.0).sample(5, 0, 6).unwrap();
    let tinted = make(far, false, 0.15).sample(5, 0, 6).unwrap();
    for (i, ((a, b), c)) in plain.iter().zip(&coarse).zip(&tinted).enumerate() {
        assert!(a.crop.scale < 1.0, "sample {i}: scale {}", a.crop.scale);
        for other in [b, c] {
            // The same scene and targets: pose, crop, mask and NOCS.
            assert_eq!((a.pose, a.crop), (other.pose, other.crop), "sample {i}");
            assert_eq!((&a.mask, &a.nocs), (&other.mask, &other.nocs), "sample {i}");
            assert_ne!(a.rgb, other.rgb, "sample {i}: the pixels did not change");
        }
        // Coarser detail: less energy in neighbouring-pixel differences.
        let grad = |rgb: &[u8]| -> f64 {
            (0..64 * 63)
                .map(|p| {
                    let (x, y) = (p % 63, p / 63);
                    let q = (y * 64 + x) * 3;
                    (rgb[q] as f64 - rgb[q + 3] as f64).abs()
                })
                .sum()
        };
        assert!(
            grad(&b.rgb) < grad(&a.rgb),
            "sample {i}: {} vs {}",
            grad(&b.rgb),
            grad(&a.rgb)
        );
    }
    // Close by (scale > 1) the camera's detail is finer than the crop's: nothing changes.
    let near = (300.0, 350.0);
    let a = make(near, false, 0.0).sample(5, 0, 4).unwrap();
    let b = make(near, true, 0.0).sample(5, 0, 4).unwrap();
    for (i, (a, b)) in a.iter().zip(&b).enumerate() {
        assert!(a.crop.scale >= 1.0, "sample {i}: scale {}", a.crop.scale);
        assert_eq!(a, b, "sample {i}");
    }
}

/// A table of light and dark magenta squares (green 0, red = blue, whatever the grey light:
/// its pixels are told from the procedural backgrounds').
fn table_config(neighbours: usize, framing: CropFraming) -> CropSamplerConfig {
    CropSamplerConfig {
        size: 64,
        photometric: Photometric::NONE,
        framing,
        table: Some(CropTable {
            layout: TableLayout {
                elevation: (15.0, 60.0),
                roll: 30.0,
                textures: vec![checker(16, [255, 0, 255], [128, 0, 128])],
                tile: (100.0, 300.0),
            },
            probability: 1.0,
            neighbours,
        }),
        ..Default::default()
    }
}

#[test]
fn table_crops_stand_the_target_on_the_table_within_the_elevation_bounds() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let cfg = table_config(3, CropFraming::Visible);
    let mut s =
        CropSampler::new(ctx, vec![model(), model()], Backgrounds::procedural(), cfg).unwrap();
    let samples = s.sample(11, 0, 24).unwrap();
    check_nocs_reprojection(&s, &samples);
    let frame = model().frame;
    let (lo, size) = (DVec3::from_array(frame.min), DVec3::from_array(frame.size));
    let centre = lo + 0.5 * size;
    let bottom = DVec3::new(centre.x, centre.y, lo.z);
    let mut tabled = 0;
    for (i, smp) in samples.iter().enumerate() {
        // The line of sight to the box centre, in model coordinates, meets the table's plane
        // (the model's xy plane) at the drawn elevation.
        let sight = smp.pose.r.transpose() * smp.pose.transform_point(centre).normalize();
        let elevation = (-sight.z).asin().to_degrees();
        assert!(
            (15.0 - 1e-6..=60.0 + 1e-6).contains(&elevation),
            "sample {i}: elevation {elevation}"
        );
        // The camera is above the table through the box's bottom.
        let normal = smp.pose.r * DVec3::Z;
        let height = -normal.dot(smp.pose.transform_point(bottom));
        assert!(
            height > 0.0,
            "sample {i}: camera {height} mm above the table"
        );
        // The table fills much of what is not the target: magenta, R = B, G = 0.
        let table_pixels = (0..64 * 64)
            .filter(|&p| !smp.mask[p])
            .filter(|&p| {
                let c = &smp.rgb[p * 3..p * 3 + 3];
                c[1] == 0 && c[0] > 10 && c[0].abs_diff(c[2]) <= 1
            })
            .count();
        let background = smp.mask.iter().filter(|&&m| !m).count();
        if table_pixels * 4 >= background {
            tabled += 1;
        }
    }
    assert!(
        tabled >= 20,
        "the table fills a quarter of only {tabled} of 24 crops"
    );
}

#[test]
fn table_neighbours_occlude_the_target_within_the_occlusion_bound() {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    // Whole-box framing: the crops of both samplers are the same for the same index (the
    // neighbours are drawn after the pose and the box jitter).
    let mut alone = CropSampler::new(
        ctx.clone(),
        vec![model(), model()],
        Backgrounds::procedural(),
        table_config(0, CropFraming::Whole),
    )
    .unwrap();
    let mut crowded = CropSampler::new(
        ctx,
        vec![model(), model()],
        Backgrounds::procedural(),
        table_config(3, CropFraming::Whole),
    )
    .unwrap();
    let max_occlusion = crowded.config.max_occlusion;
    let (a, c) = (
        alone.sample(4, 0, 32).unwrap(),
        crowded.sample(4, 0, 32).unwrap(),
    );
    let mut occluded = 0;
    for (i, (a, c)) in a.iter().zip(&c).enumerate() {
        assert_eq!(a.pose, c.pose, "sample {i}");
        assert_eq!(a.crop, c.crop, "sample {i}");
        let full = a.mask.iter().filter(|&&m| m).count();
        let visible = c.mask.iter().filter(|&&m| m).count();
        // Neighbours only hide target pixels, never add any.
        assert!(
            a.mask.iter().zip(&c.mask).all(|(&a, &c)| a || !c),
            "sample {i}: a neighbour added target pixels"
        );
        assert!(
            visible as f64 >= (1.0 - max_occlusion) * full as f64 - 1.0,
            "sample {i}: {visible} of {full} pixels visible"
        );
        if visible < full {
            occluded += 1;
        }
    }
    assert!(
        (2..32).contains(&occluded),
        "{occluded} of 32 targets occluded by their neighbours"
    );
}
