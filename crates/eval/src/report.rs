//! The evaluation report: per object and overall, as a table and as JSON.
//!
//! How AR is formed: `AR_MSSD`, `AR_MSPD` and `ADD(-S)` are over all targets. `AR_VSD` is over
//! the targets of the images with a depth image only (`vsd.targets` of `targets`). When every
//! target image has depth, `ar` is the BOP19 AR, `(AR_VSD + AR_MSSD + AR_MSPD) / 3`, and
//! `ar_label` is `"bop19"`. Otherwise `ar = (AR_MSSD + AR_MSPD) / 2` over all targets,
//! labelled `"mssd+mspd (vsd incomplete)"`, and `depth_subset` holds the full BOP19 numbers
//! over the images with depth alone.
use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use crate::config::EvalConfig;
use crate::models::EvalModels;
use crate::scores::{curve, ErrorKind, RecallCurve};
use crate::ImageEval;

/// Which images VSD covered.
#[derive(Clone, Debug, Serialize)]
pub struct VsdCoverage {
    pub images_with_vsd: usize,
    pub images_total: usize,
    pub targets: usize,
    pub targets_total: usize,
    /// `(scene_id, im_id, reason)` of every image without VSD.
    pub skipped: Vec<(u32, u32, String)>,
}

/// Scores of one object (means over thresholds of the object's recalls).
#[derive(Clone, Debug, Serialize)]
pub struct ObjectScores {
    pub targets: usize,
    pub symmetric: bool,
    pub ar: f64,
    pub ar_vsd: Option<f64>,
    pub ar_mssd: f64,
    pub ar_mspd: f64,
    /// ADD for asymmetric, ADD-S for symmetric objects, at `add_th × diameter`.
    pub add_recall: f64,
}

/// BOP19 numbers over a subset of the images.
#[derive(Clone, Debug, Serialize)]
pub struct SubsetScores {
    pub targets: usize,
    pub ar: f64,
    pub ar_vsd: f64,
    pub ar_mssd: f64,
    pub ar_mspd: f64,
    pub add_recall: f64,
}

/// The evaluation report (the JSON `dpod eval` writes). Recalls are fractions in [0, 1].
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// See the module documentation.
    pub ar: f64,
    pub ar_label: String,
    /// The BOP19 AR when VSD covered every target, else `None`.
    pub ar_bop19: Option<f64>,
    pub ar_vsd: Option<f64>,
    pub ar_mssd: f64,
    pub ar_mspd: f64,
    pub add_recall: f64,
    pub targets: usize,
    pub images: usize,
    pub estimates_read: usize,
    pub estimates_evaluated: usize,
    pub vsd: VsdCoverage,
    pub depth_subset: Option<SubsetScores>,
    pub per_object: BTreeMap<u32, ObjectScores>,
    pub curves: BTreeMap<String, RecallCurve>,
    /// The paper's correspondence error, when per-instance values were given
    /// (see [`crate::correspondence`]).
    pub correspondence_error: Option<crate::correspondence::CorrSummary>,
    /// Against a baseline's results on the same targets, when one was given
    /// (see [`crate::compare`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub comparison: Option<crate::compare::Comparison>,
    pub config: EvalConfig,
}

/// Scores from the per-image errors.
pub fn build_report(
    images: &[ImageEval],
    models: &EvalModels,
    cfg: &EvalConfig,
    estimates_read: usize,
) -> EvalReport {
    let diameters = models.diameters();
    let vsd_kinds: Vec<ErrorKind> = (0..cfg.vsd_taus.len()).map(ErrorKind::Vsd).collect();
    let all = |_: &ImageEval| true;
    let with_depth = |im: &ImageEval| im.vsd;
    let mk = |include: &dyn Fn(&ImageEval) -> bool| {
        let vsd = curve(images, &vsd_kinds, &cfg.vsd_ths, &diameters, include);
        let mssd = curve(
            images,
            &[ErrorKind::Mssd],
            &cfg.mssd_ths,
            &diameters,
            include,
        );
        let mspd = curve(
            images,
            &[ErrorKind::Mspd],
            &cfg.mspd_ths,
            &diameters,
            include,
        );
        let ad = curve(images, &[ErrorKind::Ad], &[cfg.add_th], &diameters, include);
        (vsd, mssd, mspd, ad)
    };
    let (vsd_d, mssd_d, mspd_d, ad_d) = mk(&with_depth);
    let (_, mssd, mspd, ad) = mk(&all);
    let targets: usize = images
        .iter()
        .map(|im| im.gts.iter().filter(|g| g.valid).count())
        .sum();
    let vsd_targets = vsd_d.targets;
    let any_vsd = images.iter().any(|im| im.vsd);
    let complete = images.iter().all(|im| im.vsd) && !images.is_empty();
    let ar_vsd = any_vsd.then_some(vsd_d.average);
    let (ar, ar_label, ar_bop19) = if complete {
        let a = (vsd_d.average + mssd.average + mspd.average) / 3.0;
        (a, "bop19".to_string(), Some(a))
    } else {
        (
            (mssd.average + mspd.average) / 2.0,
            "mssd+mspd (vsd incomplete)".to_string(),
            None,
        )
    };
    let depth_subset = (any_vsd && !complete).then(|| SubsetScores {
        targets: vsd_targets,
        ar: (vsd_d.average + mssd_d.average + mspd_d.average) / 3.0,
        ar_vsd: vsd_d.average,
        ar_mssd: mssd_d.average,
        ar_mspd: mspd_d.average,
        add_recall: ad_d.average,
    });
    let mut per_object = BTreeMap::new();
    let mut obj_targets: BTreeMap<u32, usize> = BTreeMap::new();
    for im in images {
        for g in im.gts.iter().filter(|g| g.valid) {
            *obj_targets.entry(g.obj_id).or_default() += 1;
        }
    }
    for (&obj, &n) in &obj_targets {
        let m = mssd.per_object.get(&obj).copied().unwrap_or(0.0);
        let p = mspd.per_object.get(&obj).copied().unwrap_or(0.0);
        let v = vsd_d.per_object.get(&obj).copied();
        let ar = match (complete, v) {
            (true, Some(v)) => (v + m + p) / 3.0,
            _ => (m + p) / 2.0,
        };
        per_object.insert(
            obj,
            ObjectScores {
                targets: n,
                symmetric: models.models.get(&obj).is_some_and(|m| m.symmetric),
                ar,
                ar_vsd: v,
                ar_mssd: m,
                ar_mspd: p,
                add_recall: ad.per_object.get(&obj).copied().unwrap_or(0.0),
            },
        );
    }
    let skipped = images
        .iter()
        .filter_map(|im| im.vsd_skipped.clone().map(|r| (im.scene_id, im.im_id, r)))
        .collect();
    let mut curves = BTreeMap::new();
    curves.insert("vsd".to_string(), vsd_d);
    curves.insert("mssd".to_string(), mssd.clone());
    curves.insert("mspd".to_string(), mspd.clone());
    curves.insert("add".to_string(), ad.clone());
    EvalReport {
        ar,
        ar_label,
        ar_bop19,
        ar_vsd,
        ar_mssd: mssd.average,
        ar_mspd: mspd.average,
        add_recall: ad.average,
        targets,
        images: images.len(),
        estimates_read,
        estimates_evaluated: images.iter().map(|im| im.ests.len()).sum(),
        vsd: VsdCoverage {
            images_with_vsd: images.iter().filter(|im| im.vsd).count(),
            images_total: images.len(),
            targets: vsd_targets,
            targets_total: targets,
            skipped,
        },
        depth_subset,
        per_object,
        curves,
        correspondence_error: None,
        comparison: None,
        config: cfg.clone(),
    }
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "    -".to_string(), |v| format!("{:5.3}", v))
}

impl EvalReport {
    /// JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("report serialises")
    }

    /// The human-readable table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:>6} {:>7} {:>5} {:>6} {:>7} {:>7} {:>7} {:>8}",
            "obj", "targets", "sym", "AR", "AR_VSD", "AR_MSSD", "AR_MSPD", "ADD(-S)"
        );
        for (obj, o) in &self.per_object {
            let _ = writeln!(
                s,
                "{:>6} {:>7} {:>5} {:>6.3} {:>7} {:>7.3} {:>7.3} {:>7.1}%",
                obj,
                o.targets,
                if o.symmetric { "yes" } else { "no" },
                o.ar,
                opt(o.ar_vsd),
                o.ar_mssd,
                o.ar_mspd,
                100.0 * o.add_recall
            );
        }
        let _ = writeln!(
            s,
            "{:>6} {:>7} {:>5} {:>6.3} {:>7} {:>7.3} {:>7.3} {:>7.1}%",
            "all",
            self.targets,
            "",
            self.ar,
            opt(self.ar_vsd),
            self.ar_mssd,
            self.ar_mspd,
            100.0 * self.add_recall
        );
        let _ = writeln!(s, "AR ({}) = {:.4}", self.ar_label, self.ar);
        if self.vsd.images_with_vsd < self.vsd.images_total {
            let mut reasons: BTreeMap<&str, usize> = BTreeMap::new();
            for (_, _, r) in &self.vsd.skipped {
                *reasons.entry(r.as_str()).or_default() += 1;
            }
            let reasons: Vec<String> = reasons
                .iter()
                .map(|(r, n)| format!("{r}: {n} images"))
                .collect();
            let _ = writeln!(
                s,
                "VSD computed on {} of {} images ({} of {} targets); skipped on the others ({}). \
                 AR_VSD is over the targets of the images with VSD only.",
                self.vsd.images_with_vsd,
                self.vsd.images_total,
                self.vsd.targets,
                self.vsd.targets_total,
                reasons.join(", ")
            );
        }
        if let Some(c) = &self.correspondence_error {
            let per: Vec<String> = c
                .per_object
                .iter()
                .map(|(o, s)| format!("{o}: {:.2}", s.median))
                .collect();
            let _ = writeln!(
                s,
                "Correspondence error (median of per-instance medians, mm): {:.2} over {} instances (mean {:.2}); per object {}",
                c.overall.median,
                c.overall.instances,
                c.overall.mean,
                per.join(", ")
            );
        }
        if let Some(d) = &self.depth_subset {
            let _ = writeln!(
                s,
                "BOP19 over the images with depth ({} targets): AR {:.4} = (VSD {:.4} + MSSD {:.4} + MSPD {:.4}) / 3, ADD(-S) {:.1}%",
                d.targets, d.ar, d.ar_vsd, d.ar_mssd, d.ar_mspd, 100.0 * d.add_recall
            );
        }
        s
    }
}
