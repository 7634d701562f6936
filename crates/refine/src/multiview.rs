//! The multi-view refiner (paper, "Multi-View Refinement With Differentiable Renderer"): one
//! pose update T_Δ, shared by every view through the known relative camera transforms, is
//! optimised by Adam on eq. 6 — the robust distance (eq. 5, Barron's ρ) between predicted and
//! rendered model coordinates over pixels foreground in both the predicted mask and the soft
//! silhouette — with the symmetry transform T_s recomputed per view after each iteration; the
//! reference frame is chosen by eq. 7.
use dpod_geometry::{NocsFrame, Pose, Symmetries};
use dpod_render::soft::{SoftFrame, SoftMesh, SoftParams, SoftRasterizer, SoftView};
use dpod_render::Intrinsics;
use glam::{DMat3, DVec3};

use crate::robust::{rho, rho_derivative};
use crate::RefineError;

/// One view of the object: its crop camera, its camera pose in a common world frame, the
/// network's predictions on the crop, and the per-view initial pose (e.g. PnP-RANSAC).
#[derive(Clone, Debug)]
pub struct RefineView {
    /// Intrinsics of the crop the predictions are on (see `CropTransform::crop_intrinsics`).
    pub intrinsics: Intrinsics,
    pub width: u32,
    pub height: u32,
    /// World → this camera (BOP `cam_R_w2c`, `cam_t_w2c`).
    pub world_to_camera: Pose,
    /// Predicted foreground probability per pixel (row-major, `width × height`).
    pub mask: Vec<f32>,
    /// Predicted NOCS per pixel (in [0, 1]³; ignored where `mask` is 0).
    pub nocs: Vec<[f32; 3]>,
    /// Initial model → camera pose of this view, when it has one.
    pub initial: Option<Pose>,
}

/// Refinement settings.
#[derive(Clone, Debug)]
pub struct RefineConfig {
    pub max_iterations: usize,
    /// The learning rate halves when the loss has not improved by this fraction for
    /// `patience` iterations; refinement stops once it has halved `halvings` times (or at
    /// `max_iterations`).
    pub tolerance: f64,
    pub patience: usize,
    pub halvings: u32,
    /// Adam step sizes: rotation (6D parameters, ≈ radians) and translation (mm).
    pub lr_rotation: f64,
    pub lr_translation: f64,
    /// Barron's α and scale c (as a fraction of the object diameter).
    pub robust_alpha: f64,
    pub robust_scale: f64,
    /// Predicted-mask threshold for the foreground indicator.
    pub mask_threshold: f32,
    pub soft: SoftParams,
    /// Report the refined pose only if it explains the predictions better (eq. 7's loss over
    /// IoU, per view) than the starting pose (the reference's, carried into every view) in a
    /// majority of the views; otherwise every view keeps its initial pose, so that the poor
    /// predictions of one view cannot pull the estimates away.
    pub require_majority: bool,
    /// A view with its own initial estimate keeps it where that estimate's score (as above)
    /// is below this fraction of the refined pose's, i.e. where the joint pose explains the
    /// view's predictions more than 1 / fraction times worse: the joint pose then is another
    /// view's solution (eq. 7's reference) that this view's evidence does not support, not a
    /// refinement of its own. 0 turns the rule off; 1 keeps every estimate that scores better.
    /// 0.5: on the demo sequence the refinement to 1.7 mm scores 0.80 × the view's own 9.5 mm
    /// estimate and must pass. On three synthetic static LM-O scenes (`dpod synth
    /// --static-scene 30 --images 10 --objects-per-image 5`, seeds 1–3, the shipped LM-O CENets,
    /// 15 pairs) 0.5 took the per-view AR 0.161 to 0.163 and 1 to 0.159 (`dpod refine
    /// --keep-initial-below`).
    pub keep_initial_below: f64,
    /// In a set of several views, a view's own initial estimate is replaced by the refined
    /// pose only when at least this many views of the set have their own estimate. With fewer,
    /// the joint pose starts from the one estimate there is and the other views' predictions
    /// are on crops placed where that estimate puts the object, so nothing independent
    /// confirms or corrects it; views without an estimate still receive the refined pose.
    /// 2: on the 50 real LM-O images with the built-in detector, most of the estimates that
    /// such one-estimate pairs moved got worse. 0 or 1 turns the rule off; a single view is
    /// refined regardless.
    pub min_own_estimates: usize,
}

impl Default for RefineConfig {
    fn default() -> Self {
        Self {
            max_iterations: 150,
            tolerance: 1e-3,
            patience: 6,
            halvings: 5,
            lr_rotation: 0.02,
            lr_translation: 2.0,
            robust_alpha: 1.0,
            robust_scale: 0.02,
            mask_threshold: 0.5,
            soft: SoftParams::default(),
            require_majority: true,
            keep_initial_below: 0.5,
            min_own_estimates: 2,
        }
    }
}

/// A refined pose.
#[derive(Clone, Debug)]
pub struct RefineResult {
    /// The refined pose in every view's camera frame (same order as the views).
    pub poses: Vec<Pose>,
    /// The view chosen as reference (eq. 7).
    pub reference: usize,
    pub iterations: usize,
    /// Loss of eq. 6 before and after.
    pub initial_loss: f64,
    pub final_loss: f64,
    /// Whether `poses` is the refined pose; `false` when [`RefineConfig::require_majority`]
    /// kept the initial ones.
    pub accepted: bool,
}

/// The refiner renders a simplified copy of the model whose distance from the original is at
/// most this fraction of the object's diameter (0.5 %: about 0.6 px when the object spans
/// 128 px), see [`MultiViewRefiner::with_mesh_tolerance`].
pub const DEFAULT_MESH_TOLERANCE: f64 = 0.005;

/// The refiner of one object model.
pub struct MultiViewRefiner {
    soft: SoftRasterizer,
    mesh: SoftMesh,
    /// Triangles of the model and of the simplified copy rendered.
    triangles: (usize, usize),
    vertices: Vec<DVec3>,
    frame: NocsFrame,
    symmetries: Symmetries,
    diameter: f64,
}

/// Per-view terms of eq. 6 at one pose.
struct ViewTerms {
    loss: f64,
    iou: f64,
    grad_sil: Vec<f32>,
    grad_nocs: Vec<[f32; 3]>,
}

impl ViewTerms {
    /// Eq. 7's per-view score, loss over IoU (no overlap scores worst).
    fn score(&self) -> f64 {
        if self.iou > 0.0 {
            self.loss / self.iou
        } else {
            f64::INFINITY
        }
    }
}

impl MultiViewRefiner {
    /// The refiner of `mesh`, rendering a copy simplified to [`DEFAULT_MESH_TOLERANCE`].
    pub fn new(
        ctx: std::sync::Arc<dpod_gpu::GpuContext>,
        mesh: &dpod_mesh::Mesh,
        frame: NocsFrame,
        symmetries: Symmetries,
        diameter: f64,
    ) -> Result<Self, RefineError> {
        Self::with_mesh_tolerance(
            ctx,
            mesh,
            frame,
            symmetries,
            diameter,
            DEFAULT_MESH_TOLERANCE,
        )
    }

    /// The refiner of `mesh`, rendering a copy simplified (`dpod_mesh::simplify`) until its
    /// distance from `mesh` would exceed `tolerance × diameter`; 0 renders `mesh` itself. The
    /// rendering cost grows with the triangles, while below a pixel the silhouette and NOCS
    /// images do not change.
    pub fn with_mesh_tolerance(
        ctx: std::sync::Arc<dpod_gpu::GpuContext>,
        mesh: &dpod_mesh::Mesh,
        frame: NocsFrame,
        symmetries: Symmetries,
        diameter: f64,
        tolerance: f64,
    ) -> Result<Self, RefineError> {
        if !(diameter.is_finite() && diameter > 0.0) {
            return Err(RefineError::Input(format!("object diameter {diameter}")));
        }
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(RefineError::Input(format!(
                "mesh tolerance {tolerance}: must be finite and at least 0"
            )));
        }
        let original_triangles = mesh.triangles.len();
        let simplified;
        let mesh = if tolerance > 0.0 {
            simplified = dpod_mesh::simplify(mesh, (tolerance * diameter) as f32, 0)
                .map_err(|e| RefineError::Input(format!("the model mesh: {e}")))?
                .mesh;
            if simplified.triangles.is_empty() {
                return Err(RefineError::Input(
                    "the model mesh simplifies to nothing (no area at this tolerance)".into(),
                ));
            }
            &simplified
        } else {
            mesh
        };
        let soft = SoftRasterizer::new(ctx);
        let rframe = dpod_render::NocsFrame {
            min: frame.min.to_array(),
            size: frame.size.to_array(),
        };
        let smesh = soft.upload(mesh, rframe)?;
        let vertices = mesh
            .positions
            .iter()
            .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect();
        Ok(Self {
            soft,
            triangles: (original_triangles, mesh.triangles.len()),
            mesh: smesh,
            vertices,
            frame,
            symmetries,
            diameter,
        })
    }

    /// Triangles of the model mesh and of the (simplified) mesh the refiner renders.
    pub fn triangle_counts(&self) -> (usize, usize) {
        self.triangles
    }

    fn soft_view(v: &RefineView, pose: &Pose) -> SoftView {
        SoftView {
            intrinsics: v.intrinsics,
            width: v.width,
            height: v.height,
            rotation: pose.r_row_major(),
            translation: pose.t.to_array(),
        }
    }

    /// Eq. 5–6 per view for the (symmetry-canonical) poses `poses`, with gradients w.r.t. the
    /// rendered silhouette and NOCS, and the render's state for the backward pass.
    fn terms(
        &mut self,
        views: &[RefineView],
        poses: &[Pose],
        cfg: &RefineConfig,
        soft: &SoftParams,
    ) -> Result<(Vec<ViewTerms>, SoftFrame), RefineError> {
        let sv: Vec<SoftView> = views
            .iter()
            .zip(poses)
            .map(|(v, p)| Self::soft_view(v, p))
            .collect();
        let (out, frame) = self.soft.forward_for_backward(&self.mesh, &sv, soft)?;
        let c = cfg.robust_scale * self.diameter;
        let size = self.frame.size;
        let mut terms = Vec::with_capacity(views.len());
        for (v, o) in views.iter().zip(&out) {
            let n = (v.width * v.height) as usize;
            let mut t = ViewTerms {
                loss: 0.0,
                iou: 0.0,
                grad_sil: vec![0.0; n],
                grad_nocs: vec![[0.0; 3]; n],
            };
            let (mut inter, mut uni) = (0.0, 0.0);
            for p in 0..n {
                let fg = v.mask[p] > cfg.mask_threshold;
                let s = o.silhouette[p] as f64;
                inter += if fg { s } else { 0.0 };
                uni += if fg { 1.0 } else { s };
                // The indicator of eq. 6: foreground in the prediction and in the render. It
                // weighs the pixel but passes no gradient (through the silhouette the loss
                // could shrink by pushing the object off badly predicted pixels), and the
                // soft silhouette's fringe, where the NOCS blend fades to the background, is
                // left out.
                if !fg || s <= 0.5 {
                    continue;
                }
                // π⁻¹ difference in model millimetres.
                let d = DVec3::from_array(v.nocs[p].map(f64::from))
                    - DVec3::from_array(o.nocs[p].map(f64::from));
                let e = d * size;
                let r = e.length();
                let l = rho(r, cfg.robust_alpha, c);
                t.loss += l;
                if r > 1e-12 {
                    // dr/dĈ = −size² ⊙ d / r.
                    let g = -rho_derivative(r, cfg.robust_alpha, c) / r * (e * size);
                    t.grad_nocs[p] = g.to_array().map(|x| x as f32);
                }
            }
            t.iou = if uni > 0.0 { inter / uni } else { 0.0 };
            terms.push(t);
        }
        Ok((terms, frame))
    }

    /// Eq. 7: the view whose initial pose, carried into every other view, explains the
    /// predictions best (loss over IoU, averaged over views with a non-zero loss).
    fn choose_reference(
        &mut self,
        views: &[RefineView],
        cams: &[Pose],
        cfg: &RefineConfig,
    ) -> Result<usize, RefineError> {
        let mut best: Option<(usize, f64)> = None;
        for (r, rv) in views.iter().enumerate() {
            let Some(init) = rv.initial else { continue };
            let poses = self.carried(cams, r, &init, &Pose::identity_like());
            let (terms, _) = self.terms(views, &poses, cfg, &cfg.soft)?;
            let scored: Vec<f64> = terms
                .iter()
                .filter(|t| t.loss > 0.0 && t.iou > 0.0)
                .map(|t| t.loss / t.iou)
                .collect();
            if scored.is_empty() {
                continue;
            }
            let s = scored.iter().sum::<f64>() / scored.len() as f64;
            if best.is_none_or(|(_, b)| s < b) {
                best = Some((r, s));
            }
        }
        best.map(|(r, _)| r).ok_or_else(|| {
            RefineError::Input("no view has an initial pose that overlaps the predictions".into())
        })
    }

    /// The pose `delta ∘ pose_ref` carried into every view, symmetry-canonical per view.
    fn carried(&self, cams: &[Pose], r: usize, pose_ref: &Pose, delta: &Pose) -> Vec<Pose> {
        let w2r = cams[r];
        let p = delta.compose(pose_ref);
        cams.iter()
            .map(|c| {
                let xi = c.compose(&w2r.inverse());
                self.symmetries.canonical_pose(&xi.compose(&p))
            })
            .collect()
    }

    /// Refines the object's pose jointly over `views` (at least one with an initial pose).
    pub fn refine(
        &mut self,
        views: &[RefineView],
        cfg: &RefineConfig,
    ) -> Result<RefineResult, RefineError> {
        if views.is_empty() {
            return Err(RefineError::Input("no views".into()));
        }
        for (i, v) in views.iter().enumerate() {
            let n = (v.width * v.height) as usize;
            if v.mask.len() != n || v.nocs.len() != n {
                return Err(RefineError::Input(format!(
                    "view {i}: {} mask and {} NOCS pixels for {}×{}",
                    v.mask.len(),
                    v.nocs.len(),
                    v.width,
                    v.height
                )));
            }
        }
        // The cameras made rigid: real BOP rotations are orthonormal only to ~1e-2, and the
        // relative transforms compose two of them, which the refined poses would inherit.
        let cams: Vec<Pose> = views
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let r = dpod_geometry::pose::nearest_rotation(&v.world_to_camera.r);
                if r.is_finite() {
                    Ok(Pose::new(r, v.world_to_camera.t))
                } else {
                    Err(RefineError::Input(format!(
                        "view {i}: camera rotation {:?}",
                        v.world_to_camera.r
                    )))
                }
            })
            .collect::<Result<_, _>>()?;
        let r = self.choose_reference(views, &cams, cfg)?;
        let pose_ref = views[r].initial.expect("the reference has an initial pose");
        let w2r = cams[r];
        let xis: Vec<Pose> = cams.iter().map(|c| c.compose(&w2r.inverse())).collect();
        // T_Δ rotates about the object's centre in the reference frame.
        let centre = pose_ref.transform_point(self.frame.min + 0.5 * self.frame.size);
        let mut a = Pose::rotation_to_6d(&DMat3::IDENTITY);
        let mut t = DVec3::ZERO;
        let mut adam = Adam::new(9);
        let mut best = (f64::INFINITY, a, t);
        let mut history: Vec<f64> = Vec::new();
        let (mut plateau_best, mut since, mut halved) = (f64::INFINITY, 0usize, 0u32);
        let mut initial_loss = f64::NAN;
        let mut start_scores: Option<Vec<f64>> = None;
        let mut iterations = 0;
        for it in 0..cfg.max_iterations {
            iterations = it + 1;
            let delta = delta_pose(&a, t, centre)?;
            let p = delta.compose(&pose_ref);
            // Per view: the full pose and T_s (as the model-space transform the canonical pose
            // applies).
            let poses: Vec<Pose> = xis
                .iter()
                .map(|xi| self.symmetries.canonical_pose(&xi.compose(&p)))
                .collect();
            // Coarse to fine: the blur σ shrinks with the learning rate (to a quarter), so the
            // last iterations see sharp edges and unblurred NOCS.
            let soft = SoftParams {
                sigma: cfg.soft.sigma * 0.5f32.powi(halved.min(2) as i32),
                ..cfg.soft
            };
            let (terms, frame) = self.terms(views, &poses, cfg, &soft)?;
            let loss: f64 = terms.iter().map(|t| t.loss).sum();
            if it == 0 {
                initial_loss = loss;
                // The starting pose at the unscaled σ: majority_better's baseline.
                start_scores = Some(terms.iter().map(ViewTerms::score).collect());
            }
            if loss < best.0 {
                best = (loss, a, t);
            }
            history.push(loss);
            if loss < plateau_best * (1.0 - cfg.tolerance) {
                plateau_best = loss;
                since = 0;
            } else {
                since += 1;
                if since >= cfg.patience {
                    halved += 1;
                    since = 0;
                    plateau_best = loss;
                    if halved > cfg.halvings {
                        break;
                    }
                }
            }
            let (gs, gn): (Vec<Vec<f32>>, Vec<Vec<[f32; 3]>>) =
                terms.into_iter().map(|t| (t.grad_sil, t.grad_nocs)).unzip();
            let gv = self.soft.backward_from(&self.mesh, &frame, &gs, &gn)?;
            // Chain to T_Δ: v = Ξ_R (R_Δ (y − c) + c + t_Δ) + Ξ_t with y = T_pr T_s x.
            let mut g_t = DVec3::ZERO;
            let mut g_r = DMat3::ZERO;
            let r_delta =
                Pose::rotation_from_6d(&a).map_err(|e| RefineError::Input(e.to_string()))?;
            for ((xi, q), g) in xis.iter().zip(&poses).zip(&gv) {
                // y = Ξ⁻¹ q x − (T_Δ − identity): recover the pre-delta reference-frame point.
                let to_ref = xi.inverse().compose(q);
                for (x, gi) in self.vertices.iter().zip(g) {
                    let gz = xi.r.transpose() * DVec3::from_array(*gi);
                    if gz == DVec3::ZERO {
                        continue;
                    }
                    let z = to_ref.transform_point(*x);
                    let yc = r_delta.transpose() * (z - centre - t);
                    g_t += gz;
                    g_r += outer(gz, yc);
                }
            }
            let g_a = grad_6d(&a, &g_r);
            let mut grad = [0.0; 9];
            grad[..6].copy_from_slice(&g_a);
            grad[6..].copy_from_slice(&g_t.to_array());
            if !grad.iter().all(|g| g.is_finite()) {
                // A degenerate render (e.g. the object leaving a view): no step, smaller
                // steps from here on.
                halved += 1;
                if halved > cfg.halvings {
                    break;
                }
                continue;
            }
            let decay = 0.5f64.powi(halved as i32);
            let lrs = [cfg.lr_rotation * decay, cfg.lr_translation * decay];
            let step = adam.step(&grad, |k| if k < 6 { lrs[0] } else { lrs[1] });
            for k in 0..6 {
                a[k] -= step[k];
            }
            // Back onto orthonormal columns: the 6D map ignores the columns' lengths and the
            // second column's component along the first, so Adam's normalised steps would
            // otherwise drift along those directions and rescale the rotation's step size.
            let r = Pose::rotation_from_6d(&a).map_err(|e| RefineError::Input(e.to_string()))?;
            a = Pose::rotation_to_6d(&r);
            if !(a.iter().all(|v| v.is_finite()) && t.is_finite()) {
                return Err(RefineError::Input("the pose update went non-finite".into()));
            }
            t -= DVec3::new(step[6], step[7], step[8]);
        }
        // The last iterate (the learning rate has decayed onto the minimum); the lowest-loss
        // one only if the loss went non-finite, since fewer overlapping pixels can also lower
        // eq. 6.
        let (final_loss, a, t) = if history.last().is_some_and(|l| l.is_finite()) {
            (*history.last().expect("one iteration"), a, t)
        } else {
            best
        };
        let delta = delta_pose(&a, t, centre)?;
        let p = delta.compose(&pose_ref);
        let mut poses: Vec<Pose> = xis.iter().map(|xi| xi.compose(&p)).collect();
        let start: Vec<Pose> = xis.iter().map(|xi| xi.compose(&pose_ref)).collect();
        // Both rules judge the refined pose by its per-view scores: rendered once.
        let refined_scores = if cfg.require_majority || cfg.keep_initial_below > 0.0 {
            self.scores(views, &poses, cfg)?
        } else {
            Vec::new()
        };
        let accepted = !cfg.require_majority
            || self.majority_better(views, &refined_scores, &start, start_scores, cfg)?;
        if accepted && cfg.keep_initial_below > 0.0 {
            self.keep_supported_initial(views, &mut poses, &refined_scores, cfg)?;
        }
        let own_estimates = views.iter().filter(|v| v.initial.is_some()).count();
        if accepted && views.len() > 1 && own_estimates < cfg.min_own_estimates {
            // Too few independent estimates: each keeps its own (see `min_own_estimates`).
            for (p, v) in poses.iter_mut().zip(views) {
                if let Some(initial) = v.initial {
                    *p = initial;
                }
            }
        }
        if !accepted {
            // As if unrefined: each view's own estimate, the reference's carried elsewhere.
            poses = views
                .iter()
                .zip(start)
                .map(|(v, s)| v.initial.unwrap_or(s))
                .collect();
        }
        Ok(RefineResult {
            poses,
            reference: r,
            iterations,
            initial_loss,
            final_loss,
            accepted,
        })
    }

    /// Eq. 7's score (eq. 6's loss over the IoU of the predicted mask and the silhouette) of
    /// `poses` in each view, at the unscaled σ, the poses taken to their symmetry-canonical form.
    fn scores(
        &mut self,
        views: &[RefineView],
        poses: &[Pose],
        cfg: &RefineConfig,
    ) -> Result<Vec<f64>, RefineError> {
        let canon: Vec<Pose> = poses
            .iter()
            .map(|p| self.symmetries.canonical_pose(p))
            .collect();
        let (terms, _) = self.terms(views, &canon, cfg, &cfg.soft)?;
        Ok(terms.iter().map(ViewTerms::score).collect())
    }

    /// Replaces `refined[k]` (scored `refined_scores[k]`) by view `k`'s own initial pose where
    /// that scores much better in view `k` (see [`RefineConfig::keep_initial_below`]).
    fn keep_supported_initial(
        &mut self,
        views: &[RefineView],
        refined: &mut [Pose],
        refined_scores: &[f64],
        cfg: &RefineConfig,
    ) -> Result<(), RefineError> {
        if views.iter().all(|v| v.initial.is_none()) {
            return Ok(());
        }
        let own: Vec<Pose> = views
            .iter()
            .zip(refined.iter())
            .map(|(v, r)| v.initial.unwrap_or(*r))
            .collect();
        let own_scores = self.scores(views, &own, cfg)?;
        for (k, v) in views.iter().enumerate() {
            if let Some(initial) = v.initial {
                if own_scores[k] < cfg.keep_initial_below * refined_scores[k] {
                    refined[k] = initial;
                }
            }
        }
        Ok(())
    }

    /// Whether the refined poses (scored `refined_scores` per view) score better than `start`
    /// (poses per view) in more than half of the views (score: see [`Self::scores`]; covering
    /// fewer predicted pixels does not count as explaining them; no overlap scores worst).
    fn majority_better(
        &mut self,
        views: &[RefineView],
        refined_scores: &[f64],
        start: &[Pose],
        start_scores: Option<Vec<f64>>,
        cfg: &RefineConfig,
    ) -> Result<bool, RefineError> {
        let before = match start_scores {
            Some(s) => s,
            None => self.scores(views, start, cfg)?,
        };
        let better = refined_scores
            .iter()
            .zip(&before)
            .filter(|(a, b)| a < b)
            .count();
        Ok(2 * better > views.len())
    }
}

fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// T_Δ: `z = R(a) (y − c) + c + t`.
fn delta_pose(a: &[f64; 6], t: DVec3, c: DVec3) -> Result<Pose, RefineError> {
    let r = Pose::rotation_from_6d(a).map_err(|e| RefineError::Input(e.to_string()))?;
    Ok(Pose::new(r, c + t - r * c))
}

/// d⟨G, R(a)⟩/da by central differences of the 6D → rotation map (smooth; six evaluations).
fn grad_6d(a: &[f64; 6], g: &DMat3) -> [f64; 6] {
    let f = |v: &[f64; 6]| -> f64 {
        let r = Pose::rotation_from_6d(v).unwrap_or(DMat3::IDENTITY);
        (0..3).map(|i| g.col(i).dot(r.col(i))).sum()
    };
    let mut out = [0.0; 6];
    for k in 0..6 {
        let h = 1e-6;
        let (mut p, mut m) = (*a, *a);
        p[k] += h;
        m[k] -= h;
        out[k] = (f(&p) - f(&m)) / (2.0 * h);
    }
    out
}

/// Adam on a small parameter vector (the 9 pose parameters).
struct Adam {
    m: Vec<f64>,
    v: Vec<f64>,
    t: i32,
}

impl Adam {
    fn new(n: usize) -> Self {
        Self {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
        }
    }

    fn step(&mut self, g: &[f64], lr: impl Fn(usize) -> f64) -> Vec<f64> {
        let (b1, b2, eps): (f64, f64, f64) = (0.9, 0.999, 1e-12);
        self.t += 1;
        let c1 = 1.0 - b1.powi(self.t);
        let c2 = 1.0 - b2.powi(self.t);
        (0..g.len())
            .map(|k| {
                self.m[k] = b1 * self.m[k] + (1.0 - b1) * g[k];
                self.v[k] = b2 * self.v[k] + (1.0 - b2) * g[k] * g[k];
                lr(k) * (self.m[k] / c1) / ((self.v[k] / c2).sqrt() + eps)
            })
            .collect()
    }
}

trait IdentityLike {
    fn identity_like() -> Self;
}

impl IdentityLike for Pose {
    fn identity_like() -> Self {
        Pose::new(DMat3::IDENTITY, DVec3::ZERO)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_6d_gradient_matches_the_rotation_derivative() {
        let a = Pose::rotation_to_6d(&dpod_geometry::pose::exp_so3(DVec3::new(0.3, -0.2, 0.5)));
        let g = DMat3::from_cols_array(&[0.3, -1.0, 0.2, 0.5, 0.1, -0.7, 0.9, 0.4, -0.2]);
        let d = grad_6d(&a, &g);
        // Against a coarser difference of the same function: consistent and nonzero.
        assert!(d.iter().any(|v| v.abs() > 1e-3));
        let f = |v: &[f64; 6]| -> f64 {
            let r = Pose::rotation_from_6d(v).unwrap();
            (0..3).map(|i| g.col(i).dot(r.col(i))).sum()
        };
        for k in 0..6 {
            let h = 1e-4;
            let (mut p, mut m) = (a, a);
            p[k] += h;
            m[k] -= h;
            let fd = (f(&p) - f(&m)) / (2.0 * h);
            assert!((fd - d[k]).abs() < 1e-5, "{k}: {} vs {fd}", d[k]);
        }
    }

    #[test]
    fn the_delta_pose_rotates_about_the_centre() {
        let c = DVec3::new(10.0, -5.0, 700.0);
        let a = Pose::rotation_to_6d(&dpod_geometry::pose::exp_so3(DVec3::new(0.0, 0.4, 0.0)));
        let d = delta_pose(&a, DVec3::ZERO, c).unwrap();
        assert!((d.transform_point(c) - c).length() < 1e-9);
        let d = delta_pose(&a, DVec3::new(1.0, 2.0, 3.0), c).unwrap();
        assert!((d.transform_point(c) - c - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-9);
    }
}
