//! Anchor sizes fitted to a data set's box sizes, as YOLOv2/v3 do: k-means with the distance
//! `1 - IoU` between boxes aligned at a common centre.
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::DetectError;

const MAX_ITERATIONS: usize = 100;

/// IoU of two sizes `[w, h]` centred on the same point.
fn size_iou(a: [f64; 2], b: [f64; 2]) -> f64 {
    let inter = a[0].min(b[0]) * a[1].min(b[1]);
    inter / (a[0] * a[1] + b[0] * b[1] - inter)
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    1.0 - size_iou(a, b)
}

/// The nearest centre of `p` (ties: the lower index) and its distance.
fn nearest(p: [f64; 2], centres: &[[f64; 2]]) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (c, &q) in centres.iter().enumerate() {
        let d = distance(p, q);
        if d < best.1 {
            best = (c, d);
        }
    }
    best
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// Greedy k-means++ seeding (as scikit-learn's): the first centre a box drawn uniformly, each
/// next one the best, by the summed squared distance of all boxes to their nearest centre, of
/// `2 + ln k` candidates drawn with probability proportional to that squared distance.
fn seed_centres(pts: &[[f64; 2]], k: usize, rng: &mut ChaCha8Rng) -> Vec<[f64; 2]> {
    let trials = 2 + (k as f64).ln() as usize;
    let mut centres = vec![pts[rng.random_range(0..pts.len())]];
    let mut d2: Vec<f64> = pts
        .iter()
        .map(|&p| distance(p, centres[0]).powi(2))
        .collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        let mut best: Option<(f64, Vec<f64>, usize)> = None;
        for _ in 0..trials {
            let r = rng.random::<f64>() * total;
            let mut acc = 0.0;
            // The last box with a positive weight, should rounding carry `r` past the sum.
            let mut pick = d2.iter().rposition(|&w| w > 0.0).unwrap_or(0);
            for (i, &w) in d2.iter().enumerate() {
                acc += w;
                if w > 0.0 && acc > r {
                    pick = i;
                    break;
                }
            }
            let c = pts[pick];
            let next: Vec<f64> = d2
                .iter()
                .zip(pts)
                .map(|(&w, &p)| w.min(distance(p, c).powi(2)))
                .collect();
            let potential: f64 = next.iter().sum();
            if best.as_ref().is_none_or(|b| potential < b.0) {
                best = Some((potential, next, pick));
            }
        }
        let (_, next, pick) = best.expect("at least two trials");
        centres.push(pts[pick]);
        d2 = next;
    }
    centres
}

/// Fits `k` anchor sizes `[w, h]` to the box sizes `wh` by k-means with the distance
/// `1 - IoU` of boxes sharing a centre (YOLOv2's dimension clusters).
///
/// Deterministic given `seed`: greedy k-means++ seeding from a `ChaCha8Rng` seeded with `seed`, then
/// Lloyd iterations, each centre moved to the per-dimension *median* width and height of its
/// cluster (robust to outlying sizes), until the assignments stop changing or after 100
/// iterations. A cluster left empty is re-seeded with the box farthest from its centre (ties:
/// the lower index) among clusters of more than one box. The anchors are sorted by area
/// ascending (ties: by width).
///
/// Errors: `k == 0`, fewer distinct sizes than `k`, a non-finite or non-positive size (naming
/// its index).
pub fn fit_anchors(wh: &[[f32; 2]], k: usize, seed: u64) -> Result<Vec<[f32; 2]>, DetectError> {
    if k == 0 {
        return Err(DetectError::Config(
            "anchor fitting: k must be at least 1".into(),
        ));
    }
    for (i, s) in wh.iter().enumerate() {
        if !s.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err(DetectError::Input(format!(
                "anchor fitting: box size {i} is {s:?}; widths and heights must be finite and \
                 positive"
            )));
        }
    }
    let mut distinct: Vec<[u32; 2]> = wh.iter().map(|s| s.map(f32::to_bits)).collect();
    distinct.sort_unstable();
    distinct.dedup();
    if distinct.len() < k {
        return Err(DetectError::Input(format!(
            "anchor fitting: {} distinct box sizes (of {}) for {k} anchors",
            distinct.len(),
            wh.len()
        )));
    }
    let pts: Vec<[f64; 2]> = wh.iter().map(|s| s.map(f64::from)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut centres = seed_centres(&pts, k, &mut rng);
    let assign_all = |centres: &[[f64; 2]]| -> Vec<usize> {
        pts.iter().map(|&p| nearest(p, centres).0).collect()
    };
    let mut assign = assign_all(&centres);
    for _ in 0..MAX_ITERATIONS {
        let mut sizes = vec![0usize; k];
        for &a in &assign {
            sizes[a] += 1;
        }
        for c in 0..k {
            if sizes[c] > 0 {
                continue;
            }
            let mut far = None;
            let mut far_d = f64::NEG_INFINITY;
            for (i, &p) in pts.iter().enumerate() {
                let d = distance(p, centres[assign[i]]);
                if sizes[assign[i]] > 1 && d > far_d {
                    far = Some(i);
                    far_d = d;
                }
            }
            // Some cluster holds two boxes: fewer than k clusters hold all n >= k boxes.
            let i = far.expect("a cluster of more than one box exists");
            sizes[assign[i]] -= 1;
            assign[i] = c;
            sizes[c] = 1;
        }
        let mut members: Vec<(Vec<f64>, Vec<f64>)> = vec![(Vec::new(), Vec::new()); k];
        for (&a, p) in assign.iter().zip(&pts) {
            members[a].0.push(p[0]);
            members[a].1.push(p[1]);
        }
        for (centre, (w, h)) in centres.iter_mut().zip(&mut members) {
            *centre = [median(w), median(h)];
        }
        let next = assign_all(&centres);
        if next == assign {
            break;
        }
        assign = next;
    }
    let mut anchors: Vec<[f32; 2]> = centres.iter().map(|c| c.map(|v| v as f32)).collect();
    anchors.sort_by(|a, b| {
        (a[0] as f64 * a[1] as f64)
            .total_cmp(&(b[0] as f64 * b[1] as f64))
            .then(a[0].total_cmp(&b[0]))
    });
    Ok(anchors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_iou_of_known_sizes() {
        assert_eq!(size_iou([2.0, 3.0], [2.0, 3.0]), 1.0);
        // 2x2 inside 4x4: 4 / 16.
        assert_eq!(size_iou([2.0, 2.0], [4.0, 4.0]), 0.25);
        // Crossed 1x4 and 4x1: 1 / 7.
        assert!((size_iou([1.0, 4.0], [4.0, 1.0]) - 1.0 / 7.0).abs() < 1e-15);
    }

    #[test]
    fn one_anchor_is_the_median_size() {
        let wh = [[1.0, 10.0], [2.0, 30.0], [3.0, 20.0], [100.0, 1.0]];
        assert_eq!(fit_anchors(&wh, 1, 7).unwrap(), vec![[2.5, 15.0]]);
    }

    #[test]
    fn k_equal_to_the_distinct_sizes_returns_them() {
        let wh = [[4.0, 4.0], [1.0, 1.0], [4.0, 4.0], [2.0, 8.0]];
        for seed in 0..20 {
            assert_eq!(
                fit_anchors(&wh, 3, seed).unwrap(),
                vec![[1.0, 1.0], [2.0, 8.0], [4.0, 4.0]],
                "seed {seed}"
            );
        }
    }
}
