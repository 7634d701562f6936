/// A uniformly random rotation (Shoemake's quaternion method), row-major.
pub fn random_rotation(rng: &mut impl rand::Rng) -> [f64; 9] {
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

/// How the target's rotation is drawn (paper, "Data Preparation": the training poses should
/// cover those of the application).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RotationPrior {
    /// Uniform on SO(3): every view of the object.
    Uniform,
    /// A camera on the view sphere around the model's +z axis, as for objects resting on a
    /// table seen from above: `elevation` bounds (degrees above the model's xy plane; the
    /// sphere's area is sampled uniformly between them), any azimuth, and a roll about the
    /// optical axis of at most `roll` degrees away from "model +z points up in the image".
    ViewSphere { elevation: (f64, f64), roll: f64 },
}

impl RotationPrior {
    /// Checks the bounds: `-90 <= low <= high <= 90`, `0 <= roll <= 180`.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            RotationPrior::Uniform => Ok(()),
            RotationPrior::ViewSphere {
                elevation: (lo, hi),
                roll,
            } => {
                if !(-90.0..=90.0).contains(&lo) || !(-90.0..=90.0).contains(&hi) || lo > hi {
                    return Err(format!(
                        "view-sphere elevation [{lo}, {hi}] must satisfy -90 <= low <= high <= 90"
                    ));
                }
                if !(0.0..=180.0).contains(&roll) {
                    return Err(format!(
                        "view-sphere roll {roll} must be within 0..=180 degrees"
                    ));
                }
                Ok(())
            }
        }
    }

    /// A rotation (model to camera, row-major) drawn from the prior.
    pub fn sample(&self, rng: &mut impl rand::Rng) -> [f64; 9] {
        match *self {
            RotationPrior::Uniform => random_rotation(rng),
            RotationPrior::ViewSphere { elevation, roll } => {
                let (s0, s1) = (
                    elevation.0.to_radians().sin(),
                    elevation.1.to_radians().sin(),
                );
                let sin_el = s0 + (s1 - s0) * rng.random::<f64>();
                let azimuth = std::f64::consts::TAU * rng.random::<f64>();
                let roll = roll.to_radians() * (2.0 * rng.random::<f64>() - 1.0);
                view_sphere_rotation(sin_el.clamp(-1.0, 1.0).asin(), azimuth, roll)
            }
        }
    }
}

/// The rotation (model to camera, row-major, OpenCV camera axes) of a camera at `elevation`
/// and `azimuth` (radians) on the sphere around the model's +z axis looking at the origin,
/// rolled by `roll` about its optical axis; at zero roll the model's +z points up in the image.
pub fn view_sphere_rotation(elevation: f64, azimuth: f64, roll: f64) -> [f64; 9] {
    let (se, ce) = elevation.sin_cos();
    let (sa, ca) = azimuth.sin_cos();
    // Camera axes in model coordinates: z from the camera to the origin, x horizontal.
    let z = [-ce * ca, -ce * sa, -se];
    let x = [-sa, ca, 0.0];
    let y = [
        z[1] * x[2] - z[2] * x[1],
        z[2] * x[0] - z[0] * x[2],
        z[0] * x[1] - z[1] * x[0],
    ];
    // Roll about the camera's z: x' = cos·x + sin·y, y' = −sin·x + cos·y.
    let (sr, cr) = roll.sin_cos();
    let xr: [f64; 3] = std::array::from_fn(|k| cr * x[k] + sr * y[k]);
    let yr: [f64; 3] = std::array::from_fn(|k| -sr * x[k] + cr * y[k]);
    [xr[0], xr[1], xr[2], yr[0], yr[1], yr[2], z[0], z[1], z[2]]
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::RotationPrior;
    use dpod_geometry::{DMat3, DVec3};

    fn matrix(r: &[f64; 9]) -> DMat3 {
        DMat3::from_cols_array(r).transpose()
    }

    #[test]
    fn view_sphere_rotations_respect_elevation_and_roll() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let prior = RotationPrior::ViewSphere {
            elevation: (10.0, 60.0),
            roll: 30.0,
        };
        let (mut lowest, mut highest, mut widest_roll) = (90.0f64, -90.0f64, 0.0f64);
        for _ in 0..5000 {
            let m = matrix(&prior.sample(&mut rng));
            assert!((m * m.transpose()).abs_diff_eq(DMat3::IDENTITY, 1e-12));
            assert!((m.determinant() - 1.0).abs() < 1e-12);
            // The camera looks at the origin from direction d = −(optical axis in the model).
            let d = -(m.transpose() * DVec3::Z);
            let el = d.z.asin().to_degrees();
            lowest = lowest.min(el);
            highest = highest.max(el);
            // The model's +z in the image: its angle from image up (−y).
            let up = m * DVec3::Z;
            let roll = up.x.atan2(-up.y).to_degrees();
            widest_roll = widest_roll.max(roll.abs());
        }
        assert!(
            (10.0 - 1e-9..11.0).contains(&lowest),
            "lowest elevation {lowest}"
        );
        assert!(
            highest > 59.0 && highest <= 60.0 + 1e-9,
            "highest elevation {highest}"
        );
        assert!(
            widest_roll > 29.0 && widest_roll <= 30.0 + 1e-9,
            "roll {widest_roll}"
        );
    }

    #[test]
    fn the_whole_view_sphere_with_any_roll_is_uniform_on_average() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let prior = RotationPrior::ViewSphere {
            elevation: (-90.0, 90.0),
            roll: 180.0,
        };
        let n = 20_000;
        let mut mean = [0.0f64; 9];
        // Elevations are area-uniform (sin(el) uniform in [-1, 1]): a quarter lie above 30°.
        let mut above = 0usize;
        for _ in 0..n {
            let r = prior.sample(&mut rng);
            for k in 0..9 {
                mean[k] += r[k] / n as f64;
            }
            let d = -(matrix(&r).transpose() * DVec3::Z);
            above += (d.z > 0.5) as usize;
        }
        assert!(mean.iter().all(|v| v.abs() < 0.02), "{mean:?}");
        let frac = above as f64 / n as f64;
        assert!(
            (frac - 0.25).abs() < 0.015,
            "fraction with sin(el) > 0.5: {frac}"
        );
    }

    #[test]
    fn view_sphere_bounds_are_checked() {
        let bad = |elevation, roll| RotationPrior::ViewSphere { elevation, roll }.validate();
        assert!(bad((0.0, 90.0), 90.0).is_ok());
        assert!(bad((40.0, 10.0), 0.0).is_err());
        assert!(bad((-100.0, 10.0), 0.0).is_err());
        assert!(bad((0.0, 10.0), 200.0).is_err());
        assert!(bad((0.0, f64::NAN), 0.0).is_err());
    }

    #[test]
    fn rotations_are_orthonormal_and_uniform_on_average() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut mean = [0.0f64; 9];
        let n = 20_000;
        for _ in 0..n {
            let r = super::random_rotation(&mut rng);
            let m = dpod_geometry::DMat3::from_cols_array(&r).transpose();
            assert!((m * m.transpose()).abs_diff_eq(dpod_geometry::DMat3::IDENTITY, 1e-12));
            assert!((m.determinant() - 1.0).abs() < 1e-12);
            for k in 0..9 {
                mean[k] += r[k] / n as f64;
            }
        }
        // The mean of a uniform rotation is the zero matrix.
        assert!(mean.iter().all(|v| v.abs() < 0.02), "{mean:?}");
    }
}
