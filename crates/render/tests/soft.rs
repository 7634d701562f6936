//! The soft rasterizer on the GPU against its f64 CPU reference: forward images, gradients
//! against central finite differences, the hard-rasterizer limit as σ, γ → 0, determinism and
//! bad input. Seeds are fresh each run and printed (set DPOD_TEST_SEED to reproduce one); GPU
//! outputs are poisoned with NaN before each run so unwritten pixels show.
use std::sync::Arc;

use dpod_gpu::GpuContext;
use dpod_mesh::{primitives, Mesh};
use dpod_render::soft::vertex_nocs;
use dpod_render::{
    soft_reference, Intrinsics, MeshStore, NocsFrame, RenderInstance, RenderOptions, Renderer,
    SoftParams, SoftRasterizer, SoftView, View, NO_HIT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ctx() -> Arc<GpuContext> {
    GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required")
}

fn seed(test: &str) -> u64 {
    let seed = std::env::var("DPOD_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(1, |d| d.as_nanos() as u64)
        });
    eprintln!("{test}: DPOD_TEST_SEED={seed}");
    seed
}

fn random_rotation(rng: &mut ChaCha8Rng) -> [f64; 9] {
    let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
    let tau = std::f64::consts::TAU;
    let (a, b) = ((1.0 - u1).sqrt(), u1.sqrt());
    let (x, y, z, w) = (
        a * (tau * u2).sin(),
        a * (tau * u2).cos(),
        b * (tau * u3).sin(),
        b * (tau * u3).cos(),
    );
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - z * w),
        2.0 * (x * z + y * w),
        2.0 * (x * y + z * w),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - x * w),
        2.0 * (x * z - y * w),
        2.0 * (y * z + x * w),
        1.0 - 2.0 * (x * x + y * y),
    ]
}

/// A cuboid plus a soup of random (overlapping, both-facing) triangles around the origin.
fn random_mesh(rng: &mut ChaCha8Rng, soup: usize) -> Mesh {
    let mut m = primitives::cuboid(
        [0.0; 3],
        [
            rng.random_range(15.0..30.0),
            rng.random_range(15.0..30.0),
            rng.random_range(15.0..30.0),
        ],
        [0.5; 3],
    );
    m.normals = None;
    m.colors = None;
    m.uvs = None;
    m.texture = None;
    for _ in 0..soup {
        let c: [f32; 3] = std::array::from_fn(|_| rng.random_range(-35.0..35.0));
        let base = m.positions.len() as u32;
        for _ in 0..3 {
            m.positions.push(std::array::from_fn(|d| {
                c[d] + rng.random_range(-15.0..15.0)
            }));
        }
        m.triangles.push([base, base + 1, base + 2]);
    }
    m
}

fn random_view(rng: &mut ChaCha8Rng, w: u32, h: u32) -> SoftView {
    let f = rng.random_range(0.9..1.2) * w.max(h) as f64 * 4.0;
    SoftView {
        intrinsics: Intrinsics {
            fx: f,
            fy: f * rng.random_range(0.95..1.05),
            cx: w as f64 / 2.0 + rng.random_range(-3.0..3.0),
            cy: h as f64 / 2.0 + rng.random_range(-3.0..3.0),
        },
        width: w,
        height: h,
        rotation: random_rotation(rng),
        translation: [
            rng.random_range(-15.0..15.0),
            rng.random_range(-15.0..15.0),
            rng.random_range(450.0..600.0),
        ],
    }
}

fn frame_of(mesh: &Mesh) -> NocsFrame {
    dpod_render::mesh_nocs_frame(mesh)
}

#[test]
fn forward_matches_reference() {
    let ctx = ctx();
    let mut soft = SoftRasterizer::new(ctx);
    soft.set_poison_outputs(true);
    let mut rng = ChaCha8Rng::seed_from_u64(seed("forward_matches_reference"));
    for round in 0..3 {
        let mesh = random_mesh(&mut rng, 20);
        let frame = frame_of(&mesh);
        let gpu_mesh = soft.upload(&mesh, frame).unwrap();
        let views = [
            random_view(&mut rng, 37, 29),
            random_view(&mut rng, 50, 41),
            random_view(&mut rng, 16, 16),
            random_view(&mut rng, 23, 61),
        ];
        let params = match round {
            0 => SoftParams::default(),
            1 => SoftParams {
                sigma: 3.0,
                gamma: 0.1,
                eps: 0.05,
                ..Default::default()
            },
            _ => SoftParams {
                sigma: 0.3,
                gamma: 3e-2,
                z_near: Some(400.0),
                z_far: Some(700.0),
                cutoff: 10.0,
                ..Default::default()
            },
        };
        let gpu = soft.forward(&gpu_mesh, &views, &params).unwrap();
        let cpu = soft_reference::forward(&mesh, frame, &views, &params).unwrap();
        assert_eq!(gpu.len(), views.len());
        for (vi, (g, c)) in gpu.iter().zip(&cpu).enumerate() {
            assert_eq!((g.width, g.height), (c.width, c.height));
            let (mut ds, mut dn, mut fg) = (0.0f32, 0.0f32, 0);
            for i in 0..g.silhouette.len() {
                assert!(
                    g.silhouette[i].is_finite(),
                    "round {round} view {vi} px {i} unwritten"
                );
                ds = ds.max((g.silhouette[i] - c.silhouette[i]).abs());
                for d in 0..3 {
                    assert!(g.nocs[i][d].is_finite());
                    dn = dn.max((g.nocs[i][d] - c.nocs[i][d]).abs());
                }
                fg += (c.silhouette[i] > 0.5) as usize;
            }
            eprintln!("round {round} view {vi}: max |dA| {ds:.2e}, max |dI| {dn:.2e}, {fg} fg px");
            assert!(ds < 1e-4 && dn < 5e-4, "round {round} view {vi}: {ds} {dn}");
            assert!(
                fg > 10,
                "round {round} view {vi}: too few foreground pixels"
            );
        }
    }
}

/// Loss Σ r_A A + Σ r_I · I of the f64 reference at camera-space vertices `cam`.
#[allow(clippy::too_many_arguments)]
fn ref_loss(
    cam: &[[f64; 3]],
    mesh: &Mesh,
    nocs: &[[f64; 3]],
    view: &SoftView,
    params: &SoftParams,
    ra: &[f32],
    ri: &[[f32; 3]],
) -> f64 {
    let range = (params.z_near.unwrap() as f64, params.z_far.unwrap() as f64);
    let (a, i) = soft_reference::render_camera(
        cam,
        &mesh.triangles,
        nocs,
        view.intrinsics,
        view.width,
        view.height,
        params,
        range,
    );
    let mut l = 0.0;
    for p in 0..a.len() {
        l += ra[p] as f64 * a[p];
        for d in 0..3 {
            l += ri[p][d] as f64 * i[p][d];
        }
    }
    l
}

#[test]
fn gradients_match_finite_differences() {
    let ctx = ctx();
    let mut soft = SoftRasterizer::new(ctx);
    soft.set_poison_outputs(true);
    let mut rng = ChaCha8Rng::seed_from_u64(seed("gradients_match_finite_differences"));
    let mesh = random_mesh(&mut rng, 8);
    let frame = frame_of(&mesh);
    let nocs = vertex_nocs(&mesh, frame);
    let gpu_mesh = soft.upload(&mesh, frame).unwrap();
    let mut views = vec![random_view(&mut rng, 27, 21), random_view(&mut rng, 19, 24)];
    // Bigger triangles on screen: a closer camera for the first view.
    views[0].translation[2] = 350.0;
    views[0].rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let params = SoftParams {
        sigma: 2.0,
        gamma: 0.2,
        eps: 0.05,
        z_near: Some(250.0),
        z_far: Some(750.0),
        cutoff: 40.0,
    };
    let ra: Vec<Vec<f32>> = views
        .iter()
        .map(|v| {
            (0..v.width * v.height)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect()
        })
        .collect();
    let ri: Vec<Vec<[f32; 3]>> = views
        .iter()
        .map(|v| {
            (0..v.width * v.height)
                .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
                .collect()
        })
        .collect();
    let grads = soft.backward(&gpu_mesh, &views, &params, &ra, &ri).unwrap();
    let again = soft.backward(&gpu_mesh, &views, &params, &ra, &ri).unwrap();
    assert_eq!(grads, again, "backward is not deterministic");
    // The backward pass from a kept forward pass: the same images as `forward`, the same
    // gradients as `backward`, bit for bit; a frame is refused once another forward ran or
    // for another mesh.
    let (images, frame) = soft
        .forward_for_backward(&gpu_mesh, &views, &params)
        .unwrap();
    assert_eq!(images, soft.forward(&gpu_mesh, &views, &params).unwrap());
    assert!(
        soft.backward_from(&gpu_mesh, &frame, &ra, &ri).is_err(),
        "a stale frame was accepted"
    );
    let (_, frame) = soft
        .forward_for_backward(&gpu_mesh, &views, &params)
        .unwrap();
    let other = soft.upload(&mesh, frame_of(&mesh)).unwrap();
    assert!(soft.backward_from(&other, &frame, &ra, &ri).is_err());
    assert!(soft
        .backward_from(&gpu_mesh, &frame, &ra[..1], &ri[..1])
        .is_err());
    assert_eq!(
        soft.backward_from(&gpu_mesh, &frame, &ra, &ri).unwrap(),
        grads
    );
    assert_eq!(grads.len(), views.len());
    // A small step in f64: the distance to a triangle's nearest edge has kinks (where the
    // nearest edge changes), and a step of 1e-3 mm straddled one for some random meshes,
    // averaging two one-sided derivatives (a 2-4 % mismatch in one component); at 1e-5 the
    // chance is a hundred times smaller and the round-off still far below the tolerance.
    let h = 1e-5;
    for (vi, view) in views.iter().enumerate() {
        assert_eq!(grads[vi].len(), mesh.positions.len());
        let cam: Vec<[f64; 3]> = mesh
            .positions
            .iter()
            .map(|p| view.to_camera(p.map(f64::from)))
            .collect();
        let mut fd = vec![[0.0f64; 3]; cam.len()];
        for v in 0..cam.len() {
            for d in 0..3 {
                let mut c = cam.clone();
                c[v][d] += h;
                let lp = ref_loss(&c, &mesh, &nocs, view, &params, &ra[vi], &ri[vi]);
                c[v][d] -= 2.0 * h;
                let lm = ref_loss(&c, &mesh, &nocs, view, &params, &ra[vi], &ri[vi]);
                fd[v][d] = (lp - lm) / (2.0 * h);
            }
        }
        let norm = fd.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
        let err = fd
            .iter()
            .flatten()
            .zip(grads[vi].iter().flatten())
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        let worst = fd
            .iter()
            .flatten()
            .zip(grads[vi].iter().flatten())
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        eprintln!(
            "view {vi}: |fd| {norm:.4e}, |gpu - fd| {err:.3e} (relative {:.2e}), worst {worst:.2e}",
            err / norm
        );
        assert!(norm > 1e-3, "view {vi}: gradient too small to test");
        assert!(
            err < 1e-2 * norm,
            "view {vi}: relative error {}",
            err / norm
        );
        assert!(worst < 1e-2 * norm, "view {vi}: worst component {worst}");
    }
}

#[test]
fn sharp_limit_matches_hard_rasterizer() {
    let ctx = ctx();
    let mesh = primitives::demo_object();
    eprintln!("demo_object: {} triangles", mesh.triangles.len());
    let frame = frame_of(&mesh);
    let mut rng = ChaCha8Rng::seed_from_u64(seed("sharp_limit_matches_hard_rasterizer"));
    let intrinsics = Intrinsics {
        fx: 400.0,
        fy: 400.0,
        cx: 63.7,
        cy: 64.2,
    };
    let rotation = random_rotation(&mut rng);
    let translation = [
        rng.random_range(-5.0..5.0),
        rng.random_range(-5.0..5.0),
        rng.random_range(450.0..550.0),
    ];
    let mut hard = Renderer::new(ctx.clone());
    let store = MeshStore::new(&ctx, &[&mesh]).unwrap();
    let mut view = View::new(intrinsics, 128, 128);
    view.instances.push(RenderInstance {
        mesh: 0,
        rotation,
        translation,
        nocs: Some(frame),
    });
    let hard = hard
        .render(&store, &[view], &RenderOptions::default())
        .unwrap()
        .remove(0);
    let mut soft = SoftRasterizer::new(ctx);
    soft.set_poison_outputs(true);
    let gpu_mesh = soft.upload(&mesh, frame).unwrap();
    let params = SoftParams {
        sigma: 1e-3,
        gamma: 1e-4,
        ..Default::default()
    };
    let sv = SoftView {
        intrinsics,
        width: 128,
        height: 128,
        rotation,
        translation,
    };
    let out = soft.forward(&gpu_mesh, &[sv], &params).unwrap().remove(0);
    let fg_hard: Vec<bool> = hard.instance.iter().map(|&i| i != NO_HIT).collect();
    let fg_soft: Vec<bool> = out.silhouette.iter().map(|&a| a > 0.5).collect();
    let inter = fg_hard
        .iter()
        .zip(&fg_soft)
        .filter(|(a, b)| **a && **b)
        .count();
    let union = fg_hard
        .iter()
        .zip(&fg_soft)
        .filter(|(a, b)| **a || **b)
        .count();
    let iou = inter as f64 / union as f64;
    let (mut sum, mut n) = (0.0f64, 0usize);
    for y in 1..127usize {
        for x in 1..127usize {
            let i = y * 128 + x;
            let interior = [i, i - 1, i + 1, i - 128, i + 128]
                .iter()
                .all(|&j| fg_hard[j] && fg_soft[j]);
            if interior {
                for d in 0..3 {
                    sum += (out.nocs[i][d] - hard.nocs[i][d]).abs() as f64;
                }
                n += 1;
            }
        }
    }
    let mean = sum / (3 * n) as f64;
    eprintln!("IoU {iou:.4} over {union} px; NOCS mean |diff| {mean:.2e} over {n} px");
    assert!(union > 2500, "object too small: {union} px");
    assert!(iou > 0.99, "IoU {iou}");
    assert!(mean < 0.01, "NOCS mean abs diff {mean}");
}

#[test]
fn bad_input_is_an_error() {
    let ctx = ctx();
    let mut soft = SoftRasterizer::new(ctx);
    let empty = Mesh::default();
    let frame = NocsFrame {
        min: [0.0; 3],
        size: [1.0; 3],
    };
    assert!(soft.upload(&empty, frame).is_err());
    let mesh = primitives::cuboid([0.0; 3], [10.0; 3], [1.0; 3]);
    let bad_frame = NocsFrame {
        min: [0.0; 3],
        size: [0.0; 3],
    };
    assert!(soft.upload(&mesh, bad_frame).is_err());
    let gm = soft.upload(&mesh, frame_of(&mesh)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed("bad_input_is_an_error"));
    let view = random_view(&mut rng, 20, 10);
    let p = SoftParams::default();
    let ok_a = vec![vec![0.0f32; 200]];
    let ok_i = vec![vec![[0.0f32; 3]; 200]];
    assert!(soft.backward(&gm, &[view], &p, &ok_a, &ok_i).is_ok());
    let short_a = vec![vec![0.0f32; 199]];
    assert!(soft.backward(&gm, &[view], &p, &short_a, &ok_i).is_err());
    let short_i = vec![vec![[0.0f32; 3]; 201]];
    assert!(soft.backward(&gm, &[view], &p, &ok_a, &short_i).is_err());
    assert!(soft.backward(&gm, &[view, view], &p, &ok_a, &ok_i).is_err());
    assert!(soft.backward(&gm, &[view], &p, &[], &[]).is_err());
    let zero = SoftView { width: 0, ..view };
    assert!(soft.forward(&gm, &[zero], &p).is_err());
    let nan = SoftView {
        translation: [f64::NAN, 0.0, 0.0],
        ..view
    };
    assert!(soft.forward(&gm, &[nan], &p).is_err());
    for bad in [
        SoftParams { sigma: 0.0, ..p },
        SoftParams { gamma: -1.0, ..p },
        SoftParams {
            cutoff: f32::NAN,
            ..p
        },
        SoftParams {
            z_near: Some(10.0),
            z_far: Some(5.0),
            ..p
        },
    ] {
        assert!(soft.forward(&gm, &[view], &bad).is_err(), "{bad:?}");
    }
    // No views: nothing to do.
    assert!(soft.forward(&gm, &[], &p).unwrap().is_empty());
    // A mesh entirely behind the camera renders background and zero gradients.
    let behind = SoftView {
        translation: [0.0, 0.0, -100.0],
        ..view
    };
    let out = soft.forward(&gm, &[behind], &p).unwrap();
    assert!(out[0].silhouette.iter().all(|&a| a == 0.0));
    let g = soft
        .backward(&gm, &[behind], &p, &[vec![1.0; 200]], &ok_i)
        .unwrap();
    assert!(g[0].iter().flatten().all(|&x| x == 0.0));
}
