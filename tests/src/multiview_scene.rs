//! Synthetic multi-view scenes of LM-O models for the multi-view refiner's tests and benchmark:
//! an object seen by N cameras, its crops' "CENet predictions" rendered by the hard rasterizer
//! at the symmetry-canonical pose (optionally corrupted), and per-view initial poses perturbed
//! from the ground truth.
use std::path::Path;

use dpod::cenet::CropTransform;
use dpod::geometry::{metrics, DMat3, DVec3, NocsFrame, Pose, Symmetries};
use dpod::mesh::{Mesh, ModelInfo};
use dpod::render::{Intrinsics, MeshStore, RenderInstance, RenderOptions, Renderer, View, NO_HIT};
use dpod_refine::{MultiViewRefiner, RefineView};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Side of the square crops (px).
pub const CROP: usize = 128;
/// LM-O's camera.
pub const K: Intrinsics = Intrinsics {
    fx: 572.4114,
    fy: 573.57043,
    cx: 325.2611,
    cy: 242.04899,
};

/// One LM-O model with what the scenes and the error measures need.
pub struct Object {
    pub mesh: Mesh,
    pub info: ModelInfo,
    pub frame: NocsFrame,
    pub sym: Symmetries,
    /// Every fourth vertex, for ADD(-S) and the crop boxes.
    pub points: Vec<DVec3>,
}

/// LM-O object `id` with the mesh of `lmo/<models>/` (`models` or `models_eval`).
pub fn load(data: &Path, models: &str, id: u32) -> Object {
    let dir = data.join("lmo");
    let mesh = dpod::mesh::load_mesh(&dir.join(format!("{models}/obj_{id:06}.ply"))).unwrap();
    let infos = dpod::mesh::load_models_info(&dir.join("models/models_info.json")).unwrap();
    let info = infos[&id].clone();
    let cont = info.continuous_symmetry_pairs();
    let sym = Symmetries::from_bop(&info.symmetries_discrete, &cont).unwrap();
    let frame = NocsFrame::new(info.min.into(), info.size.into()).unwrap();
    let points = mesh
        .positions
        .iter()
        .step_by(4)
        .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    Object {
        mesh,
        info,
        frame,
        sym,
        points,
    }
}

impl Object {
    /// The multi-view refiner of this object (default mesh simplification).
    pub fn refiner(&self, ctx: &std::sync::Arc<dpod::gpu::GpuContext>) -> MultiViewRefiner {
        MultiViewRefiner::new(
            ctx.clone(),
            &self.mesh,
            self.frame,
            self.sym.clone(),
            self.info.diameter,
        )
        .unwrap()
    }
}

fn random_axis(rng: &mut impl Rng) -> DVec3 {
    loop {
        let v = DVec3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        if v.length() > 0.1 && v.length() <= 1.0 {
            return v.normalize();
        }
    }
}

/// A camera at `eye` looking at the origin (world → camera).
fn look_at(eye: DVec3) -> Pose {
    let z = (-eye).normalize();
    let up = if z.y.abs() > 0.9 { DVec3::X } else { DVec3::Y };
    let x = up.cross(z).normalize();
    let y = z.cross(x);
    let r = DMat3::from_cols(x, y, z).transpose();
    Pose::new(r, -(r * eye))
}

/// Perturbs `p` by `deg` degrees about a random axis through the object and `mm` along a
/// random direction.
pub fn perturb(p: &Pose, centre: DVec3, deg: f64, mm: f64, rng: &mut impl Rng) -> Pose {
    let r = dpod::geometry::pose::exp_so3(random_axis(rng) * deg.to_radians());
    let c = p.transform_point(centre);
    let delta = Pose::new(r, c - r * c + random_axis(rng) * mm);
    delta.compose(p)
}

/// The views of one scene and the ground-truth model → camera pose of each.
pub struct Scene {
    pub views: Vec<RefineView>,
    pub gt: Vec<Pose>,
}

/// `n` views of the object (random rotation, cameras 600–900 mm away), predictions rendered
/// by the hard rasterizer with `store`'s mesh 0 at the symmetry-canonical pose; with
/// `corrupt`, masks eroded or dilated by 2 px, 30 % of the foreground given random
/// coordinates and noise on the rest. Initial poses: 10° and 20 mm from the truth per view.
pub fn scene(
    renderer: &mut Renderer,
    store: &MeshStore,
    o: &Object,
    n: usize,
    rng: &mut ChaCha8Rng,
    corrupt: bool,
) -> Scene {
    let centre = o.frame.min + 0.5 * o.frame.size;
    let obj = Pose::new(
        dpod::geometry::pose::exp_so3(random_axis(rng) * rng.random_range(0.0..3.1)),
        DVec3::ZERO,
    );
    let obj = Pose::new(obj.r, -(obj.r * centre));
    let mut views = Vec::new();
    let mut gt = Vec::new();
    let mut rviews = Vec::new();
    let mut crops = Vec::new();
    for _ in 0..n {
        let eye = random_axis(rng) * rng.random_range(600.0..900.0);
        let w2c = look_at(eye);
        let pose = w2c.compose(&obj);
        let canon = o.sym.canonical_pose(&pose);
        // The crop of the projected box, as the pipeline would take it from a detection.
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in &o.points {
            let c = pose.transform_point(*p);
            let uv = [K.fx * c.x / c.z + K.cx, K.fy * c.y / c.z + K.cy];
            for d in 0..2 {
                lo[d] = lo[d].min(uv[d]);
                hi[d] = hi[d].max(uv[d]);
            }
        }
        let t = CropTransform::square(&[lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]], CROP, 1.1)
            .unwrap();
        let (fx, fy, cx, cy) = t.crop_intrinsics(K.fx, K.fy, K.cx, K.cy);
        let ki = Intrinsics { fx, fy, cx, cy };
        let mut v = View::new(ki, CROP as u32, CROP as u32);
        v.instances.push(RenderInstance {
            mesh: 0,
            rotation: canon.r_row_major(),
            translation: canon.t.to_array(),
            nocs: Some(dpod::render::NocsFrame {
                min: o.info.min,
                size: o.info.size,
            }),
        });
        rviews.push(v);
        crops.push((ki, w2c));
        gt.push(pose);
    }
    let rendered = renderer
        .render(store, &rviews, &RenderOptions::default())
        .unwrap();
    for (i, ((ki, w2c), r)) in crops.into_iter().zip(rendered).enumerate() {
        let mut mask: Vec<f32> = r
            .instance
            .iter()
            .map(|&id| if id == NO_HIT { 0.0 } else { 1.0 })
            .collect();
        let mut nocs = r.nocs.clone();
        if corrupt {
            corrupt_predictions(&mut mask, &mut nocs, rng);
        }
        let initial = perturb(&gt[i], centre, 10.0, 20.0, rng);
        views.push(RefineView {
            intrinsics: ki,
            width: CROP as u32,
            height: CROP as u32,
            world_to_camera: w2c,
            mask,
            nocs,
            initial: Some(initial),
        });
    }
    Scene { views, gt }
}

/// Erodes or dilates the mask by 2 px, gives the background it reaches and 30 % of the
/// foreground random coordinates, and adds noise of ±0.01 to the rest.
fn corrupt_predictions(mask: &mut [f32], nocs: &mut [[f32; 3]], rng: &mut ChaCha8Rng) {
    let grow = rng.random_bool(0.5);
    let src = mask.to_vec();
    for y in 0..CROP {
        for x in 0..CROP {
            let mut any = false;
            let mut all = true;
            for dy in -2i32..=2 {
                for dx in -2i32..=2 {
                    let (yy, xx) = (y as i32 + dy, x as i32 + dx);
                    let inside = yy >= 0 && xx >= 0 && (yy as usize) < CROP && (xx as usize) < CROP;
                    let v = inside && src[yy as usize * CROP + xx as usize] > 0.5;
                    any |= v;
                    all &= v;
                }
            }
            mask[y * CROP + x] = if (grow && any) || (!grow && all) {
                1.0
            } else {
                0.0
            };
        }
    }
    for (p, c) in nocs.iter_mut().enumerate() {
        if src[p] < 0.5 || rng.random_bool(0.3) {
            *c = [rng.random(), rng.random(), rng.random()];
        } else {
            for v in c.iter_mut() {
                *v = (*v + 0.01 * (rng.random::<f32>() - 0.5) * 2.0).clamp(0.0, 1.0);
            }
        }
    }
}

/// Rotation (deg) and translation (mm) error up to the object's symmetries.
pub fn errors(o: &Object, est: &Pose, gt: &Pose) -> (f64, f64) {
    let mut best = (f64::INFINITY, f64::INFINITY);
    for s in o.sym.bop_transformations() {
        let g = s.apply_to_pose(gt);
        let re = metrics::rotation_error_deg(&est.r, &g.r);
        let te = metrics::translation_error(est.t, g.t);
        if re + te < best.0 + best.1 {
            best = (re, te);
        }
    }
    best
}

/// ADD, or ADD-S for a symmetric object (mm).
pub fn add_error(o: &Object, est: &Pose, gt: &Pose) -> f64 {
    if o.sym.is_empty() {
        metrics::add(est, gt, &o.points).unwrap()
    } else {
        let ps = metrics::PointSet::new(o.points.clone()).unwrap();
        metrics::adds(est, gt, &ps).unwrap()
    }
}
