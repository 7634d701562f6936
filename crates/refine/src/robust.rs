//! Barron's general robust loss ("A General and Adaptive Robust Loss Function", CVPR 2019), the
//! distance ρ of the refiner's per-pixel loss (paper eq. 5).

/// `ρ(x, α, c)`: α = 2 is L2 (`½ (x/c)²`), α = 1 pseudo-Huber (`sqrt((x/c)² + 1) − 1`), α = 0
/// Cauchy (`log(½ (x/c)² + 1)`), α → −∞ Welsch; `c > 0` is the scale below which it is
/// quadratic.
pub fn rho(x: f64, alpha: f64, c: f64) -> f64 {
    let z = (x / c).powi(2);
    if alpha == 2.0 {
        0.5 * z
    } else if alpha == 0.0 {
        (0.5 * z).ln_1p()
    } else if alpha == f64::NEG_INFINITY {
        1.0 - (-0.5 * z).exp()
    } else {
        let b = (alpha - 2.0).abs();
        b / alpha * ((z / b + 1.0).powf(alpha / 2.0) - 1.0)
    }
}

/// `dρ/dx`.
pub fn rho_derivative(x: f64, alpha: f64, c: f64) -> f64 {
    let z = (x / c).powi(2);
    let s = x / (c * c);
    if alpha == 2.0 {
        s
    } else if alpha == 0.0 {
        2.0 * x / (x * x + 2.0 * c * c)
    } else if alpha == f64::NEG_INFINITY {
        s * (-0.5 * z).exp()
    } else {
        let b = (alpha - 2.0).abs();
        s * (z / b + 1.0).powf(alpha / 2.0 - 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_derivative_matches_central_differences_for_every_shape() {
        for alpha in [2.0, 1.0, 0.5, 0.0, -2.0, f64::NEG_INFINITY] {
            for c in [0.3, 2.0] {
                for x in [-3.1, -0.4, 0.05, 0.7, 5.0] {
                    let h = 1e-6;
                    let fd = (rho(x + h, alpha, c) - rho(x - h, alpha, c)) / (2.0 * h);
                    let d = rho_derivative(x, alpha, c);
                    assert!(
                        (fd - d).abs() < 1e-6 * (1.0 + d.abs()),
                        "α {alpha} c {c} x {x}: {d} vs {fd}"
                    );
                }
            }
        }
    }

    #[test]
    fn it_is_zero_at_zero_quadratic_near_it_and_bounded_growth_for_small_alpha() {
        for alpha in [2.0, 1.0, 0.0, -2.0] {
            assert_eq!(rho(0.0, alpha, 1.0), 0.0);
            // ρ ≈ ½ (x/c)² for |x| << c whatever α.
            let x = 1e-3;
            assert!((rho(x, alpha, 1.0) - 0.5 * x * x).abs() < 1e-9);
        }
        // Cauchy grows logarithmically: an outlier 33 times farther weighs about twice as
        // much (L2: a thousand times).
        assert!(rho(1e3, 0.0, 1.0) < 2.5 * rho(30.0, 0.0, 1.0));
        assert!(rho(1e3, 2.0, 1.0) > 1000.0 * rho(30.0, 2.0, 1.0));
        assert!(rho(1e3, -2.0, 1.0) < 2.0);
    }
}
