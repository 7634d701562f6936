//! Synthetic validation (the training issue's metrics): mask IoU, median correspondence error
//! (mm) and ADD(-S) recall at 0.1 × diameter with PnP-RANSAC from the decoded correspondences.
use dpod_cenet::{decode_correspondences, Cenet, DecodeOptions};
use dpod_geometry::{
    metrics, pnp_pairs, pnp_ransac, Camera, NocsFrame, PnpRansacOptions, PointSet,
};
use dpod_synth::CropSample;
use glam::DVec3;
use serde::{Deserialize, Serialize};

use crate::TrainError;

/// Metrics of one validation pass.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationMetrics {
    /// Mean over samples of IoU(predicted mask (p > 0.5), visible ground-truth mask).
    pub mask_iou: f64,
    /// Median over pixels foreground in both of |π⁻¹(predicted NOCS) − π⁻¹(true NOCS)|, mm.
    pub median_corr_err_mm: f64,
    /// Fraction of samples whose PnP-RANSAC pose has ADD (ADD-S for symmetric objects) below
    /// 0.1 × diameter.
    pub add_recall: f64,
}

/// What validation needs of the object.
pub struct ValidationObject<'a> {
    pub frame: NocsFrame,
    pub points: &'a PointSet,
    pub diameter: f64,
    pub symmetric: bool,
    pub camera: Camera,
}

/// Scores `net` on `samples` (inputs planar, as the sampler makes them).
pub fn validate(
    net: &mut Cenet,
    samples: &[CropSample],
    obj: &ValidationObject<'_>,
) -> Result<ValidationMetrics, TrainError> {
    if samples.is_empty() {
        return Err(TrainError::Config("an empty validation set".into()));
    }
    let input: Vec<f32> = samples
        .iter()
        .flat_map(|s| s.input.iter().copied())
        .collect();
    let out = net.forward(&input, samples.len())?;
    let mut ious = Vec::new();
    let mut errs = Vec::new();
    let mut hits = 0usize;
    let opts = DecodeOptions::default();
    for (i, s) in samples.iter().enumerate() {
        let crop = out.crop(i);
        let nocs = out.nocs(i, true);
        let (mut inter, mut uni) = (0usize, 0usize);
        for (p, &gt) in s.mask.iter().enumerate() {
            let pred = crop.mask_prob[p] > 0.5;
            inter += (pred && gt) as usize;
            uni += (pred || gt) as usize;
            if pred && gt {
                let a = obj
                    .frame
                    .from_nocs(DVec3::from_array(nocs[p].map(f64::from)));
                let b = obj
                    .frame
                    .from_nocs(DVec3::from_array(s.nocs[p].map(f64::from)));
                errs.push((a - b).length());
            }
        }
        ious.push(if uni == 0 {
            1.0
        } else {
            inter as f64 / uni as f64
        });
        let corrs = decode_correspondences(&crop, &s.crop, &obj.frame, None, &opts)
            .map_err(|e| TrainError::Config(format!("validation sample {i}: {e}")))?;
        if corrs.len() < 6 {
            continue;
        }
        let (p2, p3) = pnp_pairs(&corrs);
        let ransac = PnpRansacOptions {
            seed: i as u64,
            ..Default::default()
        };
        let Ok(r) = pnp_ransac(&obj.camera, &p2, &p3, &ransac) else {
            continue;
        };
        let e = if obj.symmetric {
            metrics::adds(&r.model, &s.pose, obj.points)
        } else {
            metrics::add(&r.model, &s.pose, obj.points.points())
        };
        if e.is_ok_and(|e| e < 0.1 * obj.diameter) {
            hits += 1;
        }
    }
    errs.sort_by(f64::total_cmp);
    let median = if errs.is_empty() {
        f64::NAN
    } else {
        errs[errs.len() / 2]
    };
    Ok(ValidationMetrics {
        mask_iou: ious.iter().sum::<f64>() / ious.len() as f64,
        median_corr_err_mm: median,
        add_recall: hits as f64 / samples.len() as f64,
    })
}
