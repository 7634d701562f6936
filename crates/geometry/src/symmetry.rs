//! Object symmetries: BOP symmetry sets, their discretisation for MSSD / MSPD
//! (bop_toolkit `misc.get_symmetry_transformations`) and the pose disambiguation of the
//! paper (section "Handling Object Symmetries").
use crate::error::{GeomError, Result};
use crate::pose::{mat_from_row_major, Pose};
use glam::{DMat3, DVec3};

/// A symmetry transformation in the model frame, `x ↦ R x + t` (t in mm). A model is
/// symmetric under it when the transformed model looks identical; then the pose
/// `T ∘ S` renders the same image as `T`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SymTransform {
    /// Rotation.
    pub r: DMat3,
    /// Translation (mm).
    pub t: DVec3,
}

impl SymTransform {
    /// The identity.
    pub const IDENTITY: SymTransform = SymTransform {
        r: DMat3::IDENTITY,
        t: DVec3::ZERO,
    };

    /// As a [`Pose`] (model → model).
    pub fn as_pose(&self) -> Pose {
        Pose::new(self.r, self.t)
    }

    /// The symmetric equivalent `pose ∘ S` of a pose (bop_toolkit: `R_gt S.R`, `R_gt S.t + t_gt`).
    pub fn apply_to_pose(&self, pose: &Pose) -> Pose {
        pose.compose(&self.as_pose())
    }
}

/// A continuous rotational symmetry around the line `offset + λ axis` (BOP
/// `symmetries_continuous`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousSymmetry {
    /// Unit axis direction (normalised on construction).
    pub axis: DVec3,
    /// A point on the axis (mm).
    pub offset: DVec3,
}

/// The symmetries of one object, as annotated in BOP `models_info.json`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Symmetries {
    /// Discrete symmetries (rotation, translation in mm), identity not included.
    pub discrete: Vec<(DMat3, DVec3)>,
    /// Continuous symmetries.
    pub continuous: Vec<ContinuousSymmetry>,
}

/// bop_toolkit's default `max_sym_disc_step` (0.01): a continuous symmetry becomes
/// `ceil(π / 0.01) = 315` rotations.
pub const BOP_MAX_SYM_DISC_STEP: f64 = 0.01;

/// The fixed model-frame direction `d` of the discrete disambiguation rule
/// (normalised `(1, 2, 3)`; generic, i.e. on no symmetry axis of the BOP datasets).
pub const CANONICAL_VIEW_REFERENCE: DVec3 = DVec3::new(
    0.267_261_241_912_424_4,
    0.534_522_483_824_848_8,
    0.801_783_725_737_273_2,
);

/// Most rotations a continuous symmetry is discretised into (bop_toolkit's default step
/// 0.01 gives 315).
pub const MAX_CONTINUOUS_STEPS: usize = 100_000;

impl Symmetries {
    /// No symmetry.
    pub fn none() -> Self {
        Self::default()
    }

    /// From BOP's representation: `discrete` are 4×4 row-major matrices (translation in mm,
    /// as in `symmetries_discrete`), `continuous` are `(axis, offset)` pairs. Fails on
    /// non-finite values, a zero axis or a discrete rotation that is not orthonormal
    /// within 1e-3 (BOP's annotations are rounded to about 1e-6).
    pub fn from_bop(discrete: &[[f64; 16]], continuous: &[([f64; 3], [f64; 3])]) -> Result<Self> {
        let mut d = Vec::with_capacity(discrete.len());
        for m in discrete {
            if m.iter().any(|v| !v.is_finite()) {
                return Err(GeomError::NonFinite("symmetries_discrete"));
            }
            let r = mat_from_row_major(&[m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]]);
            let t = DVec3::new(m[3], m[7], m[11]);
            let err = (r.transpose() * r - DMat3::IDENTITY).abs().to_cols_array();
            if err.iter().any(|e| *e > 1e-3) || r.determinant() < 0.0 {
                return Err(GeomError::InvalidOption(
                    "symmetries_discrete: not a rotation",
                ));
            }
            d.push((r, t));
        }
        let mut c = Vec::with_capacity(continuous.len());
        for (axis, offset) in continuous {
            let a = DVec3::from_array(*axis);
            let o = DVec3::from_array(*offset);
            if !a.is_finite() || !o.is_finite() {
                return Err(GeomError::NonFinite("symmetries_continuous"));
            }
            if a.length() < 1e-12 {
                return Err(GeomError::Degenerate("symmetries_continuous: zero axis"));
            }
            c.push(ContinuousSymmetry {
                axis: a.normalize(),
                offset: o,
            });
        }
        Ok(Self {
            discrete: d,
            continuous: c,
        })
    }

    /// True when the object has no symmetry.
    pub fn is_empty(&self) -> bool {
        self.discrete.is_empty() && self.continuous.is_empty()
    }

    /// The symmetry set used by MSSD / MSPD, exactly as bop_toolkit's
    /// `get_symmetry_transformations(model_info, max_sym_disc_step)`: the identity and the
    /// discrete symmetries, each composed (`R_c R_d`, `R_c t_d + t_c`) with every
    /// discretised continuous rotation; a continuous symmetry gives
    /// `n = ceil(π / max_sym_disc_step)` rotations by `i · 2π / n`, `i = 0..n`, about its
    /// axis through its offset (`t = −R o + o`), `n` capped at [`MAX_CONTINUOUS_STEPS`].
    /// Always contains the identity first.
    pub fn transformations(&self, max_sym_disc_step: f64) -> Vec<SymTransform> {
        let mut disc = vec![SymTransform::IDENTITY];
        disc.extend(
            self.discrete
                .iter()
                .map(|(r, t)| SymTransform { r: *r, t: *t }),
        );
        let mut cont = Vec::new();
        if max_sym_disc_step.is_finite() && max_sym_disc_step > 0.0 {
            for c in &self.continuous {
                // At most MAX_CONTINUOUS_STEPS rotations: a tiny (or subnormal) step would
                // otherwise ask for billions of them.
                let n = (std::f64::consts::PI / max_sym_disc_step)
                    .ceil()
                    .clamp(1.0, MAX_CONTINUOUS_STEPS as f64) as usize;
                let step = 2.0 * std::f64::consts::PI / n as f64;
                for i in 0..n {
                    let r = DMat3::from_axis_angle(c.axis, i as f64 * step);
                    cont.push(SymTransform {
                        r,
                        t: c.offset - r * c.offset,
                    });
                }
            }
        }
        if cont.is_empty() {
            return disc;
        }
        let mut out = Vec::with_capacity(disc.len() * cont.len());
        for d in &disc {
            for c in &cont {
                out.push(SymTransform {
                    r: c.r * d.r,
                    t: c.r * d.t + c.t,
                });
            }
        }
        out
    }

    /// [`Symmetries::transformations`] with bop_toolkit's default step 0.01.
    pub fn bop_transformations(&self) -> Vec<SymTransform> {
        self.transformations(BOP_MAX_SYM_DISC_STEP)
    }

    /// The canonical (disambiguated) pose used for NOCS ground truth, paper section
    /// "Handling Object Symmetries". Equal to `pose ∘ S` for the symmetry `S` returned by
    /// [`Symmetries::canonical_symmetry`]. Let `c = −Rᵀt` be the camera centre in model
    /// coordinates; the equivalent pose `pose ∘ S` has camera centre `S⁻¹(c)`.
    ///
    /// 1. **Continuous** (first continuous symmetry, axis `a` through `o`): rotate about the
    ///    axis so that the camera lies in the half-plane spanned by `a` and the reference
    ///    `e`, where `e` is the model's Y axis made orthogonal to `a` (Z instead when
    ///    `|a·Y| > 0.99`). For `a = Z` this is the paper's rule: the camera lies in the
    ///    model's YZ plane with y > 0, the final pose being `R R_zᵀ`, `t`.
    /// 2. **Discrete**: among the candidates `pose ∘ g`, `g ∈ {I} ∪ discrete` (each followed
    ///    by step 1 when there is a continuous symmetry), choose the one whose camera
    ///    direction `ĉ_g = S⁻¹(c)/|S⁻¹(c)|` maximises `d · ĉ_g` for the fixed direction
    ///    `d = `[`CANONICAL_VIEW_REFERENCE`]; ties go to the earlier candidate. This keeps
    ///    the camera on the "base side" `d·ĉ` largest of every symmetric pair.
    ///
    /// The discrete symmetries are used as snapped by [`Symmetries::snapped_discrete`]
    /// (BOP's annotations are rounded: obj 10 of LM-O is a 179.8° rotation, so `S∘S`
    /// would be a 0.4° rotation instead of the identity).
    ///
    /// The rule is deterministic; it is discontinuous only on a measure-zero set of poses
    /// (camera on the continuous axis, or two candidates with equal `d · ĉ_g`). When the
    /// discrete set is a group (as BOP lists them: all non-identity elements), every
    /// symmetric equivalent `pose ∘ S` of a pose maps to the same canonical pose.
    pub fn canonical_pose(&self, pose: &Pose) -> Pose {
        self.canonical_symmetry(pose).apply_to_pose(pose)
    }

    /// The symmetry `S` with `canonical_pose(pose) = pose ∘ S` (the paper's `T_s`).
    pub fn canonical_symmetry(&self, pose: &Pose) -> SymTransform {
        let c = pose.camera_center_in_model();
        let cont = |s: SymTransform| -> SymTransform {
            match self.continuous.first() {
                None => s,
                Some(cs) => {
                    // Camera centre of pose ∘ s in model coordinates.
                    let cm = s.r.transpose() * (c - s.t);
                    let r = continuous_alignment(cs, cm);
                    let extra = SymTransform {
                        r,
                        t: cs.offset - r * cs.offset,
                    };
                    // pose ∘ s ∘ extra
                    SymTransform {
                        r: s.r * extra.r,
                        t: s.r * extra.t + s.t,
                    }
                }
            }
        };
        let mut best = cont(SymTransform::IDENTITY);
        let mut best_score = view_score(&best, c);
        for g in self.snapped_discrete() {
            let cand = cont(g);
            let s = view_score(&cand, c);
            if s > best_score {
                best = cand;
                best_score = s;
            }
        }
        best
    }
}

impl Symmetries {
    /// The discrete symmetries snapped to exact finite-order rotations: the rotation
    /// angle (in [0, π] about its axis `a`) is rounded to the nearest `2π m / k`,
    /// `k ≤ 12`, when within 3° (LM-O obj 11 is a 178.5° turn), and the translation loses its component along `a` (a
    /// finite-order rigid motion has none). Used by the canonical-pose rule so that the
    /// set is closed under composition to machine precision; MSSD / MSPD use BOP's
    /// values unchanged.
    pub fn snapped_discrete(&self) -> Vec<SymTransform> {
        self.discrete
            .iter()
            .map(|(r, t)| {
                let q = glam::DQuat::from_mat3(r).normalize();
                let (mut axis, mut angle) = q.to_axis_angle();
                if angle > std::f64::consts::PI {
                    angle = 2.0 * std::f64::consts::PI - angle;
                    axis = -axis;
                }
                if !(axis.is_finite() && angle > 1e-6) {
                    return SymTransform { r: *r, t: *t };
                }
                let turns = angle / (2.0 * std::f64::consts::PI);
                let snapped = (2..=12u32).find_map(|k| {
                    let m = (turns * k as f64).round();
                    let a = 2.0 * std::f64::consts::PI * m / k as f64;
                    ((a - angle).abs() < 3f64.to_radians() && m >= 1.0).then_some(a)
                });
                match snapped {
                    Some(a) => SymTransform {
                        r: DMat3::from_axis_angle(axis, a),
                        t: *t - t.dot(axis) * axis,
                    },
                    None => SymTransform { r: *r, t: *t },
                }
            })
            .collect()
    }
}

fn view_score(s: &SymTransform, c: DVec3) -> f64 {
    let cm = s.r.transpose() * (c - s.t);
    let n = cm.length();
    if !(n > 0.0) || !n.is_finite() {
        return f64::NEG_INFINITY;
    }
    CANONICAL_VIEW_REFERENCE.dot(cm / n)
}

/// Rotation `R_θ` about `cs.axis` with `R_θᵀ (cm − o)` lying in the half-plane of `a`, `e`.
fn continuous_alignment(cs: &ContinuousSymmetry, cm: DVec3) -> DMat3 {
    let a = cs.axis;
    let base = if a.dot(DVec3::Y).abs() > 0.99 {
        DVec3::Z
    } else {
        DVec3::Y
    };
    let e = (base - base.dot(a) * a).normalize();
    let w = cm - cs.offset;
    let w_perp = w - w.dot(a) * a;
    if !(w_perp.length() > 1e-12) {
        return DMat3::IDENTITY; // camera on the axis: any rotation is equivalent
    }
    let theta = e.cross(w_perp).dot(a).atan2(e.dot(w_perp));
    DMat3::from_axis_angle(a, theta)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_between;

    fn rz180() -> [f64; 16] {
        [
            -1.0, 0.0, 0.0, 2.0, 0.0, -1.0, 0.0, -4.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ]
    }

    fn poses() -> Vec<Pose> {
        let mut v = Vec::new();
        for i in 0..40 {
            let f = i as f64;
            let axis =
                DVec3::new((f * 1.3).sin(), (f * 0.7).cos(), (f * 2.1).sin() + 0.1).normalize();
            v.push(Pose::new(
                DMat3::from_axis_angle(axis, 0.2 + f * 0.37),
                DVec3::new(
                    (f * 0.9).sin() * 100.0,
                    (f * 1.7).cos() * 80.0,
                    400.0 + 20.0 * f,
                ),
            ));
        }
        v
    }

    fn same(a: &Pose, b: &Pose, tol_rad: f64, tol_mm: f64) -> bool {
        rotation_angle_between(&a.r, &b.r) < tol_rad && (a.t - b.t).length() < tol_mm
    }

    #[test]
    fn bop_discretisation_counts() {
        let s = Symmetries::from_bop(&[rz180()], &[([0.0, 0.0, 2.0], [1.0, 2.0, 0.0])]).unwrap();
        let tr = s.bop_transformations();
        assert_eq!(tr.len(), 2 * 315);
        assert_eq!(
            tr[0],
            SymTransform {
                r: DMat3::IDENTITY,
                t: DVec3::ZERO
            }
        );
        // Every continuous element keeps the axis line fixed: offset maps to itself.
        for x in &tr[..315] {
            assert!(
                (x.r * DVec3::new(1.0, 2.0, 0.0) + x.t - DVec3::new(1.0, 2.0, 0.0)).length() < 1e-9
            );
        }
        assert_eq!(
            Symmetries::from_bop(&[rz180()], &[])
                .unwrap()
                .bop_transformations()
                .len(),
            2
        );
        assert!(Symmetries::from_bop(&[[f64::NAN; 16]], &[]).is_err());
        assert!(Symmetries::from_bop(&[], &[([0.0; 3], [0.0; 3])]).is_err());
    }

    #[test]
    fn continuous_canonical_matches_paper_rule() {
        let s = Symmetries::from_bop(&[], &[([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])]).unwrap();
        for p in poses() {
            let c = s.canonical_pose(&p);
            let cam = c.camera_center_in_model();
            assert!(
                cam.x.abs() < 1e-9 * cam.length(),
                "camera not in YZ plane: {cam}"
            );
            assert!(cam.y > 0.0);
            assert_eq!(c.t, p.t);
            // Equivalent poses map to the same canonical pose.
            for k in 1..6 {
                let sym = SymTransform {
                    r: DMat3::from_rotation_z(k as f64 * 1.1),
                    t: DVec3::ZERO,
                };
                let c2 = s.canonical_pose(&sym.apply_to_pose(&p));
                assert!(same(&c, &c2, 1e-6, 1e-6));
            }
        }
    }

    #[test]
    fn continuous_with_offset_and_generic_axis() {
        let axis = DVec3::new(1.0, 1.0, 0.0).normalize();
        let o = DVec3::new(5.0, -3.0, 2.0);
        let s = Symmetries::from_bop(&[], &[(axis.to_array(), o.to_array())]).unwrap();
        for p in poses() {
            let c = s.canonical_pose(&p);
            // Camera relative to the axis lies in the half-plane of `axis` and e = Y⊥.
            let e = (DVec3::Y - DVec3::Y.dot(axis) * axis).normalize();
            let w = c.camera_center_in_model() - o;
            let w_perp = w - w.dot(axis) * axis;
            assert!(w_perp.cross(e).length() < 1e-9 * w.length() && w_perp.dot(e) > 0.0);
            for k in 1..5 {
                let r = DMat3::from_axis_angle(axis, 0.9 * k as f64);
                let g = SymTransform { r, t: o - r * o };
                assert!(same(
                    &c,
                    &s.canonical_pose(&g.apply_to_pose(&p)),
                    1e-6,
                    1e-6
                ));
            }
        }
    }

    #[test]
    fn discrete_equivalents_share_canonical_pose() {
        let s = Symmetries::from_bop(&[rz180()], &[]).unwrap();
        let sym = s.bop_transformations()[1];
        let mut flipped = 0;
        for p in poses() {
            let c = s.canonical_pose(&p);
            let c2 = s.canonical_pose(&sym.apply_to_pose(&p));
            assert!(same(&c, &c2, 1e-6, 1e-6));
            // The canonical camera is on the base side.
            let cam = c.camera_center_in_model().normalize();
            let other = SymTransform::apply_to_pose(&sym, &c)
                .camera_center_in_model()
                .normalize();
            assert!(CANONICAL_VIEW_REFERENCE.dot(cam) >= CANONICAL_VIEW_REFERENCE.dot(other));
            if !same(&c, &p, 1e-12, 1e-12) {
                flipped += 1;
            }
        }
        assert!(
            flipped > 5 && flipped < 35,
            "both sides should occur: {flipped}"
        );
    }

    #[test]
    fn group_of_four_and_continuous_plus_flip() {
        // Rotations by 90° about Z listed as BOP does (all non-identity elements).
        let m = |k: f64| {
            let r = DMat3::from_rotation_z(k * std::f64::consts::FRAC_PI_2);
            let a = crate::pose::mat_to_row_major(&r);
            [
                a[0], a[1], a[2], 0.0, a[3], a[4], a[5], 0.0, a[6], a[7], a[8], 0.0, 0.0, 0.0, 0.0,
                1.0,
            ]
        };
        let s = Symmetries::from_bop(&[m(1.0), m(2.0), m(3.0)], &[]).unwrap();
        for p in poses() {
            let c = s.canonical_pose(&p);
            for g in s.bop_transformations() {
                assert!(same(
                    &c,
                    &s.canonical_pose(&g.apply_to_pose(&p)),
                    1e-6,
                    1e-6
                ));
            }
        }
        // Cylinder: continuous about Z plus a 180° flip about X.
        let flip = [
            1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let s = Symmetries::from_bop(&[flip], &[([0.0, 0.0, 1.0], [0.0, 0.0, 0.0])]).unwrap();
        for p in poses() {
            let c = s.canonical_pose(&p);
            for g in s.transformations(0.3) {
                assert!(same(
                    &c,
                    &s.canonical_pose(&g.apply_to_pose(&p)),
                    1e-6,
                    1e-6
                ));
            }
            let cam = c.camera_center_in_model();
            assert!(cam.x.abs() < 1e-9 * cam.length() && cam.y > 0.0);
        }
    }
}
