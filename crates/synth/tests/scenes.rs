//! Detector scenes with a table layout: every object stands upright on one plane (its +z the
//! plane's normal, the bottom of its box on the plane), within the distance range, the table
//! is drawn (and never labelled), the samples depend only on the seed and index, and clutter
//! is drawn but never labelled.

use crate::common::{checker, model};
use dpod_geometry::{DMat3, DVec3};
use dpod_mesh::Texture;
use dpod_render::Intrinsics;
use dpod_synth::{
    Backgrounds, Photometric, RotationPrior, SceneSampler, SceneSamplerConfig, TableLayout,
};

fn config(table: Option<TableLayout>) -> SceneSamplerConfig {
    SceneSamplerConfig {
        width: 160,
        height: 128,
        intrinsics: Intrinsics {
            fx: 572.4,
            fy: 573.6,
            cx: 325.3,
            cy: 242.0,
        },
        image_size: (640, 480),
        distance: (500.0, 1200.0),
        max_objects: 3,
        repeat_models: true,
        min_visible_fraction: 0.15,
        min_pixels: 12,
        supersample: 1,
        // No augmentation: the table's colours stay recognisable.
        photometric: Photometric::NONE,
        rotations: RotationPrior::Uniform,
        table,
        max_clutter: 0,
    }
}

fn sampler(table: Option<TableLayout>) -> Result<SceneSampler, dpod_synth::SynthError> {
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    SceneSampler::new(
        ctx,
        vec![model(), model()],
        Backgrounds::procedural(),
        config(table),
    )
}

fn layout(textures: Vec<Texture>) -> TableLayout {
    TableLayout {
        elevation: (20.0, 70.0),
        roll: 30.0,
        textures,
        tile: (100.0, 300.0),
    }
}

#[test]
fn table_objects_stand_upright_on_one_plane() {
    let m = model();
    let lo = DVec3::from_array(m.frame.min);
    let size = DVec3::from_array(m.frame.size);
    let bottom = DVec3::new(lo.x + 0.5 * size.x, lo.y + 0.5 * size.y, lo.z);
    let mut s = sampler(Some(layout(vec![checker(
        16,
        [200, 40, 40],
        [30, 30, 160],
    )])))
    .unwrap();
    let samples = s.sample(7, 0, 24).unwrap();
    let mut with_two = 0;
    for (i, smp) in samples.iter().enumerate() {
        assert!(!smp.poses.is_empty(), "image {i}: no object placed");
        // Only the models' instances are reported (the table is mesh 2).
        assert!(smp.poses.iter().all(|(m, _)| *m < 2), "image {i}");
        assert!(smp.boxes.iter().all(|(m, _)| *m < 2), "image {i}");
        let normal = smp.poses[0].1.r * DVec3::Z;
        let height = normal.dot(smp.poses[0].1.transform_point(bottom));
        // Looking down at the table: the normal points up in the image and towards the camera,
        // at an elevation within the bounds.
        let elevation = (-normal.z).asin().to_degrees();
        assert!(
            (20.0 - 1e-6..=70.0 + 1e-6).contains(&elevation),
            "image {i}: elevation {elevation}"
        );
        for (k, (_, p)) in smp.poses.iter().enumerate() {
            assert!((p.r * p.r.transpose()).abs_diff_eq(DMat3::IDENTITY, 1e-9));
            let n = p.r * DVec3::Z;
            assert!(
                (n - normal).length() < 1e-9,
                "image {i}, object {k}: +z {n} against the table's {normal}"
            );
            let foot = p.transform_point(bottom);
            assert!(
                (normal.dot(foot) - height).abs() < 1e-6,
                "image {i}, object {k}: foot {foot} off the plane"
            );
            assert!(
                (500.0..=1200.0).contains(&foot.z),
                "image {i}, object {k}: foot at z {}",
                foot.z
            );
        }
        with_two += (smp.poses.len() >= 2) as usize;
    }
    assert!(with_two > 0, "never more than one object on the table");
}

#[test]
fn the_table_is_drawn_and_samples_are_deterministic() {
    // A pure green table against the procedural backgrounds (smooth fields of every channel
    // at 0.2–0.8 with mild waves): where the table is drawn, the image is pure green.
    let tex = checker(16, [0, 255, 0], [0, 200, 0]);
    let mut with = sampler(Some(layout(vec![tex.clone()]))).unwrap();
    let mut without = sampler(Some(layout(Vec::new()))).unwrap();
    let a = with.sample(3, 10, 6).unwrap();
    let b = without.sample(3, 10, 6).unwrap();
    let saturated = |rgb: &[u8]| {
        rgb.chunks_exact(3)
            .filter(|p| p[1] > 100 && p[0] < 40 && p[2] < 40)
            .count()
    };
    let (sa, sb): (usize, usize) = (
        a.iter().map(|s| saturated(&s.rgb)).sum(),
        b.iter().map(|s| saturated(&s.rgb)).sum(),
    );
    assert!(
        sa > 10 * sb.max(1) && sa > 6 * 160 * 128 / 5,
        "green pixels with the table {sa}, without {sb}"
    );
    // The layout is the same with and without the table drawn; the table never occludes.
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.poses, y.poses);
    }
    let again = with.sample(3, 10, 6).unwrap();
    assert_eq!(a, again);
    let shifted = with.sample(3, 11, 1).unwrap();
    assert_eq!(a[1], shifted[0]);
}

#[test]
fn invalid_table_layouts_are_refused() {
    for bad in [
        TableLayout {
            elevation: (50.0, 10.0),
            ..layout(Vec::new())
        },
        TableLayout {
            elevation: (-10.0, 10.0),
            ..layout(Vec::new())
        },
        TableLayout {
            roll: 200.0,
            ..layout(Vec::new())
        },
        TableLayout {
            tile: (0.0, 10.0),
            ..layout(Vec::new())
        },
    ] {
        let err = sampler(Some(bad.clone())).err().expect("refused");
        assert!(err.to_string().contains("table"), "{bad:?}: {err}");
    }
}

#[test]
fn clutter_is_drawn_on_the_table_but_never_labelled() {
    // Pure red cubes as clutter against the procedural backgrounds and no table texture:
    // where one shows, the image is red (G = B = 0 under the grey light).
    let ctx = dpod_gpu::GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let cube = dpod_mesh::primitives::cuboid([0.0, 0.0, 40.0], [40.0, 40.0, 40.0], [1.0, 0.0, 0.0]);
    let info = dpod_mesh::ModelInfo::from_mesh(&cube);
    let clutter = dpod_synth::SynthModel {
        mesh: cube,
        frame: dpod_render::NocsFrame {
            min: info.min,
            size: info.size,
        },
        symmetries: dpod_geometry::Symmetries::none(),
    };
    let cfg = SceneSamplerConfig {
        max_clutter: 3,
        ..config(Some(layout(Vec::new())))
    };
    let mut s = SceneSampler::with_clutter(
        ctx.clone(),
        vec![model()],
        vec![clutter],
        Backgrounds::procedural(),
        cfg.clone(),
    )
    .unwrap();
    let samples = s.sample(9, 0, 8).unwrap();
    let red = |rgb: &[u8]| {
        rgb.chunks_exact(3)
            .filter(|p| p[0] > 20 && p[1] == 0 && p[2] == 0)
            .count()
    };
    let with_red = samples.iter().filter(|smp| red(&smp.rgb) > 20).count();
    assert!(with_red >= 3, "clutter shows in {with_red} of 8 images");
    for (i, smp) in samples.iter().enumerate() {
        // Only the one model is labelled or reported.
        assert!(smp.boxes.iter().all(|(m, _)| *m == 0), "image {i}");
        assert!(smp.poses.iter().all(|(m, _)| *m == 0), "image {i}");
    }
    assert_eq!(s.sample(9, 0, 8).unwrap(), samples);
    // Clutter asked for without clutter models is refused.
    let err = SceneSampler::new(ctx, vec![model()], Backgrounds::procedural(), cfg)
        .err()
        .expect("max_clutter without clutter")
        .to_string();
    assert!(err.contains("max_clutter"), "{err}");
}
