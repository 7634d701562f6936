//! The GPU NOCS rasterizer against the f64 CPU reference on random meshes and poses, including
//! instances partly off-screen and crossing the near plane, odd image sizes and several views
//! per batch. Outputs are poisoned before the GPU run so unwritten pixels show.
use dpod_gpu::GpuContext;
use dpod_mesh::{Mesh, Texture};
use dpod_render::{
    reference, Intrinsics, Light, MeshStore, RenderInstance, RenderOptions, RenderedView, Renderer,
    View, NO_HIT,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A closed, bumpy, coloured UV sphere of radius about `r` mm, with per-vertex normals.
fn blob(rng: &mut ChaCha8Rng, r: f32, rings: u32, segs: u32) -> Mesh {
    let mut positions = Vec::new();
    let mut colors = Vec::new();
    let mut uvs = Vec::new();
    let axes = [
        rng.random_range(0.5..1.5f32),
        rng.random_range(0.5..1.5f32),
        rng.random_range(0.5..1.5f32),
    ];
    for i in 0..=rings {
        let th = std::f32::consts::PI * i as f32 / rings as f32;
        for j in 0..segs {
            let ph = 2.0 * std::f32::consts::PI * j as f32 / segs as f32;
            let bump = 1.0 + 0.15 * (3.0 * th).sin() * (2.0 * ph).cos();
            positions.push([
                r * axes[0] * bump * th.sin() * ph.cos(),
                r * axes[1] * bump * th.sin() * ph.sin(),
                r * axes[2] * bump * th.cos(),
            ]);
            colors.push([
                rng.random_range(0.0..1.0f32),
                rng.random_range(0.0..1.0f32),
                rng.random_range(0.0..1.0f32),
            ]);
            uvs.push([j as f32 / segs as f32, i as f32 / rings as f32]);
        }
    }
    let mut triangles = Vec::new();
    for i in 0..rings {
        for j in 0..segs {
            let a = i * segs + j;
            let b = i * segs + (j + 1) % segs;
            let c = (i + 1) * segs + j;
            let d = (i + 1) * segs + (j + 1) % segs;
            // Counter-clockwise seen from outside.
            triangles.push([a, c, b]);
            triangles.push([b, c, d]);
        }
    }
    let mut mesh = Mesh {
        positions,
        colors: Some(colors),
        uvs: Some(uvs),
        triangles,
        ..Default::default()
    };
    mesh.compute_vertex_normals();
    mesh
}

fn random_rotation(rng: &mut ChaCha8Rng) -> [f64; 9] {
    // Uniform quaternion (Shoemake).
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

fn random_view(rng: &mut ChaCha8Rng, n_meshes: usize, width: u32, height: u32) -> View {
    let f = rng.random_range(0.8..1.6) * width as f64;
    let mut view = View::new(
        Intrinsics {
            fx: f,
            fy: f * rng.random_range(0.9..1.1),
            cx: width as f64 * rng.random_range(0.4..0.6),
            cy: height as f64 * rng.random_range(0.4..0.6),
        },
        width,
        height,
    );
    view.light = Light {
        direction: [
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            1.0,
        ],
        color: [0.8, 0.7, 0.6],
        ambient: 0.25,
        // Half the views with a highlight of random strength and sharpness.
        specular: if rng.random_bool(0.5) {
            rng.random_range(0.2..1.0)
        } else {
            0.0
        },
        shininess: rng.random_range(4.0..64.0),
    };
    let n_inst = rng.random_range(1..6);
    for k in 0..n_inst {
        // Mostly in view at 300–900 mm; some off to the side, one crossing the near plane.
        // In half of the views the near plane cuts the first instance through its middle, so
        // clipped triangles are in view.
        let z: f64 = rng.random_range(200.0..700.0);
        if k == 0 && rng.random_bool(0.5) {
            view.z_near = z + rng.random_range(-20.0..20.0);
        }
        let spread = z * 0.6;
        view.instances.push(RenderInstance {
            mesh: rng.random_range(0..n_meshes),
            rotation: random_rotation(rng),
            translation: [
                rng.random_range(-spread..spread),
                rng.random_range(-spread..spread),
                z,
            ],
            nocs: None,
        });
    }
    view
}

fn compare(gpu: &RenderedView, cpu: &RenderedView, what: &str) -> usize {
    let n = gpu.pixel_count();
    assert_eq!(gpu.depth.len(), n, "{what}");
    assert_eq!(gpu.cover_words, cpu.cover_words);
    let mut same_instance = 0usize;
    let mut foreground = 0usize;
    for p in 0..n {
        assert!(
            gpu.depth[p].is_finite(),
            "{what}: pixel {p} depth unwritten"
        );
        assert!(
            gpu.nocs[p].iter().all(|v| v.is_finite()),
            "{what}: pixel {p} nocs unwritten"
        );
        assert!(
            gpu.normal[p].iter().all(|v| v.is_finite()),
            "{what}: pixel {p}"
        );
        assert!(
            gpu.instance[p] == NO_HIT || (gpu.instance[p] as usize) < gpu.n_instances,
            "{what}: pixel {p} instance {:#x}",
            gpu.instance[p]
        );
        if gpu.instance[p] == cpu.instance[p] {
            same_instance += 1;
        }
        if cpu.instance[p] != NO_HIT {
            foreground += 1;
        }
        if gpu.instance[p] != NO_HIT
            && gpu.instance[p] == cpu.instance[p]
            && gpu.triangle[p] == cpu.triangle[p]
        {
            let (dg, dc) = (gpu.depth[p] as f64, cpu.depth[p] as f64);
            assert!(
                (dg - dc).abs() <= 1e-3 * dc.abs(),
                "{what}: pixel {p} depth {dg} vs {dc}"
            );
            for d in 0..3 {
                let (a, b) = (gpu.nocs[p][d], cpu.nocs[p][d]);
                assert!((a - b).abs() <= 1e-3, "{what}: pixel {p} nocs {a} vs {b}");
                let (a, b) = (gpu.normal[p][d], cpu.normal[p][d]);
                assert!((a - b).abs() <= 1e-2, "{what}: pixel {p} normal {a} vs {b}");
                let (a, b) = (gpu.rgb[p][d] as i32, cpu.rgb[p][d] as i32);
                assert!((a - b).abs() <= 2, "{what}: pixel {p} rgb {a} vs {b}");
            }
        } else if gpu.instance[p] == NO_HIT {
            assert_eq!(gpu.depth[p], 0.0, "{what}: background depth");
            assert_eq!(gpu.rgb[p], [0; 3], "{what}: background colour");
        }
    }
    let frac = same_instance as f64 / n as f64;
    assert!(frac >= 0.999, "{what}: instance agrees on {frac} of pixels");
    let bits = gpu.coverage.len();
    let same_bits = gpu
        .coverage
        .iter()
        .zip(&cpu.coverage)
        .filter(|(a, b)| a == b)
        .count();
    assert!(
        same_bits as f64 / bits as f64 >= 0.999,
        "{what}: coverage agrees on {same_bits} of {bits} words"
    );
    foreground
}

fn run(seed: u64, opts: RenderOptions) {
    let ctx = GpuContext::shared().expect("a GPU adapter (lavapipe in CI) is required");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut meshes = vec![
        blob(&mut rng, 60.0, 17, 23),
        blob(&mut rng, 35.0, 9, 14),
        blob(&mut rng, 90.0, 30, 41),
    ];
    meshes[1].colors = None;
    meshes[2].normals = None;
    // A textured mesh: a 5x3 checker texture.
    let mut textured = blob(&mut rng, 50.0, 12, 16);
    textured.texture = Some(Texture {
        width: 5,
        height: 3,
        rgba: (0..15)
            .flat_map(|i| {
                [
                    (i * 17) as u8,
                    (255 - i * 13) as u8,
                    (i * 40 % 256) as u8,
                    255,
                ]
            })
            .collect(),
    });
    meshes.push(textured);
    let refs: Vec<&Mesh> = meshes.iter().collect();
    let store = MeshStore::new(&ctx, &refs).unwrap();
    let sizes = [(37, 53), (128, 128), (100, 71), (9, 1), (64, 48)];
    let views: Vec<View> = sizes
        .iter()
        .map(|&(w, h)| random_view(&mut rng, meshes.len(), w, h))
        .collect();
    let mut renderer = Renderer::new(ctx.clone());
    let gpu = renderer
        .render(
            &store,
            &views,
            &RenderOptions {
                poison_outputs: true,
                ..opts
            },
        )
        .unwrap();
    let cpu = reference::render(&refs, &views, &opts);
    let mut fg = 0;
    for (i, (g, c)) in gpu.iter().zip(&cpu).enumerate() {
        fg += compare(g, c, &format!("seed {seed} view {i}"));
    }
    assert!(
        fg > 300,
        "seed {seed}: only {fg} foreground pixels, test is too weak"
    );
}

#[test]
fn gpu_matches_reference_without_culling() {
    for seed in 0..6 {
        run(seed, RenderOptions::default());
    }
}

#[test]
fn gpu_matches_reference_with_back_face_culling() {
    for seed in 100..104 {
        run(
            seed,
            RenderOptions {
                cull_back_faces: true,
                ..Default::default()
            },
        );
    }
}
