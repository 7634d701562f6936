//! A small sample-consensus framework in the spirit of rust-cv's `sample-consensus`:
//! an [`Estimator`] (minimal solver, scoring, refit) and a seeded, deterministic
//! LO-RANSAC loop ([`consensus`]) with MSAC scoring, adaptive iteration count and
//! hypotheses scored in parallel (rayon) in fixed-size batches.
use crate::error::{GeomError, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Score of a hypothesis: MSAC cost `Σ min(r², τ²)` (lower is better) and inlier count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Score {
    /// Truncated quadratic cost.
    pub cost: f64,
    /// Number of residuals below the threshold.
    pub inliers: usize,
}

/// A model-fitting problem for [`consensus`].
pub trait Estimator: Sync {
    /// The fitted model.
    type Model: Clone + Send + Sync;
    /// Points in a minimal sample.
    fn sample_size(&self) -> usize;
    /// Number of data points.
    fn num_points(&self) -> usize;
    /// Minimal solver on the given sample (indices); may return several models or none.
    fn estimate(&self, sample: &[usize]) -> Vec<Self::Model>;
    /// MSAC score against the squared threshold `th2`.
    fn score(&self, model: &Self::Model, th2: f64) -> Score;
    /// The score, or `None` when the cost exceeds `bound` (then the hypothesis cannot beat a
    /// model of cost `bound`, and an implementation may stop summing as soon as its partial
    /// cost does). A returned score equals [`Estimator::score`]'s.
    fn score_bounded(&self, model: &Self::Model, th2: f64, bound: f64) -> Option<Score> {
        let s = self.score(model, th2);
        (s.cost <= bound).then_some(s)
    }
    /// Inlier mask (`r² < th2`).
    fn inliers(&self, model: &Self::Model, th2: f64) -> Vec<bool>;
    /// Non-minimal refit on the given inliers, for local optimisation (`is_final = false`,
    /// may use a subset) and the final refit on all inliers (`is_final = true`).
    fn refit(&self, model: &Self::Model, inliers: &[usize], is_final: bool) -> Option<Self::Model>;
}

/// Options of the consensus loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacOptions {
    /// Inlier threshold on the residual (same unit as the estimator's residual).
    pub threshold: f64,
    /// Probability of having drawn at least one all-inlier sample when stopping.
    pub confidence: f64,
    /// Hard cap on the number of hypotheses (samples); at most [`MAX_ITERATIONS`] are drawn.
    pub max_iterations: usize,
    /// Minimum number of hypotheses.
    pub min_iterations: usize,
    /// Fewer inliers than this is an error.
    pub min_inliers: usize,
    /// Seed of the sampler (ChaCha8).
    pub seed: u64,
    /// Re-solve on the inliers whenever a new best model is found (LO-RANSAC).
    pub local_optimization: bool,
    /// Hypotheses scored in parallel per batch (results do not depend on the thread count).
    pub batch: usize,
}

impl Default for RansacOptions {
    fn default() -> Self {
        Self {
            threshold: 1.0,
            confidence: 0.999,
            max_iterations: 10_000,
            min_iterations: 1,
            min_inliers: 0,
            seed: 0,
            local_optimization: true,
            batch: 16,
        }
    }
}

/// Result of [`consensus`].
#[derive(Debug, Clone)]
pub struct RansacResult<M> {
    /// Best model after local optimisation and the final refit.
    pub model: M,
    /// Inlier mask of `model`.
    pub inlier_mask: Vec<bool>,
    /// Number of inliers of `model`.
    pub num_inliers: usize,
    /// Hypotheses (minimal samples) evaluated.
    pub iterations: usize,
}

/// Number of samples needed so that with probability `confidence` one was all-inlier.
pub fn adaptive_iterations(inlier_ratio: f64, sample_size: usize, confidence: f64) -> usize {
    let p = inlier_ratio.clamp(0.0, 1.0).powi(sample_size as i32);
    if p >= 1.0 - 1e-15 {
        return 1;
    }
    if p <= 0.0 {
        return usize::MAX;
    }
    let k = (1.0 - confidence).ln() / (1.0 - p).ln();
    if !k.is_finite() || k > 1e12 {
        usize::MAX
    } else {
        k.ceil().max(1.0) as usize
    }
}

/// Hard cap on the hypotheses of one [`consensus`] run, whatever `max_iterations` asks for
/// (a hostile `--max-iterations 1e18` on pure noise would otherwise run for ever).
pub const MAX_ITERATIONS: usize = 1_000_000;

/// `m` distinct indices below `n` (`m <= n`). Small samples by rejection (the stream the
/// solvers were tuned with); large ones by Floyd's algorithm, so that a sample of nearly all
/// points costs O(m) draws instead of a coupon collector's O(n log n) × O(m).
fn draw_sample(rng: &mut ChaCha8Rng, n: usize, m: usize, out: &mut Vec<usize>) {
    out.clear();
    if m > 16 {
        let mut seen = std::collections::HashSet::with_capacity(m);
        for j in n - m..n {
            let t = rng.random_range(0..=j);
            let pick = if seen.contains(&t) { j } else { t };
            seen.insert(pick);
            out.push(pick);
        }
        return;
    }
    while out.len() < m {
        let i = rng.random_range(0..n);
        if !out.contains(&i) {
            out.push(i);
        }
    }
}

fn better(a: &Score, b: &Score) -> bool {
    a.cost < b.cost || (a.cost == b.cost && a.inliers > b.inliers)
}

fn mask_to_indices(mask: &[bool]) -> Vec<usize> {
    mask.iter()
        .enumerate()
        .filter(|(_, &b)| b)
        .map(|(i, _)| i)
        .collect()
}

/// Iterated refit on the inliers; returns the improved model and score.
fn local_opt<E: Estimator>(
    est: &E,
    model: &E::Model,
    score: Score,
    th2: f64,
    rounds: usize,
    is_final: bool,
) -> (E::Model, Score) {
    let mut best = (model.clone(), score);
    for _ in 0..rounds {
        let idx = mask_to_indices(&est.inliers(&best.0, th2));
        if idx.len() < est.sample_size() {
            break;
        }
        let Some(m) = est.refit(&best.0, &idx, is_final) else {
            break;
        };
        let s = est.score(&m, th2);
        // Require a real improvement so that converged rounds stop early.
        let improved = s.cost < best.1.cost * (1.0 - 1e-9) || s.inliers > best.1.inliers;
        if improved && better(&s, &best.1) {
            best = (m, s);
        } else {
            break;
        }
    }
    best
}

/// Seeded LO-RANSAC with MSAC scoring. Hypotheses are drawn sequentially from one
/// ChaCha8 stream, scored in parallel in batches of `opts.batch` and merged in order,
/// so the result is deterministic for a given seed; at least one whole batch is scored. After each new best model the
/// estimator's refit runs on its inliers (local optimisation, up to 4 rounds); the
/// iteration budget adapts to the best inlier ratio. A final refit on all inliers follows.
pub fn consensus<E: Estimator>(est: &E, opts: &RansacOptions) -> Result<RansacResult<E::Model>> {
    let n = est.num_points();
    let m = est.sample_size();
    if n < m {
        return Err(GeomError::NotEnoughPoints { needed: m, got: n });
    }
    if !(opts.threshold.is_finite() && opts.threshold > 0.0) {
        return Err(GeomError::InvalidOption(
            "threshold must be positive and finite",
        ));
    }
    if !(opts.confidence > 0.0 && opts.confidence < 1.0) {
        return Err(GeomError::InvalidOption("confidence must be in (0, 1)"));
    }
    if opts.max_iterations == 0 {
        return Err(GeomError::InvalidOption(
            "max_iterations must be at least 1",
        ));
    }
    let th2 = opts.threshold * opts.threshold;
    let batch = opts.batch.max(1);
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut best: Option<(E::Model, Score)> = None;
    let mut k = 0usize;
    let cap = opts.max_iterations.min(MAX_ITERATIONS);
    let mut max_k = cap;
    let mut samples: Vec<Vec<usize>> = Vec::with_capacity(batch);
    while k < max_k {
        let len = batch.min(max_k - k);
        samples.resize_with(len, Vec::new);
        for s in samples.iter_mut() {
            draw_sample(&mut rng, n, m, s);
        }
        // A hypothesis costlier than the best so far cannot win (`better` needs a lower or
        // equal cost), so its scoring may stop early: the same model wins.
        let bound = best.as_ref().map_or(f64::INFINITY, |b| b.1.cost);
        let results: Vec<Vec<(E::Model, Score)>> = samples
            .par_iter()
            .map(|s| {
                est.estimate(s)
                    .into_iter()
                    .filter_map(|mdl| {
                        let sc = est.score_bounded(&mdl, th2, bound)?;
                        Some((mdl, sc))
                    })
                    .collect()
            })
            .collect();
        for res in results {
            k += 1;
            for (mdl, sc) in res {
                if sc.inliers < m {
                    continue;
                }
                if best.as_ref().is_none_or(|b| better(&sc, &b.1)) {
                    let cand = if opts.local_optimization {
                        local_opt(est, &mdl, sc, th2, 4, false)
                    } else {
                        (mdl, sc)
                    };
                    let w = cand.1.inliers as f64 / n as f64;
                    max_k = adaptive_iterations(w, m, opts.confidence)
                        .max(opts.min_iterations)
                        .min(cap);
                    best = Some(cand);
                }
            }
        }
        // Every hypothesis of a batch is already paid for, so all of them compete even when
        // the budget shrank mid-batch: with near-perfect data the first sample alone would
        // otherwise decide, e.g. the mirror pose of a small planar target that reprojects
        // within the threshold but with a higher MSAC cost.
    }
    let Some((model, score)) = best else {
        return Err(GeomError::NotEnoughInliers {
            needed: opts.min_inliers.max(m),
            best: 0,
        });
    };
    // Final refit on all inliers (iterated while it improves).
    let (model, _score) = local_opt(est, &model, score, th2, 4, true);
    let inlier_mask = est.inliers(&model, th2);
    let num_inliers = inlier_mask.iter().filter(|b| **b).count();
    if num_inliers < opts.min_inliers.max(m) {
        return Err(GeomError::NotEnoughInliers {
            needed: opts.min_inliers.max(m),
            best: num_inliers,
        });
    }
    Ok(RansacResult {
        model,
        inlier_mask,
        num_inliers,
        iterations: k,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1D line fit y = a x + b as a toy estimator.
    struct Line(Vec<(f64, f64)>);
    impl Estimator for Line {
        type Model = (f64, f64);
        fn sample_size(&self) -> usize {
            2
        }
        fn num_points(&self) -> usize {
            self.0.len()
        }
        fn estimate(&self, s: &[usize]) -> Vec<(f64, f64)> {
            let (p, q) = (self.0[s[0]], self.0[s[1]]);
            if (q.0 - p.0).abs() < 1e-12 {
                return vec![];
            }
            let a = (q.1 - p.1) / (q.0 - p.0);
            vec![(a, p.1 - a * p.0)]
        }
        fn score(&self, m: &(f64, f64), th2: f64) -> Score {
            let mut s = Score {
                cost: 0.0,
                inliers: 0,
            };
            for (x, y) in &self.0 {
                let r2 = (m.0 * x + m.1 - y).powi(2);
                s.cost += r2.min(th2);
                s.inliers += (r2 < th2) as usize;
            }
            s
        }
        fn inliers(&self, m: &(f64, f64), th2: f64) -> Vec<bool> {
            self.0
                .iter()
                .map(|(x, y)| (m.0 * x + m.1 - y).powi(2) < th2)
                .collect()
        }
        fn refit(&self, _m: &(f64, f64), idx: &[usize], _f: bool) -> Option<(f64, f64)> {
            let n = idx.len() as f64;
            let (sx, sy) = idx
                .iter()
                .fold((0.0, 0.0), |a, &i| (a.0 + self.0[i].0, a.1 + self.0[i].1));
            let (mx, my) = (sx / n, sy / n);
            let (mut sxy, mut sxx) = (0.0, 0.0);
            for &i in idx {
                sxy += (self.0[i].0 - mx) * (self.0[i].1 - my);
                sxx += (self.0[i].0 - mx).powi(2);
            }
            let a = sxy / sxx;
            Some((a, my - a * mx))
        }
    }

    #[test]
    fn line_with_outliers_is_found_deterministically() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut pts = Vec::new();
        for i in 0..300 {
            let x = i as f64 * 0.1;
            if i % 3 == 0 {
                pts.push((x, 2.0 * x + 1.0 + rng.random_range(-0.01..0.01)));
            } else {
                pts.push((x, rng.random_range(-50.0..50.0)));
            }
        }
        let est = Line(pts);
        let opts = RansacOptions {
            threshold: 0.05,
            seed: 3,
            ..Default::default()
        };
        let a = consensus(&est, &opts).unwrap();
        let b = consensus(&est, &opts).unwrap();
        assert!((a.model.0 - 2.0).abs() < 1e-3 && (a.model.1 - 1.0).abs() < 1e-2);
        assert_eq!(a.model, b.model);
        assert_eq!(a.iterations, b.iterations);
        assert!(a.num_inliers >= 100);
        assert!(a.iterations < opts.max_iterations);
    }

    #[test]
    fn bad_options_and_too_few_points() {
        let est = Line(vec![(0.0, 0.0)]);
        assert!(matches!(
            consensus(&est, &RansacOptions::default()),
            Err(GeomError::NotEnoughPoints { .. })
        ));
        let est = Line(vec![(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)]);
        let o = RansacOptions {
            threshold: f64::NAN,
            ..Default::default()
        };
        assert!(consensus(&est, &o).is_err());
        let o = RansacOptions {
            confidence: 1.0,
            ..Default::default()
        };
        assert!(consensus(&est, &o).is_err());
        // All x equal: every sample is degenerate, terminates with an error.
        let est = Line(vec![(1.0, 0.0), (1.0, 1.0), (1.0, 2.0)]);
        let o = RansacOptions {
            max_iterations: 50,
            ..Default::default()
        };
        assert!(matches!(
            consensus(&est, &o),
            Err(GeomError::NotEnoughInliers { .. })
        ));
    }

    #[test]
    fn adaptive_count() {
        assert_eq!(adaptive_iterations(1.0, 4, 0.99), 1);
        let k = adaptive_iterations(0.4, 4, 0.99);
        // (1 - 0.4^4)^k <= 0.01 and k minimal
        assert!((1.0 - 0.4f64.powi(4)).powi(k as i32) <= 0.01);
        assert!((1.0 - 0.4f64.powi(4)).powi(k as i32 - 1) > 0.01);
        assert_eq!(adaptive_iterations(0.0, 4, 0.99), usize::MAX);
    }
}
