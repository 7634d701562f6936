//! P3P by Grunert's method (J. A. Grunert 1841, in the formulation of Haralick, Lee,
//! Ottenberg, Nölle: "Review and analysis of solutions of the three point perspective
//! pose estimation problem", IJCV 1994), with a fourth point to pick among the up to
//! four solutions.
use crate::camera::Camera;
use crate::error::{check_finite2, check_finite3, GeomError, Result};
use crate::kabsch::kabsch;
use crate::pose::Pose;
use glam::{DVec2, DVec3};
#[cfg(test)]
use nalgebra::Matrix4;

/// Real roots of `a4 v⁴ + a3 v³ + a2 v² + a1 v + a0` by Ferrari's method (closed form: a
/// resolvent cubic, then two quadratics), each polished by two Newton steps. A complex pair
/// whose imaginary part is below `1e-6 (1 + |re|)` counts as a double real root. About 10×
/// cheaper than the companion matrix's eigenvalues ([`quartic_real_roots_companion`], the
/// reference in the tests), which made up most of a P3P hypothesis.
fn quartic_real_roots(c: [f64; 5]) -> Vec<f64> {
    let Some([b3, b2, b1, b0]) = monic(c) else {
        return Vec::new();
    };
    // v = y - s turns it into y⁴ + p y² + q y + r.
    let s = b3 / 4.0;
    let s2 = s * s;
    let p = b2 - 6.0 * s2;
    let q = b1 - 2.0 * b2 * s + 8.0 * s2 * s;
    let r = b0 - b1 * s + b2 * s2 - 3.0 * s2 * s2;
    // (y² + p/2 + m)² = (√(2m) y - h)² for a root m ≥ 0 of the resolvent
    // m³ + p m² + (p²/4 - r) m - q²/8 (there is one: the cubic is ≤ 0 at 0), h = q / (2√(2m)).
    let m = cubic_largest_real_root(p, p * p / 4.0 - r, -q * q / 8.0).max(0.0);
    let sq = (2.0 * m).sqrt();
    let scale = 1.0 + p.abs() + r.abs().sqrt();
    let h = if sq > 1e-7 * scale {
        q / (2.0 * sq)
    } else {
        // q ≈ 0: h² = (m + p/2)² - r without the 0/0.
        ((m + p / 2.0).powi(2) - r).max(0.0).sqrt().copysign(q)
    };
    let mut out = Vec::with_capacity(4);
    for (a, c) in [(-sq, p / 2.0 + m + h), (sq, p / 2.0 + m - h)] {
        // y² + a y + c.
        let d = a * a / 4.0 - c;
        if d >= 0.0 {
            let k = -a / 2.0 - d.sqrt().copysign(a);
            let y2 = if k != 0.0 { c / k } else { 0.0 };
            out.extend([k - s, y2 - s]);
        } else {
            let re = -a / 2.0 - s;
            if (-d).sqrt() <= 1e-6 * (1.0 + re.abs()) {
                out.extend([re, re]);
            }
        }
    }
    out.retain_mut(|v| {
        *v = newton_polish(*v, [b3, b2, b1, b0]);
        v.is_finite()
    });
    out
}

/// `[a3, a2, a1, a0] / a4`, or `None` when the leading coefficient vanishes or a
/// coefficient is not finite.
fn monic(c: [f64; 5]) -> Option<[f64; 4]> {
    let [a4, a3, a2, a1, a0] = c;
    if !(a4.abs() > 1e-14 * (a3.abs() + a2.abs() + a1.abs() + a0.abs())) {
        return None;
    }
    let b = [a3 / a4, a2 / a4, a1 / a4, a0 / a4];
    b.iter().all(|b| b.is_finite()).then_some(b)
}

/// Two Newton steps on the monic quartic `v⁴ + b3 v³ + b2 v² + b1 v + b0`.
fn newton_polish(mut v: f64, [b3, b2, b1, b0]: [f64; 4]) -> f64 {
    for _ in 0..2 {
        let f = (((v + b3) * v + b2) * v + b1) * v + b0;
        let df = ((4.0 * v + 3.0 * b3) * v + 2.0 * b2) * v + b1;
        if df.abs() > 1e-300 {
            v -= f / df;
        }
    }
    v
}

/// The largest real root of `x³ + a2 x² + a1 x + a0` (Cardano / Viète, then two Newton steps).
fn cubic_largest_real_root(a2: f64, a1: f64, a0: f64) -> f64 {
    let sh = a2 / 3.0;
    // x = t - a2/3: t³ + pp t + qq.
    let pp = a1 - a2 * sh;
    let qq = 2.0 * sh * sh * sh - sh * a1 + a0;
    let disc = (qq / 2.0).powi(2) + (pp / 3.0).powi(3);
    let t = if disc > 0.0 {
        // One real root; the cube root of the larger-magnitude term avoids cancellation.
        let u = (-qq / 2.0 - disc.sqrt().copysign(qq)).cbrt();
        if u != 0.0 {
            u - pp / (3.0 * u)
        } else {
            0.0
        }
    } else if pp < 0.0 {
        // Three real roots: Viète's cosines; k = 0 is the largest.
        let rr = (-pp / 3.0).sqrt();
        let cos = (-qq / (2.0 * rr * rr * rr)).clamp(-1.0, 1.0);
        2.0 * rr * (cos.acos() / 3.0).cos()
    } else {
        0.0
    };
    let mut x = t - sh;
    for _ in 0..2 {
        let f = ((x + a2) * x + a1) * x + a0;
        let df = (3.0 * x + 2.0 * a2) * x + a1;
        if df.abs() > 1e-300 {
            let nx = x - f / df;
            if nx.is_finite() {
                x = nx;
            }
        }
    }
    x
}

/// Real roots of the quartic as the eigenvalues of its companion matrix (a capped Schur
/// decomposition), each polished by two Newton steps: the slower reference of
/// [`quartic_real_roots`].
#[cfg(test)]
fn quartic_real_roots_companion(c: [f64; 5]) -> Vec<f64> {
    let Some([b3, b2, b1, b0]) = monic(c) else {
        return Vec::new();
    };
    let m = Matrix4::new(
        -b3, -b2, -b1, -b0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0,
    );
    // Capped Schur iteration: the uncapped `complex_eigenvalues` spins forever on
    // coefficients that are NaN or overflow (issue 18).
    let Some(ev) = crate::linalg::complex_eigenvalues4(&m) else {
        return Vec::new();
    };
    ev.iter()
        .filter(|z| z.im.abs() <= 1e-6 * (1.0 + z.re.abs()))
        .map(|z| newton_polish(z.re, [b3, b2, b1, b0]))
        .filter(|v| v.is_finite())
        .collect()
}

/// Largest magnitude of normalised image coordinates (`K⁻¹ [u v 1]`) the solvers accept:
/// rays at most 1e-15 rad from the image plane, far outside any real field of view.
pub(crate) const MAX_NORMALIZED: f64 = 1e15;

/// Every pose (up to four) of Grunert's P3P for three correspondences between pixels
/// `points_2d` and model points `points_3d` (`points_2d ≈ project(R X + t)`), sorted by
/// nothing in particular. The public entry of the minimal solver that
/// [`crate::pnp_ransac`] uses with a fourth point (e.g. for fuzzing). Errors on non-finite or
/// out-of-range values and bad intrinsics; degenerate configurations (coincident or collinear
/// model points) give an empty list or an error.
pub fn p3p_solutions(
    camera: &Camera,
    points_2d: &[DVec2; 3],
    points_3d: &[DVec3; 3],
) -> Result<Vec<Pose>> {
    check_finite2("points_2d", points_2d)?;
    check_finite3("points_3d", points_3d)?;
    camera.check()?;
    let x: [DVec2; 3] = std::array::from_fn(|i| camera.normalize(points_2d[i]));
    check_normalized(&x)?;
    Ok(p3p(&x, points_3d))
}

/// Refuses normalised image coordinates that are non-finite or beyond [`MAX_NORMALIZED`].
pub(crate) fn check_normalized(x: &[DVec2]) -> Result<()> {
    if x.iter()
        .all(|p| p.is_finite() && p.abs().max_element() <= MAX_NORMALIZED)
    {
        Ok(())
    } else {
        Err(GeomError::OutOfRange("normalised image points"))
    }
}

/// Grunert's quartic in `v = s3 / s1` for three normalised image points and model points.
struct Grunert {
    /// Unit rays through the image points.
    rays: [DVec3; 3],
    /// Squared model distances `|X1 - X2|²`, `|X0 - X2|²`, `|X0 - X1|²`.
    d2: [f64; 3],
    /// Cosines of the angles between rays (1, 2), (0, 2), (0, 1).
    cos: [f64; 3],
    /// `(a² - c²) / b²`.
    amc: f64,
    /// Coefficients, highest degree first.
    coeffs: [f64; 5],
}

impl Grunert {
    fn new(x: &[DVec2; 3], pw: &[DVec3; 3]) -> Option<Self> {
        if !x.iter().all(|p| p.is_finite()) || !pw.iter().all(|p| p.is_finite()) {
            return None;
        }
        let j: [DVec3; 3] = std::array::from_fn(|i| DVec3::new(x[i].x, x[i].y, 1.0).normalize());
        let a2 = (pw[1] - pw[2]).length_squared();
        let b2 = (pw[0] - pw[2]).length_squared();
        let c2 = (pw[0] - pw[1]).length_squared();
        if !(a2 > 0.0 && b2 > 0.0 && c2 > 0.0) {
            return None;
        }
        let (ca, cb, cg) = (j[1].dot(j[2]), j[0].dot(j[2]), j[0].dot(j[1]));
        let amc = (a2 - c2) / b2;
        let apc = (a2 + c2) / b2;
        let bmc = (b2 - c2) / b2;
        let bma = (b2 - a2) / b2;
        let (a_b, c_b) = (a2 / b2, c2 / b2);
        let coeffs = [
            (amc - 1.0).powi(2) - 4.0 * c_b * ca * ca,
            4.0 * (amc * (1.0 - amc) * cb - (1.0 - apc) * ca * cg + 2.0 * c_b * ca * ca * cb),
            2.0 * (amc * amc - 1.0 + 2.0 * amc * amc * cb * cb + 2.0 * bmc * ca * ca
                - 4.0 * apc * ca * cb * cg
                + 2.0 * bma * cg * cg),
            4.0 * (-amc * (1.0 + amc) * cb + 2.0 * a_b * cg * cg * cb - (1.0 - apc) * ca * cg),
            (1.0 + amc).powi(2) - 4.0 * a_b * cg * cg,
        ];
        Some(Self {
            rays: j,
            d2: [a2, b2, c2],
            cos: [ca, cb, cg],
            amc,
            coeffs,
        })
    }
}

/// Up to four poses with `x_i ∝ R X_i + t` for three normalised image points `x`
/// (`K⁻¹ [u v 1]`) and model points `pw`.
pub(crate) fn p3p(x: &[DVec2; 3], pw: &[DVec3; 3]) -> Vec<Pose> {
    let Some(g) = Grunert::new(x, pw) else {
        return Vec::new();
    };
    let (j, [a2, b2, c2], [ca, cb, cg], amc) = (g.rays, g.d2, g.cos, g.amc);
    let mut out = Vec::with_capacity(4);
    for v in quartic_real_roots(g.coeffs) {
        if v <= 0.0 {
            continue;
        }
        let den = 2.0 * (cg - v * ca);
        if den.abs() < 1e-12 {
            continue;
        }
        let u = ((-1.0 + amc) * v * v - 2.0 * amc * cb * v + 1.0 + amc) / den;
        if u <= 0.0 {
            continue;
        }
        let q = 1.0 + v * v - 2.0 * v * cb;
        if q <= 0.0 {
            continue;
        }
        let s1 = (b2 / q).sqrt();
        let d = refine_depths([s1, u * s1, v * s1], [ca, cb, cg], [a2, b2, c2]);
        let pc = [j[0] * d[0], j[1] * d[1], j[2] * d[2]];
        if let Ok(p) = kabsch(pw, &pc) {
            if p.is_finite() {
                out.push(p);
            }
        }
    }
    out
}

/// Gauss–Newton on the three depths `s` of the law-of-cosines equations
/// `s_i² + s_j² − 2 s_i s_j cos θ_ij = d_ij²` (at most 5 steps, each kept only if it lowers
/// the residual). Grunert's quartic is ill-conditioned when the rays are nearly parallel (a
/// small object far away: its roots cluster and lose half their digits); the polish restores
/// them where the equations themselves are well conditioned.
fn refine_depths(mut s: [f64; 3], cos: [f64; 3], d2: [f64; 3]) -> [f64; 3] {
    let [ca, cb, cg] = cos;
    let [a2, b2, c2] = d2;
    let res = |s: &[f64; 3]| -> DVec3 {
        DVec3::new(
            s[1] * s[1] + s[2] * s[2] - 2.0 * s[1] * s[2] * ca - a2,
            s[0] * s[0] + s[2] * s[2] - 2.0 * s[0] * s[2] * cb - b2,
            s[0] * s[0] + s[1] * s[1] - 2.0 * s[0] * s[1] * cg - c2,
        )
    };
    let mut r = res(&s);
    for _ in 0..5 {
        let e = r.length_squared();
        if !(e > 0.0) || !e.is_finite() {
            break;
        }
        // Rows: ∂r_a, ∂r_b, ∂r_c over (s0, s1, s2); glam matrices are column-major.
        let jac = glam::DMat3::from_cols(
            DVec3::new(0.0, 2.0 * (s[0] - s[2] * cb), 2.0 * (s[0] - s[1] * cg)),
            DVec3::new(2.0 * (s[1] - s[2] * ca), 0.0, 2.0 * (s[1] - s[0] * cg)),
            DVec3::new(2.0 * (s[2] - s[1] * ca), 2.0 * (s[2] - s[0] * cb), 0.0),
        );
        let det = jac.determinant();
        if !(det.abs() > 1e-300) || !det.is_finite() {
            break;
        }
        let step = jac.inverse() * r;
        let cand = [s[0] - step.x, s[1] - step.y, s[2] - step.z];
        let rc = res(&cand);
        if !(rc.length_squared() < e) || cand.iter().any(|v| !(*v > 0.0)) {
            break;
        }
        s = cand;
        r = rc;
    }
    s
}

/// P3P on the first three correspondences, keeping the solution with the smallest
/// reprojection error (normalised coordinates) on the remaining ones.
pub(crate) fn p3p_disambiguated(x: &[DVec2], pw: &[DVec3]) -> Option<Pose> {
    if x.len() < 3 || pw.len() < 3 {
        return None;
    }
    let sols = p3p(&[x[0], x[1], x[2]], &[pw[0], pw[1], pw[2]]);
    let err = |p: &Pose| -> f64 {
        x[3..]
            .iter()
            .zip(&pw[3..])
            .map(|(q, w)| {
                let c = p.transform_point(*w);
                if c.z <= 0.0 {
                    f64::INFINITY
                } else {
                    (DVec2::new(c.x / c.z, c.y / c.z) - *q).length_squared()
                }
            })
            .sum()
    };
    sols.into_iter()
        .map(|p| (err(&p), p))
        .filter(|(e, _)| e.is_finite())
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, p)| p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::rotation_angle_between;
    use glam::DMat3;

    /// Ferrari's roots against the companion matrix's on fresh random quartics: with 4, 2 or 0
    /// real roots (products of random linear and quadratic factors, a random scale) and the
    /// Grunert quartics of random P3P configurations, the same real roots to 1e-7 relative (more
    /// where the roots are ill-conditioned, see `sensitivity`).
    #[test]
    fn ferrari_matches_companion_eigenvalues() {
        use rand::{Rng, SeedableRng};
        let seed: u64 = rand::random();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mul = |a: &[f64], b: &[f64]| -> Vec<f64> {
            let mut o = vec![0.0; a.len() + b.len() - 1];
            for (i, x) in a.iter().enumerate() {
                for (j, y) in b.iter().enumerate() {
                    o[i + j] += x * y;
                }
            }
            o
        };
        let mut quartics = Vec::new();
        for k in 0..3000 {
            // Highest degree first.
            let mut poly = vec![rng.random_range(0.1..10.0) * if k % 2 == 0 { 1.0 } else { -1.0 }];
            for _ in 0..2 {
                let f = if rng.random_bool(0.5) {
                    let (r1, r2) = (rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
                    vec![1.0, -(r1 + r2), r1 * r2]
                } else {
                    let (re, im): (f64, f64) =
                        (rng.random_range(-5.0..5.0), rng.random_range(0.01..5.0));
                    vec![1.0, -2.0 * re, re * re + im * im]
                };
                poly = mul(&poly, &f);
            }
            quartics.push([poly[0], poly[1], poly[2], poly[3], poly[4]]);
        }
        let mut p3p_cases = 0;
        while p3p_cases < 2000 {
            let pw: [DVec3; 3] = std::array::from_fn(|_| {
                DVec3::new(
                    rng.random_range(-80.0..80.0),
                    rng.random_range(-80.0..80.0),
                    rng.random_range(-80.0..80.0),
                )
            });
            let t = DVec3::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
                rng.random_range(400.0..1500.0),
            );
            let x: [DVec2; 3] = std::array::from_fn(|i| {
                let c = pw[i] + t;
                DVec2::new(c.x / c.z, c.y / c.z)
            });
            if let Some(g) = Grunert::new(&x, &pw) {
                quartics.push(g.coeffs);
                p3p_cases += 1;
            }
        }
        let mut compared = 0;
        for c in quartics {
            let mut fast = quartic_real_roots(c);
            let mut reference = quartic_real_roots_companion(c);
            fast.sort_by(f64::total_cmp);
            reference.sort_by(f64::total_cmp);
            // Roots within 1e-6 of a double root may be classed as a complex pair by one
            // method and as two real roots by the other; compare the well-separated ones.
            let separated = |v: &[f64]| {
                v.windows(2)
                    .all(|w| (w[1] - w[0]).abs() > 1e-4 * (1.0 + w[0].abs()))
            };
            if !separated(&reference) || !separated(&fast) {
                continue;
            }
            assert_eq!(
                fast.len(),
                reference.len(),
                "seed {seed}: {c:?}: Ferrari {fast:?}, companion {reference:?}"
            );
            // Backward-stable root finders move a root by up to about ε Σ|c_i||v|^i / |p'(v)|
            // (first order), which is large where roots cluster, complex ones included (a
            // near-quadruple root left two real roots 0.002 apart that the methods placed
            // 8e-7 apart); the tolerance grows with that conditioning.
            let sensitivity = |v: f64| {
                let (mut scale, mut slope) = (0.0, 0.0);
                for (i, ci) in c.iter().enumerate() {
                    let k = (4 - i) as i32;
                    scale += ci.abs() * v.abs().powi(k);
                    if k > 0 {
                        slope += f64::from(k) * ci * v.powi(k - 1);
                    }
                }
                f64::EPSILON * scale / slope.abs()
            };
            for (a, b) in fast.iter().zip(&reference) {
                assert!(
                    (a - b).abs() <= 1e-7 * (1.0 + b.abs()) + 64.0 * sensitivity(*b),
                    "seed {seed}: {c:?}: Ferrari {fast:?}, companion {reference:?}"
                );
            }
            compared += 1;
        }
        assert!(compared > 4500, "only {compared} quartics compared");
    }

    #[test]
    fn exact_recovery() {
        let mut worst: f64 = 0.0;
        for k in 0..50 {
            let f = k as f64;
            let gt = Pose::new(
                DMat3::from_euler(glam::EulerRot::XYZ, f * 0.7, -f * 0.3, f * 1.1),
                DVec3::new(
                    (f * 0.9).sin() * 50.0,
                    (f * 0.4).cos() * 40.0,
                    400.0 + 20.0 * f,
                ),
            );
            let pw: Vec<DVec3> = (0..4)
                .map(|i| {
                    let g = (i + 4 * k) as f64 + 0.5;
                    DVec3::new(
                        (g * 1.37).sin() * 50.0,
                        (g * 0.77).cos() * 40.0,
                        (g * 2.31).sin() * 30.0,
                    )
                })
                .collect();
            let x: Vec<DVec2> = pw
                .iter()
                .map(|p| {
                    let c = gt.transform_point(*p);
                    DVec2::new(c.x / c.z, c.y / c.z)
                })
                .collect();
            let p = p3p_disambiguated(&x, &pw).expect("a solution");
            worst = worst.max(rotation_angle_between(&p.r, &gt.r).to_degrees());
            assert!((p.t - gt.t).length() < 1e-3, "case {k}: {p:?} vs {gt:?}");
        }
        assert!(worst < 1e-3, "{worst}");
        assert!(p3p(&[DVec2::ZERO; 3], &[DVec3::ZERO; 3]).is_empty());
    }
}
