//! ICP refinement of a pose against scene points (paper, fourth stage: "predicted poses
//! are refined … with ICP"; the paper uses Open3D's point-to-plane ICP). The loop,
//! fitness / RMSE and convergence test mirror Open3D's `registration_icp`.
use crate::camera::Camera;
use crate::depth::{backproject, normals_from_depth, DepthImage};
use crate::error::{check_finite3, check_init_pose, check_len, GeomError, Result};
use crate::kabsch::kabsch_weighted;
use crate::linalg::symmetric_eigen3;
use crate::metrics::{build_tree, Tree};
use crate::pose::{exp_so3, nearest_rotation, Pose};
use glam::{DMat3, DVec3};
use kiddo::SquaredEuclidean;
use nalgebra::{SMatrix, SVector};
use rayon::prelude::*;
use std::num::NonZero;

/// Error metric minimised at each ICP step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IcpMethod {
    /// `Σ w ((T p − q) · n_q)²` (Chen & Medioni; Open3D `TransformationEstimationPointToPlane`).
    #[default]
    PointToPlane,
    /// `Σ w |T p − q|²`, solved by weighted Kabsch (Besl & McKay).
    PointToPoint,
}

/// Robust weighting of the residuals (Open3D's robust kernels).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum RobustKernel {
    /// Plain least squares (weight 1).
    #[default]
    L2,
    /// Huber with parameter k (mm): weight `min(1, k/|r|)`.
    Huber(f64),
    /// Tukey biweight with parameter k (mm): weight `(1 − (r/k)²)²` for `|r| < k`, else 0.
    Tukey(f64),
}

impl RobustKernel {
    fn weight(&self, r: f64) -> f64 {
        let a = r.abs();
        match *self {
            RobustKernel::L2 => 1.0,
            RobustKernel::Huber(k) => {
                if a <= k {
                    1.0
                } else {
                    k / a
                }
            }
            RobustKernel::Tukey(k) => {
                if a < k {
                    let x = 1.0 - (a / k) * (a / k);
                    x * x
                } else {
                    0.0
                }
            }
        }
    }
}

/// Options (defaults are Open3D's `ICPConvergenceCriteria`: 1e-6, 1e-6, 30).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpOptions {
    /// Maximum correspondence distance (mm).
    pub max_correspondence_distance: f64,
    /// Maximum iterations.
    pub max_iterations: usize,
    /// Stop when the fitness changes by less than this.
    pub relative_fitness: f64,
    /// … and the inlier RMSE changes by less than this.
    pub relative_rmse: f64,
    /// Point-to-plane (default) or point-to-point.
    pub method: IcpMethod,
    /// Robust weighting.
    pub kernel: RobustKernel,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            max_correspondence_distance: 20.0,
            max_iterations: 30,
            relative_fitness: 1e-6,
            relative_rmse: 1e-6,
            method: IcpMethod::PointToPlane,
            kernel: RobustKernel::L2,
        }
    }
}

/// Result of [`icp`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// Refined pose (model → camera).
    pub pose: Pose,
    /// Correspondences within the max distance / model points (Open3D's fitness).
    pub fitness: f64,
    /// RMSE of the correspondences (mm).
    pub inlier_rmse: f64,
    /// Number of correspondences.
    pub correspondences: usize,
    /// Iterations run.
    pub iterations: usize,
    /// Whether the relative fitness / RMSE criterion stopped the loop.
    pub converged: bool,
}

/// Scene points (camera frame) with normals and a KD-tree, built once per scene.
pub struct IcpTarget {
    points: Vec<DVec3>,
    normals: Vec<DVec3>,
    tree: Tree,
}

impl IcpTarget {
    /// From points and optional normals; without normals they are estimated by PCA of the
    /// 16 nearest neighbours and oriented towards the camera origin.
    pub fn new(points: Vec<DVec3>, normals: Option<Vec<DVec3>>) -> Result<Self> {
        if points.len() < 3 {
            return Err(GeomError::NotEnoughPoints {
                needed: 3,
                got: points.len(),
            });
        }
        check_finite3("scene points", &points)?;
        let tree = build_tree(&points);
        let normals = match normals {
            Some(n) => {
                check_len("scene normals vs points", n.len(), points.len())?;
                check_finite3("scene normals", &n)?;
                n.into_iter().map(|v| v.normalize_or_zero()).collect()
            }
            None => estimate_normals_knn(&points, &tree, 16),
        };
        Ok(Self {
            points,
            normals,
            tree,
        })
    }

    /// From a depth image (mm), the camera and an optional mask; normals from the depth
    /// image's neighbourhood ([`normals_from_depth`], radius 2 px, 20 mm depth jumps).
    pub fn from_depth(depth: &DepthImage, camera: &Camera, mask: Option<&[bool]>) -> Result<Self> {
        let bp = backproject(depth, camera, mask)?;
        let n = normals_from_depth(depth, camera, mask, 2, 20.0)?;
        Self::new(bp.points, Some(n))
    }

    /// The scene points.
    pub fn points(&self) -> &[DVec3] {
        &self.points
    }

    /// The normals.
    pub fn normals(&self) -> &[DVec3] {
        &self.normals
    }
}

fn estimate_normals_knn(points: &[DVec3], tree: &Tree, k: usize) -> Vec<DVec3> {
    let k = NonZero::new(k.min(points.len())).unwrap_or(NonZero::<usize>::MIN);
    points
        .par_iter()
        .map(|p| {
            let nb = tree.nearest_n::<SquaredEuclidean>(&p.to_array(), k);
            let mean = nb.iter().map(|n| points[n.item as usize]).sum::<DVec3>() / nb.len() as f64;
            let mut cov = DMat3::ZERO;
            for n in &nb {
                let d = points[n.item as usize] - mean;
                cov += DMat3::from_cols(d * d.x, d * d.y, d * d.z);
            }
            let Some(e) = symmetric_eigen3(&crate::pose::to_na(&cov)) else {
                return (-*p).normalize_or_zero();
            };
            let i = (0..3)
                .min_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]))
                .unwrap_or(0);
            let c = e.eigenvectors.column(i);
            let mut n = DVec3::new(c[0], c[1], c[2]).normalize_or_zero();
            if n.dot(*p) > 0.0 {
                n = -n;
            }
            n
        })
        .collect()
}

struct Corr {
    src: DVec3,
    tgt: usize,
    d2: f64,
}

fn correspondences(src: &[DVec3], pose: &Pose, target: &IcpTarget, max_d2: f64) -> Vec<Corr> {
    src.par_iter()
        .filter_map(|p| {
            let q = pose.transform_point(*p);
            let nn = target.tree.nearest_one::<SquaredEuclidean>(&q.to_array());
            (nn.distance <= max_d2).then_some(Corr {
                src: q,
                tgt: nn.item as usize,
                d2: nn.distance,
            })
        })
        .collect()
}

fn fitness_rmse(c: &[Corr], n: usize) -> (f64, f64) {
    if c.is_empty() {
        return (0.0, 0.0);
    }
    let s: f64 = c.iter().map(|c| c.d2).sum();
    (c.len() as f64 / n as f64, (s / c.len() as f64).sqrt())
}

/// One update (applied on the left) from the current correspondences.
fn step(c: &[Corr], target: &IcpTarget, opts: &IcpOptions) -> Option<Pose> {
    match opts.method {
        IcpMethod::PointToPlane => {
            let mut h = SMatrix::<f64, 6, 6>::zeros();
            let mut g = SVector::<f64, 6>::zeros();
            for c in c {
                let q = target.points[c.tgt];
                let n = target.normals[c.tgt];
                let r = (c.src - q).dot(n);
                let w = opts.kernel.weight(r);
                if w == 0.0 {
                    continue;
                }
                let a = c.src.cross(n);
                let j = [a.x, a.y, a.z, n.x, n.y, n.z];
                for i in 0..6 {
                    g[i] += w * j[i] * r;
                    for k in i..6 {
                        h[(i, k)] += w * j[i] * j[k];
                    }
                }
            }
            for i in 0..6 {
                for k in 0..i {
                    h[(i, k)] = h[(k, i)];
                }
            }
            // Tiny damping keeps directions unconstrained by the geometry still.
            let tr = (0..6).map(|i| h[(i, i)]).sum::<f64>();
            for i in 0..6 {
                h[(i, i)] += 1e-12 * tr.max(1e-300);
            }
            let x = -h.cholesky()?.solve(&g);
            let w = DVec3::new(x[0], x[1], x[2]);
            let t = DVec3::new(x[3], x[4], x[5]);
            let p = Pose::new(exp_so3(w), t);
            p.is_finite().then_some(p)
        }
        IcpMethod::PointToPoint => {
            let src: Vec<DVec3> = c.iter().map(|c| c.src).collect();
            let tgt: Vec<DVec3> = c.iter().map(|c| target.points[c.tgt]).collect();
            let w: Vec<f64> = c.iter().map(|c| opts.kernel.weight(c.d2.sqrt())).collect();
            kabsch_weighted(&src, &tgt, &w).ok()
        }
    }
}

/// Hard cap on ICP iterations, whatever `max_iterations` asks for.
pub const MAX_ICP_ITERATIONS: usize = 10_000;

/// ICP from `init`, aligning `model_points` (model frame) to the target scene points.
/// Open3D's loop: correspondences (nearest neighbour within the max distance), update,
/// new correspondences, stop when both the fitness and the RMSE change by less than the
/// relative criteria, or after `max_iterations`. Errors on bad input or when no model
/// point has a correspondence at the initial pose.
pub fn icp(
    model_points: &[DVec3],
    target: &IcpTarget,
    init: &Pose,
    opts: &IcpOptions,
) -> Result<IcpResult> {
    if model_points.len() < 3 {
        return Err(GeomError::NotEnoughPoints {
            needed: 3,
            got: model_points.len(),
        });
    }
    check_finite3("model points", model_points)?;
    let init = check_init_pose(init)?;
    let d = opts.max_correspondence_distance;
    if !(d.is_finite() && d > 0.0) {
        return Err(GeomError::InvalidOption(
            "max_correspondence_distance must be positive",
        ));
    }
    if let RobustKernel::Huber(k) | RobustKernel::Tukey(k) = opts.kernel {
        if !(k.is_finite() && k > 0.0) {
            return Err(GeomError::InvalidOption(
                "robust kernel parameter must be positive and finite",
            ));
        }
    }
    if d > crate::MAX_COORDINATE {
        return Err(GeomError::OutOfRange("max_correspondence_distance"));
    }
    if !(opts.relative_fitness >= 0.0 && opts.relative_rmse >= 0.0) {
        return Err(GeomError::InvalidOption(
            "relative criteria must be non-negative",
        ));
    }
    let max_d2 = d * d;
    let n = model_points.len();
    let mut pose = init;
    let mut corr = correspondences(model_points, &pose, target, max_d2);
    if corr.len() < 3 {
        return Err(GeomError::NotEnoughInliers {
            needed: 3,
            best: corr.len(),
        });
    }
    let (mut fit, mut rmse) = fitness_rmse(&corr, n);
    let mut iterations = 0;
    let mut converged = false;
    for _ in 0..opts.max_iterations.min(MAX_ICP_ITERATIONS) {
        iterations += 1;
        let Some(upd) = step(&corr, target, opts) else {
            break;
        };
        let np = upd.compose(&pose);
        let np = Pose::new(nearest_rotation(&np.r), np.t);
        if !np.is_finite() || np.t.abs().max_element() > crate::MAX_COORDINATE {
            break;
        }
        let nc = correspondences(model_points, &np, target, max_d2);
        if nc.len() < 3 {
            break;
        }
        let (f2, r2) = fitness_rmse(&nc, n);
        pose = np;
        corr = nc;
        let done =
            (f2 - fit).abs() < opts.relative_fitness && (r2 - rmse).abs() < opts.relative_rmse;
        fit = f2;
        rmse = r2;
        if done {
            converged = true;
            break;
        }
    }
    Ok(IcpResult {
        pose,
        fitness: fit,
        inlier_rmse: rmse,
        correspondences: corr.len(),
        iterations,
        converged,
    })
}

/// Model points whose normals face the camera at `pose` (`(R n)·(R p + t) < 0`): the
/// usual choice of ICP source points against a single depth view, since back-facing
/// points would otherwise pull the model towards the visible surface.
pub fn front_facing_points(points: &[DVec3], normals: &[DVec3], pose: &Pose) -> Result<Vec<DVec3>> {
    check_len("model normals vs points", normals.len(), points.len())?;
    Ok(points
        .iter()
        .zip(normals)
        .filter(|(p, n)| pose.transform_vector(**n).dot(pose.transform_point(**p)) < 0.0)
        .map(|(p, _)| *p)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_between;

    /// Points on a unit-ish box surface (a shape that constrains all 6 DoF).
    fn shape() -> Vec<DVec3> {
        let mut v = Vec::new();
        for i in 0..30 {
            for j in 0..30 {
                let (a, b) = (i as f64 / 29.0 - 0.5, j as f64 / 29.0 - 0.5);
                v.push(DVec3::new(a * 80.0, b * 50.0, 20.0));
                v.push(DVec3::new(a * 80.0, 25.0, b * 40.0));
                v.push(DVec3::new(40.0, a * 50.0, b * 40.0));
            }
        }
        v
    }

    #[test]
    fn both_methods_converge_on_exact_scene() {
        let m = shape();
        let gt = Pose::new(
            DMat3::from_euler(glam::EulerRot::XYZ, 0.3, 0.2, -0.4),
            DVec3::new(10.0, 5.0, 600.0),
        );
        let scene: Vec<DVec3> = m.iter().map(|p| gt.transform_point(*p)).collect();
        let target = IcpTarget::new(scene, None).unwrap();
        let init = Pose::new(
            DMat3::from_rotation_y(0.05) * gt.r,
            gt.t + DVec3::new(4.0, -3.0, 5.0),
        );
        for method in [IcpMethod::PointToPlane, IcpMethod::PointToPoint] {
            let opts = IcpOptions {
                method,
                max_iterations: 100,
                kernel: RobustKernel::Huber(5.0),
                ..Default::default()
            };
            let r = icp(&m, &target, &init, &opts).unwrap();
            assert!(
                rotation_angle_between(&r.pose.r, &gt.r).to_degrees() < 0.05,
                "{method:?} {r:?}"
            );
            assert!((r.pose.t - gt.t).length() < 0.5, "{method:?} {r:?}");
            assert!(r.fitness > 0.99 && r.inlier_rmse < 0.5);
        }
        assert!(icp(&m[..2], &target, &init, &IcpOptions::default()).is_err());
        let far = Pose::new(gt.r, gt.t + DVec3::new(0.0, 0.0, 1000.0));
        assert!(icp(&m, &target, &far, &IcpOptions::default()).is_err());
        assert!(IcpTarget::new(vec![DVec3::NAN; 5], None).is_err());
    }
}
