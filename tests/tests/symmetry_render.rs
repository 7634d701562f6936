//! Symmetry disambiguation (paper, "Handling Object Symmetries") checked by rendering: the
//! canonical pose of a symmetric object renders the same image as the original pose, and
//! symmetric equivalents of one pose give the same NOCS image once canonicalised.
use dpod::geometry::{DMat3, DVec3, Pose, Symmetries};
use dpod::mesh::Mesh;
use dpod::render::{
    Intrinsics, MeshStore, RenderInstance, RenderOptions, RenderedView, Renderer, View, NO_HIT,
};
use dpod_tests::{data_dir, gpu, load_models};
use rand::{Rng, SeedableRng};

fn random_rotation(rng: &mut impl Rng) -> DMat3 {
    let q = glam::DQuat::from_xyzw(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    )
    .normalize();
    DMat3::from_quat(q)
}

fn view_of(pose: &Pose, mesh: usize) -> View {
    let mut v = View::new(
        Intrinsics {
            fx: 572.4,
            fy: 573.6,
            cx: 96.0,
            cy: 96.0,
        },
        192,
        192,
    );
    v.instances.push(RenderInstance {
        mesh,
        rotation: pose.r_row_major(),
        translation: pose.t.to_array(),
        nocs: None,
    });
    v
}

fn mask_iou(a: &RenderedView, b: &RenderedView) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (x, y) in a.instance.iter().zip(&b.instance) {
        let (x, y) = (*x != NO_HIT, *y != NO_HIT);
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    inter as f64 / union.max(1) as f64
}

fn median_abs(a: &[f32], b: &[f32]) -> f64 {
    let mut d: Vec<f64> = a
        .iter()
        .zip(b)
        .filter(|(x, y)| **x > 0.0 && **y > 0.0)
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .collect();
    d.sort_by(f64::total_cmp);
    d[d.len() / 2]
}

/// LM-O's eggbox (10) and glue (11) have discrete symmetries; their meshes are only nearly
/// symmetric, so the renders of a pose and its canonical pose agree closely, not exactly.
#[test]
fn lmo_canonical_poses_render_like_the_originals() {
    let Some(data) = data_dir() else { return };
    let ctx = gpu();
    let root = data.join("lmo");
    let meshes = load_models(&root, &[10, 11]);
    let infos = dpod::mesh::load_models_info(&root.join("models/models_info.json")).unwrap();
    let refs: Vec<&Mesh> = meshes.iter().collect();
    let store = MeshStore::new(&ctx, &refs).unwrap();
    let mut renderer = Renderer::new(ctx.clone());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut changed = 0;
    for (m, id) in [10u32, 11].iter().enumerate() {
        let info = &infos[id];
        let cont = info.continuous_symmetry_pairs();
        let syms = Symmetries::from_bop(&info.symmetries_discrete, &cont).unwrap();
        for _ in 0..20 {
            let pose = Pose::new(random_rotation(&mut rng), DVec3::new(0.0, 0.0, 600.0));
            let canon = syms.canonical_pose(&pose);
            if !canon.r.abs_diff_eq(pose.r, 1e-6) {
                changed += 1;
            }
            // The best the mesh allows: the original against its BOP-annotated equivalents.
            let mut views = vec![view_of(&pose, m), view_of(&canon, m)];
            for s in &syms.discrete {
                let t = dpod::geometry::SymTransform { r: s.0, t: s.1 };
                views.push(view_of(&t.apply_to_pose(&pose), m));
            }
            let out = renderer
                .render(&store, &views, &RenderOptions::default())
                .unwrap();
            let iou = mask_iou(&out[0], &out[1]);
            let annotated = out[2..]
                .iter()
                .map(|o| mask_iou(&out[0], o))
                .fold(f64::INFINITY, f64::min);
            let d = median_abs(&out[0].depth, &out[1].depth);
            // The meshes are only nearly symmetric under BOP's annotations: the canonical
            // render must agree as well as the annotated equivalents do (a 2 % margin for the
            // snapping of 179.8°/178.5° turns to 180°).
            assert!(
                iou > 0.85 && iou >= annotated.min(1.0) - 0.02 || iou > 0.99,
                "object {id}: mask IoU {iou:.3}, annotated equivalents {annotated:.3}"
            );
            assert!(d < 3.0, "object {id}: median depth difference {d} mm");
        }
    }
    assert!(
        changed >= 10,
        "only {changed} of 40 poses were changed by canonicalisation"
    );
}

/// An exactly symmetric box (half-turns about its three axes): canonical poses render
/// identically, and equivalent poses give the same NOCS image once canonicalised.
#[test]
fn discrete_symmetry_canonical_nocs_is_consistent() {
    let ctx = gpu();
    let mesh = dpod::mesh::primitives::cuboid([0.0; 3], [40.0, 25.0, 15.0], [0.5; 3]);
    let store = MeshStore::new(&ctx, &[&mesh]).unwrap();
    let mut renderer = Renderer::new(ctx.clone());
    let half = |axis: usize| -> [f64; 16] {
        let mut m = [0.0; 16];
        for d in 0..3 {
            m[d * 4 + d] = if d == axis { 1.0 } else { -1.0 };
        }
        m[15] = 1.0;
        m
    };
    let syms = Symmetries::from_bop(&[half(0), half(1), half(2)], &[]).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for _ in 0..10 {
        let pose = Pose::new(random_rotation(&mut rng), DVec3::new(-4.0, 6.0, 350.0));
        let s = &syms.discrete[rng.random_range(0..3)];
        let equivalent = dpod::geometry::SymTransform { r: s.0, t: s.1 }.apply_to_pose(&pose);
        let (ca, cb) = (syms.canonical_pose(&pose), syms.canonical_pose(&equivalent));
        assert!(
            ca.r.abs_diff_eq(cb.r, 1e-9),
            "equivalent poses canonicalise differently"
        );
        let out = renderer
            .render(
                &store,
                &[view_of(&pose, 0), view_of(&ca, 0)],
                &RenderOptions::default(),
            )
            .unwrap();
        assert!(mask_iou(&out[0], &out[1]) > 0.99);
        assert!(median_abs(&out[0].depth, &out[1].depth) < 0.05);
    }
}

/// A surface of revolution about the model z axis (continuous symmetry): a pose rotated about
/// the axis renders the same, and canonicalising both gives the same NOCS image.
#[test]
fn continuous_symmetry_canonical_nocs_is_consistent() {
    let ctx = gpu();
    let (rings, segs) = (24u32, 64u32);
    let mut mesh = Mesh::default();
    for i in 0..=rings {
        let th = std::f32::consts::PI * i as f32 / rings as f32;
        let radius = 40.0 * th.sin() * (1.0 + 0.3 * (2.0 * th).cos());
        for j in 0..segs {
            let ph = std::f32::consts::TAU * j as f32 / segs as f32;
            mesh.positions
                .push([radius * ph.cos(), radius * ph.sin(), 60.0 * th.cos()]);
        }
    }
    for i in 0..rings {
        for j in 0..segs {
            let (a, b) = (i * segs + j, i * segs + (j + 1) % segs);
            let (c, d) = (a + segs, b + segs);
            mesh.triangles.push([a, c, b]);
            mesh.triangles.push([b, c, d]);
        }
    }
    let store = MeshStore::new(&ctx, &[&mesh]).unwrap();
    let mut renderer = Renderer::new(ctx.clone());
    let syms = Symmetries::from_bop(&[], &[([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])]).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for _ in 0..10 {
        let pose = Pose::new(random_rotation(&mut rng), DVec3::new(5.0, -3.0, 400.0));
        // The same view of the object, turned about its axis by a multiple of the mesh's
        // 64-fold discretisation so the turned mesh is exactly the same surface.
        let k = rng.random_range(1..64) as f64;
        let spin = DMat3::from_rotation_z(k * std::f64::consts::TAU / 64.0);
        let turned = Pose::new(pose.r * spin, pose.t);
        let (ca, cb) = (syms.canonical_pose(&pose), syms.canonical_pose(&turned));
        let out = renderer
            .render(
                &store,
                &[
                    view_of(&pose, 0),
                    view_of(&turned, 0),
                    view_of(&ca, 0),
                    view_of(&cb, 0),
                ],
                &RenderOptions::default(),
            )
            .unwrap();
        assert!(mask_iou(&out[0], &out[1]) > 0.99);
        assert!(
            mask_iou(&out[0], &out[2]) > 0.97,
            "canonical pose renders differently"
        );
        // The canonical NOCS images agree, although the raw ones do not.
        let nocs_diff = |a: &RenderedView, b: &RenderedView| {
            let mut d: Vec<f64> = (0..a.pixel_count())
                .filter(|&p| a.instance[p] != NO_HIT && b.instance[p] != NO_HIT)
                .map(|p| {
                    (0..3)
                        .map(|c| (a.nocs[p][c] - b.nocs[p][c]).abs() as f64)
                        .sum()
                })
                .collect();
            d.sort_by(f64::total_cmp);
            d[d.len() / 2]
        };
        let raw = nocs_diff(&out[0], &out[1]);
        let canon = nocs_diff(&out[2], &out[3]);
        assert!(canon < 0.02, "canonical NOCS differ by {canon}");
        assert!(
            raw > 5.0 * canon,
            "raw {raw} vs canonical {canon}: the test is too weak"
        );
    }
}
