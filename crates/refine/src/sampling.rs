//! Choosing the views of a refinement set from a sequence (the supplementary's study): the
//! closest cameras to a query view, random ones, or the furthest (widest baseline).
use dpod_geometry::Pose;
use rand::seq::SliceRandom;
use rand::SeedableRng;

/// How to pick the other views of a set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewSampling {
    /// Smallest camera-centre distance to the query view.
    Closest,
    /// Uniformly at random (seeded).
    Random(u64),
    /// Largest camera-centre distances (greedy farthest-point from the query).
    Furthest,
}

/// `count` view indices (the query first) out of `cameras` (world → camera poses).
pub fn sample_views(cameras: &[Pose], query: usize, count: usize, how: ViewSampling) -> Vec<usize> {
    let centre = |p: &Pose| p.inverse().t;
    let q = centre(&cameras[query]);
    let mut others: Vec<usize> = (0..cameras.len()).filter(|&i| i != query).collect();
    let want = count.saturating_sub(1).min(others.len());
    let mut out = vec![query];
    match how {
        ViewSampling::Closest => {
            others.sort_by(|&a, &b| {
                (centre(&cameras[a]) - q)
                    .length()
                    .total_cmp(&(centre(&cameras[b]) - q).length())
                    .then(a.cmp(&b))
            });
            out.extend(&others[..want]);
        }
        ViewSampling::Random(seed) => {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            others.shuffle(&mut rng);
            out.extend(&others[..want]);
        }
        ViewSampling::Furthest => {
            // Greedy: each next view maximises its distance to the views already chosen.
            for _ in 0..want {
                let (k, _) = others
                    .iter()
                    .enumerate()
                    .map(|(k, &i)| {
                        let c = centre(&cameras[i]);
                        let d = out
                            .iter()
                            .map(|&j| (centre(&cameras[j]) - c).length())
                            .fold(f64::INFINITY, f64::min);
                        (k, d)
                    })
                    .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
                    .expect("views left");
                out.push(others.remove(k));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    fn cams() -> Vec<Pose> {
        // Camera centres on a line at x = 0, 1, 2, 5, 9 (identity rotations).
        [0.0, 1.0, 2.0, 5.0, 9.0]
            .iter()
            .map(|&x| Pose::new(DMat3::IDENTITY, DVec3::new(-x, 0.0, 0.0)))
            .collect()
    }

    #[test]
    fn closest_furthest_and_random_pick_as_named() {
        let c = cams();
        assert_eq!(sample_views(&c, 0, 3, ViewSampling::Closest), vec![0, 1, 2]);
        assert_eq!(
            sample_views(&c, 0, 3, ViewSampling::Furthest),
            vec![0, 4, 3]
        );
        let r = sample_views(&c, 2, 4, ViewSampling::Random(5));
        assert_eq!(r[0], 2);
        assert_eq!(r.len(), 4);
        let mut u = r.clone();
        u.sort();
        u.dedup();
        assert_eq!(u.len(), 4, "distinct views");
        assert_eq!(r, sample_views(&c, 2, 4, ViewSampling::Random(5)), "seeded");
        assert_eq!(sample_views(&c, 1, 10, ViewSampling::Closest).len(), 5);
    }
}
