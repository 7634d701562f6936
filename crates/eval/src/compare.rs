//! Paired comparison of two evaluations of the same targets: the difference of their AR
//! (MSSD + MSPD, the figure the LM-O targets are stated in) and how sure it is, by the paired
//! percentile bootstrap over images (Efron & Tibshirani 1993, ch. 13): the images are drawn
//! with replacement, both results scored on each draw, and the spread of the differences gives
//! the interval. Images, not targets, are the unit, because the estimates of one image share its
//! light, clutter and detections. On 50 LM-O images one object's AR moves by several hundredths
//! between two networks that differ by bf16 rounding only, so a candidate's gain is worth
//! shipping only where its interval stays clear of zero.
//!
//! AR over a set of images is a ratio of sums: each image contributes its targets and, per
//! object, the true positives summed over the thresholds, `(Σ_θ tp_MSSD / n_MSSD + Σ_θ tp_MSPD /
//! n_MSPD) / 2`, so AR = Σ contributions / Σ targets, over all objects or one.
use std::collections::BTreeMap;

use anyhow::{bail, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::correspondence::{median, InstanceCorrError};
use crate::scores::{count, ErrorKind};
use crate::{EvalConfig, ImageEval};

/// What one image contributes to AR (MSSD + MSPD), per object: (targets, score) with
/// AR = Σ score / Σ targets.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageScore {
    pub scene_id: u32,
    pub im_id: u32,
    pub per_object: BTreeMap<u32, (usize, f64)>,
}

/// The per-image contributions of `images` (as [`crate::compute_errors`] returns them).
pub fn image_scores(
    images: &[ImageEval],
    diameters: &BTreeMap<u32, f64>,
    cfg: &EvalConfig,
) -> Vec<ImageScore> {
    images
        .iter()
        .map(|im| {
            let mut per_object: BTreeMap<u32, (usize, f64)> = BTreeMap::new();
            for (kind, ths) in [
                (ErrorKind::Mssd, &cfg.mssd_ths),
                (ErrorKind::Mspd, &cfg.mspd_ths),
            ] {
                let w = 0.5 / ths.len().max(1) as f64;
                for &th in ths {
                    let c = count(std::slice::from_ref(im), kind, th, diameters, &|_| true);
                    for (obj, (tp, n)) in c.per_object {
                        let e = per_object.entry(obj).or_default();
                        e.0 = n;
                        e.1 += w * tp as f64;
                    }
                }
            }
            ImageScore {
                scene_id: im.scene_id,
                im_id: im.im_id,
                per_object,
            }
        })
        .collect()
}

/// One figure of the comparison: its value for the baseline and the candidate (over `count`
/// targets or instances), the difference candidate − baseline, its 95 % percentile interval
/// over the resamples, and the share of the resamples in which the difference is above zero.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Delta {
    pub count: usize,
    pub baseline: f64,
    pub candidate: f64,
    pub delta: f64,
    pub low: f64,
    pub high: f64,
    pub share_above: f64,
}

impl Delta {
    /// The figure from the full sample's values and the resamples' differences.
    fn new(count: usize, baseline: f64, candidate: f64, mut draws: Vec<f64>) -> Self {
        draws.sort_by(f64::total_cmp);
        let q = |p: f64| -> f64 {
            if draws.is_empty() {
                return f64::NAN;
            }
            let k = ((p * draws.len() as f64).ceil() as usize).clamp(1, draws.len());
            draws[k - 1]
        };
        Delta {
            count,
            baseline,
            candidate,
            delta: candidate - baseline,
            low: q(0.025),
            high: q(0.975),
            share_above: draws.iter().filter(|&&x| x > 0.0).count() as f64
                / draws.len().max(1) as f64,
        }
    }
}

/// The candidate against the baseline, overall and per object.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Comparison {
    /// What is compared (e.g. `AR (MSSD + MSPD)`, `recall@0.5`).
    pub figure: String,
    pub images: usize,
    pub resamples: usize,
    pub seed: u64,
    pub overall: Delta,
    pub per_object: BTreeMap<u32, Delta>,
    /// The median correspondence errors, where both evaluations have them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub correspondence: Option<MedianComparison>,
}

/// The median of the per-instance correspondence errors (mm; lower is better), overall and per
/// object, compared as AR is: the same draws of images, each image bringing its instances.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MedianComparison {
    pub overall: Delta,
    pub per_object: BTreeMap<u32, Delta>,
}

/// Resamples [`compare`] draws unless told otherwise.
pub const DEFAULT_RESAMPLES: usize = 10_000;

/// The figure [`image_scores`] splits by image.
pub const AR_FIGURE: &str = "AR (MSSD + MSPD)";

/// Compares candidate `b` with baseline `a`, both scored on the same images and targets, with
/// `resamples` bootstrap draws of the images from `seed` (deterministic). `figure` names what
/// the images' (count, score) pairs add up to: [`AR_FIGURE`] for [`image_scores`], or any
/// other ratio of sums over images, such as a detector's recall (objects, objects found).
pub fn compare(
    figure: &str,
    a: &[ImageScore],
    b: &[ImageScore],
    resamples: usize,
    seed: u64,
) -> Result<Comparison> {
    if a.len() != b.len() {
        bail!(
            "the two evaluations cover {} and {} images: compare results of the same targets",
            a.len(),
            b.len()
        );
    }
    if a.is_empty() || resamples == 0 {
        bail!("nothing to compare: no image or no resample");
    }
    let mut objects: Vec<u32> = Vec::new();
    for (x, y) in a.iter().zip(b) {
        let targets = |s: &ImageScore| -> Vec<(u32, usize)> {
            s.per_object.iter().map(|(o, (n, _))| (*o, *n)).collect()
        };
        if (x.scene_id, x.im_id) != (y.scene_id, y.im_id) || targets(x) != targets(y) {
            bail!(
                "image {}/{} has other targets in the two evaluations: compare results of the \
                 same targets",
                x.scene_id,
                x.im_id
            );
        }
        objects.extend(x.per_object.keys());
    }
    objects.sort_unstable();
    objects.dedup();
    // Sums over a multiset of images, for one object or (None) all.
    let sums = |idx: &mut dyn Iterator<Item = usize>, obj: Option<u32>| -> (usize, f64, f64) {
        let mut s = (0usize, 0.0, 0.0);
        for i in idx {
            for (o, &(n, sa)) in &a[i].per_object {
                if obj.is_none_or(|want| want == *o) {
                    s.0 += n;
                    s.1 += sa;
                    s.2 += b[i].per_object[o].1;
                }
            }
        }
        s
    };
    let figures: Vec<Option<u32>> = std::iter::once(None)
        .chain(objects.iter().map(|&o| Some(o)))
        .collect();
    let draws = bootstrap(a.len(), figures.len(), resamples, seed, |pick, f| {
        let (n, sa, sb) = sums(&mut pick.iter().copied(), figures[f]);
        // A draw without a target of the object says nothing about it.
        (n > 0).then(|| (sb - sa) / n as f64)
    });
    let mut deltas = figures.iter().zip(draws).map(|(&obj, d)| {
        let (n, sa, sb) = sums(&mut (0..a.len()), obj);
        Delta::new(n, sa / n.max(1) as f64, sb / n.max(1) as f64, d)
    });
    let overall = deltas.next().expect("the overall figure");
    let per_object = objects.iter().copied().zip(deltas).collect();
    Ok(Comparison {
        figure: figure.to_string(),
        images: a.len(),
        resamples,
        seed,
        overall,
        per_object,
        correspondence: None,
    })
}

/// The medians of two runs' per-instance correspondence errors ([`crate::correspondence`]),
/// by the paired bootstrap over the images that hold an instance in either, `resamples` draws
/// from `seed`. The two may hold different instances (the detector's boxes find different
/// objects); a draw without an instance of an object in both says nothing about it.
pub fn compare_medians(
    a: &[InstanceCorrError],
    b: &[InstanceCorrError],
    resamples: usize,
    seed: u64,
) -> Result<MedianComparison> {
    type Key = (u32, u32);
    let group = |v: &[InstanceCorrError]| {
        let mut m: BTreeMap<Key, Vec<(u32, f64)>> = BTreeMap::new();
        for e in v {
            m.entry((e.scene_id, e.im_id))
                .or_default()
                .push((e.obj_id, e.error));
        }
        m
    };
    let (ga, gb) = (group(a), group(b));
    let keys: Vec<Key> = {
        let mut k: Vec<Key> = ga.keys().chain(gb.keys()).copied().collect();
        k.sort_unstable();
        k.dedup();
        k
    };
    if keys.is_empty() || resamples == 0 {
        bail!("nothing to compare: no correspondence error or no resample");
    }
    let mut objects: Vec<u32> = a.iter().chain(b).map(|e| e.obj_id).collect();
    objects.sort_unstable();
    objects.dedup();
    let figures: Vec<Option<u32>> = std::iter::once(None)
        .chain(objects.iter().map(|&o| Some(o)))
        .collect();
    let empty = Vec::new();
    // The medians of a and b over a multiset of images, for one object or (None) all.
    let medians = |idx: &mut dyn Iterator<Item = usize>, obj: Option<u32>| {
        let (mut va, mut vb) = (Vec::new(), Vec::new());
        for i in idx {
            for (g, v) in [(&ga, &mut va), (&gb, &mut vb)] {
                let inst = g.get(&keys[i]).unwrap_or(&empty);
                v.extend(
                    inst.iter()
                        .filter(|(o, _)| obj.is_none_or(|want| want == *o))
                        .map(|(_, e)| *e),
                );
            }
        }
        let n = va.len().min(vb.len());
        (n, median(&mut va), median(&mut vb))
    };
    let draws = bootstrap(keys.len(), figures.len(), resamples, seed, |pick, f| {
        let (n, ma, mb) = medians(&mut pick.iter().copied(), figures[f]);
        (n > 0).then_some(mb - ma)
    });
    let mut deltas = figures.iter().zip(draws).map(|(&obj, d)| {
        let (_, ma, mb) = medians(&mut (0..keys.len()), obj);
        let count = b
            .iter()
            .filter(|e| obj.is_none_or(|o| o == e.obj_id))
            .count();
        Delta::new(count, ma, mb, d)
    });
    let overall = deltas.next().expect("the overall figure");
    Ok(MedianComparison {
        overall,
        per_object: objects.iter().copied().zip(deltas).collect(),
    })
}

/// `resamples` draws of `units` indices with replacement from `seed`; for each draw and each of
/// the `figures`, the difference `diff(draw, figure)` gives, where it says anything.
fn bootstrap(
    units: usize,
    figures: usize,
    resamples: usize,
    seed: u64,
    diff: impl Fn(&[usize], usize) -> Option<f64>,
) -> Vec<Vec<f64>> {
    let mut draws: Vec<Vec<f64>> = vec![Vec::with_capacity(resamples); figures];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pick = vec![0usize; units];
    for _ in 0..resamples {
        for p in pick.iter_mut() {
            *p = rng.random_range(0..units);
        }
        for (f, d) in draws.iter_mut().enumerate() {
            d.extend(diff(&pick, f));
        }
    }
    draws
}

impl Comparison {
    /// The human-readable lines: one per object and one for all.
    pub fn table(&self, baseline: &str) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "against {baseline} ({}; paired bootstrap over the {} images, {} resamples, seed \
             {}):",
            self.figure, self.images, self.resamples, self.seed
        );
        let _ = writeln!(
            s,
            "{:>6} {:>7} {:>8} {:>8} {:>8} {:>19} {:>11}",
            "obj", "count", "baseline", "this", "delta", "95 % interval", "share > 0"
        );
        let row = |s: &mut String, name: &str, d: &Delta| {
            let _ = writeln!(
                s,
                "{:>6} {:>7} {:>8.3} {:>8.3} {:>+8.3} {:>+9.3} .. {:>+6.3} {:>10.1}%",
                name,
                d.count,
                d.baseline,
                d.candidate,
                d.delta,
                d.low,
                d.high,
                100.0 * d.share_above
            );
        };
        for (o, d) in &self.per_object {
            row(&mut s, &o.to_string(), d);
        }
        row(&mut s, "all", &self.overall);
        if let Some(c) = &self.correspondence {
            let _ = writeln!(
                s,
                "median correspondence error (mm, lower is better; the same draws of images; \
                 count: the candidate's instances; share > 0: the candidate's median above):"
            );
            for (o, d) in &c.per_object {
                row(&mut s, &o.to_string(), d);
            }
            row(&mut s, "all", &c.overall);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(im_id: u32, objs: &[(u32, usize, f64)]) -> ImageScore {
        ImageScore {
            scene_id: 2,
            im_id,
            per_object: objs.iter().map(|&(o, n, s)| (o, (n, s))).collect(),
        }
    }

    /// The same results: every difference is zero, interval and all.
    #[test]
    fn identical_results_differ_by_nothing() {
        let a: Vec<ImageScore> = (0..7)
            .map(|i| image(i, &[(1, 1, 0.1 * i as f64), (5, 2, 0.3)]))
            .collect();
        let c = compare(AR_FIGURE, &a, &a, 500, 3).unwrap();
        for d in std::iter::once(&c.overall).chain(c.per_object.values()) {
            assert_eq!(
                (d.delta, d.low, d.high, d.share_above),
                (0.0, 0.0, 0.0, 0.0)
            );
        }
        assert_eq!(c.overall.count, 21);
    }

    /// The point figures are the ratios of sums, computed here by hand; a candidate better on
    /// every image has an interval above zero, one better on one image of many an interval
    /// that straddles it; the draws repeat for a seed.
    #[test]
    fn the_interval_separates_a_consistent_gain_from_a_lucky_image() {
        let n = 40u32;
        let a: Vec<ImageScore> = (0..n)
            .map(|i| image(i, &[(1, 1, 0.2 + 0.01 * (i % 5) as f64), (8, 1, 0.1)]))
            .collect();
        // Consistent: +0.05 on object 1 in every image.
        let b: Vec<ImageScore> = a
            .iter()
            .map(|x| {
                let s1 = x.per_object[&1].1 + 0.05;
                image(x.im_id, &[(1, 1, s1), (8, 1, 0.1)])
            })
            .collect();
        let c = compare(AR_FIGURE, &a, &b, 2000, 11).unwrap();
        let (sa, sb): (f64, f64) = (
            a.iter()
                .map(|x| x.per_object.values().map(|v| v.1).sum::<f64>())
                .sum(),
            b.iter()
                .map(|x| x.per_object.values().map(|v| v.1).sum::<f64>())
                .sum(),
        );
        assert!((c.overall.baseline - sa / 80.0).abs() < 1e-12);
        assert!((c.overall.candidate - sb / 80.0).abs() < 1e-12);
        assert!((c.per_object[&1].delta - 0.05).abs() < 1e-12);
        assert!((c.overall.delta - 0.025).abs() < 1e-12);
        assert!(c.per_object[&1].low > 0.0, "{:?}", c.per_object[&1]);
        assert_eq!(c.per_object[&1].share_above, 1.0);
        assert_eq!(c.per_object[&8].delta, 0.0);
        // Lucky: the same total gain (2.0 of score) on one image only.
        let mut lucky = a.clone();
        lucky[7].per_object.get_mut(&1).unwrap().1 += 0.05 * n as f64;
        let l = compare(AR_FIGURE, &a, &lucky, 2000, 11).unwrap();
        assert!((l.overall.delta - c.overall.delta).abs() < 1e-12);
        assert!(
            l.overall.low <= 0.0 && l.overall.high > 0.0,
            "one image's gain must not look sure: {:?}",
            l.overall
        );
        assert!(l.overall.share_above < 0.9, "{:?}", l.overall);
        assert_eq!(
            compare(AR_FIGURE, &a, &lucky, 2000, 11).unwrap(),
            l,
            "deterministic for a seed"
        );
        assert_ne!(
            compare(AR_FIGURE, &a, &lucky, 2000, 12).unwrap(),
            l,
            "the seed matters"
        );
    }

    /// Σ contributions / Σ targets over the images is the AR that the recall curves give
    /// (`(AR_MSSD + AR_MSPD) / 2`), overall and per object, on images with misses, a wrong
    /// object's estimate and an instance matched at some thresholds only.
    #[test]
    fn image_contributions_add_up_to_the_curves_ar() {
        use crate::scores::curve;
        use crate::{EstRecord, GtRecord, PairErrors};
        let gt = |obj_id| GtRecord {
            obj_id,
            valid: true,
            visib_fract: None,
        };
        let est = |obj_id, score, pairs: Vec<(usize, f64, f64)>| EstRecord {
            est_index: 0,
            obj_id,
            score,
            pairs: pairs
                .into_iter()
                .map(|(gt_id, mssd, mspd)| PairErrors {
                    gt_id,
                    vsd: None,
                    mssd,
                    mspd,
                    ad: 0.0,
                })
                .collect(),
        };
        let im = |im_id, gts, ests| ImageEval {
            scene_id: 2,
            im_id,
            width: 640,
            height: 480,
            gts,
            ests,
            vsd: false,
            vsd_skipped: None,
        };
        let images = vec![
            im(
                1,
                vec![gt(1), gt(5)],
                vec![est(1, 0.9, vec![(0, 12.0, 9.0)])],
            ),
            im(
                2,
                vec![gt(1), gt(1), gt(8)],
                vec![
                    est(1, 0.8, vec![(0, 3.0, 2.0), (1, 40.0, 60.0)]),
                    est(1, 0.7, vec![(0, 1.0, 1.0), (1, 25.0, 31.0)]),
                    est(8, 0.5, vec![(2, 80.0, 90.0)]),
                ],
            ),
            im(3, vec![gt(5)], vec![est(5, 0.4, vec![(0, 30.0, 14.0)])]),
        ];
        let diameters: BTreeMap<u32, f64> = [(1, 100.0), (5, 200.0), (8, 250.0)].into();
        let cfg = EvalConfig::default();
        let all = |_: &ImageEval| true;
        let mssd = curve(&images, &[ErrorKind::Mssd], &cfg.mssd_ths, &diameters, &all);
        let mspd = curve(&images, &[ErrorKind::Mspd], &cfg.mspd_ths, &diameters, &all);
        let scores = image_scores(&images, &diameters, &cfg);
        let c = compare(AR_FIGURE, &scores, &scores, 10, 0).unwrap();
        let want = (mssd.average + mspd.average) / 2.0;
        assert!(
            want > 0.0 && want < 1.0,
            "a test that could not tell: {want}"
        );
        assert!(
            (c.overall.baseline - want).abs() < 1e-12,
            "{} vs {want}",
            c.overall.baseline
        );
        assert_eq!(c.overall.count, 6);
        for (o, d) in &c.per_object {
            let want = (mssd.per_object[o] + mspd.per_object[o]) / 2.0;
            assert!(
                (d.baseline - want).abs() < 1e-12,
                "object {o}: {} vs {want}",
                d.baseline
            );
        }
    }

    fn errs(v: &[(u32, u32, f64)]) -> Vec<InstanceCorrError> {
        v.iter()
            .map(|&(im_id, obj_id, error)| InstanceCorrError {
                scene_id: 2,
                im_id,
                obj_id,
                error,
            })
            .collect()
    }

    /// The medians are `summarize`'s; errors 5 mm lower on every instance are 5 mm lower in
    /// every draw; the two runs may hold different instances.
    #[test]
    fn median_errors_compare_as_summarize_takes_them() {
        let a: Vec<(u32, u32, f64)> = (0..30)
            .flat_map(|i| [(i, 1, 10.0 + (i * 7 % 13) as f64), (i, 5, 40.0 + i as f64)])
            .collect();
        let b: Vec<(u32, u32, f64)> = a.iter().map(|&(i, o, e)| (i, o, e - 5.0)).collect();
        let (ea, eb) = (errs(&a), errs(&b));
        let c = compare_medians(&ea, &eb, 1000, 5).unwrap();
        let (sa, sb) = (
            crate::correspondence::summarize(&ea),
            crate::correspondence::summarize(&eb),
        );
        assert_eq!(c.overall.baseline, sa.overall.median);
        assert_eq!(c.overall.candidate, sb.overall.median);
        assert_eq!(c.per_object[&5].baseline, sa.per_object[&5].median);
        for d in std::iter::once(&c.overall).chain(c.per_object.values()) {
            assert!((d.delta + 5.0).abs() < 1e-12, "{d:?}");
            assert!(
                (d.low + 5.0).abs() < 1e-12 && (d.high + 5.0).abs() < 1e-12,
                "{d:?}"
            );
            assert_eq!(d.share_above, 0.0);
        }
        // The candidate finds object 5 on half the images only: still compared, over fewer.
        let fewer: Vec<InstanceCorrError> = eb
            .iter()
            .filter(|e| e.obj_id == 1 || e.im_id % 2 == 0)
            .cloned()
            .collect();
        let f = compare_medians(&ea, &fewer, 1000, 5).unwrap();
        assert_eq!(f.per_object[&5].count, 15);
        assert_eq!(f.overall.count, 45);
        assert!(f.per_object[&5].delta < 0.0, "{:?}", f.per_object[&5]);
        assert!(compare_medians(&[], &[], 10, 0).is_err());
    }

    #[test]
    fn evaluations_of_other_targets_are_refused() {
        let a = vec![image(1, &[(1, 1, 0.5)]), image(2, &[(1, 1, 0.5)])];
        let short = vec![image(1, &[(1, 1, 0.5)])];
        assert!(compare(AR_FIGURE, &a, &short, 10, 0)
            .unwrap_err()
            .to_string()
            .contains("images"));
        let other = vec![image(1, &[(1, 1, 0.5)]), image(3, &[(1, 1, 0.5)])];
        assert!(compare(AR_FIGURE, &a, &other, 10, 0)
            .unwrap_err()
            .to_string()
            .contains("2/2"));
        let more = vec![image(1, &[(1, 2, 0.5)]), image(2, &[(1, 1, 0.5)])];
        assert!(compare(AR_FIGURE, &a, &more, 10, 0)
            .unwrap_err()
            .to_string()
            .contains("targets"));
        assert!(compare(AR_FIGURE, &a, &a, 0, 0).is_err());
    }
}
