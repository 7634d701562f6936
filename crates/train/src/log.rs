//! The training log: one CSV row per step, validation columns where validated, and a PNG of
//! the curves.
use std::fmt::Write as _;
use std::path::Path;

use dpod_plot::Series;

use crate::{TrainError, ValidationMetrics};

/// One step of the log.
#[derive(Clone, Debug, PartialEq)]
pub struct LogRow {
    pub step: u64,
    pub loss: f64,
    pub dice: f64,
    pub ce: [f64; 3],
    pub lr: f64,
    pub samples_per_s: f64,
    pub validation: Option<ValidationMetrics>,
}

const HEADER: &str =
    "step,loss,dice,ce_u,ce_v,ce_w,lr,samples_per_s,val_mask_iou,val_corr_err_mm,val_add_recall";

/// All rows of a run.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrainLog {
    pub rows: Vec<LogRow>,
}

fn num(s: &str, path: &Path, line: usize) -> Result<f64, TrainError> {
    s.parse()
        .map_err(|_| TrainError::io(path, format!("line {line}: {s:?} is not a number")))
}

impl TrainLog {
    pub fn to_csv(&self) -> String {
        let mut s = String::from(HEADER);
        s.push('\n');
        for r in &self.rows {
            let _ = write!(
                s,
                "{},{},{},{},{},{},{},{:.3}",
                r.step, r.loss, r.dice, r.ce[0], r.ce[1], r.ce[2], r.lr, r.samples_per_s
            );
            match &r.validation {
                Some(v) => {
                    let _ = writeln!(
                        s,
                        ",{},{},{}",
                        v.mask_iou, v.median_corr_err_mm, v.add_recall
                    );
                }
                None => s.push_str(",,,\n"),
            }
        }
        s
    }

    /// Reads a log written by [`TrainLog::save`].
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        let mut lines = text.lines();
        if lines.next() != Some(HEADER) {
            return Err(TrainError::io(path, "not a dpod training log (header)"));
        }
        let mut rows = Vec::new();
        for (i, line) in lines.enumerate() {
            let f: Vec<&str> = line.split(',').collect();
            if f.len() != 11 {
                return Err(TrainError::io(
                    path,
                    format!("line {}: {} fields", i + 2, f.len()),
                ));
            }
            let n = |k: usize| num(f[k], path, i + 2);
            let validation = if f[8].is_empty() {
                None
            } else {
                Some(ValidationMetrics {
                    mask_iou: n(8)?,
                    median_corr_err_mm: n(9)?,
                    add_recall: n(10)?,
                })
            };
            rows.push(LogRow {
                step: n(0)? as u64,
                loss: n(1)?,
                dice: n(2)?,
                ce: [n(3)?, n(4)?, n(5)?],
                lr: n(6)?,
                samples_per_s: n(7)?,
                validation,
            });
        }
        Ok(Self { rows })
    }

    /// Drops rows after `step` (a resumed run continues from its checkpoint).
    pub fn truncate_after(&mut self, step: u64) {
        self.rows.retain(|r| r.step <= step);
    }

    /// Writes the CSV atomically.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        dpod_mesh::write_atomic(path, self.to_csv().as_bytes()).map_err(|e| TrainError::io(path, e))
    }

    /// Writes a PNG of the loss terms (log scale) and the validation metrics.
    pub fn plot(&self, path: &Path) -> Result<(), TrainError> {
        // Losses smoothed over a window so that the curve is readable at thousands of steps.
        let smooth = |f: &dyn Fn(&LogRow) -> f64| -> Vec<(f64, f64)> {
            let w = (self.rows.len() / 100).max(1);
            self.rows
                .chunks(w)
                .map(|c| {
                    let s: f64 = c.iter().map(f).sum::<f64>() / c.len() as f64;
                    (c[c.len() - 1].step as f64, s)
                })
                .collect()
        };
        let series = |name: &str, points, color| Series {
            name: name.into(),
            points,
            color,
        };
        let losses = vec![
            series("total", smooth(&|r| r.loss), [0, 0, 0]),
            series("dice", smooth(&|r| r.dice), [200, 40, 40]),
            series("ce u", smooth(&|r| r.ce[0]), [40, 120, 40]),
            series("ce v", smooth(&|r| r.ce[1]), [40, 40, 200]),
            series("ce w", smooth(&|r| r.ce[2]), [180, 120, 0]),
        ];
        let val = |f: &dyn Fn(&ValidationMetrics) -> f64| -> Vec<(f64, f64)> {
            self.rows
                .iter()
                .filter_map(|r| r.validation.as_ref().map(|v| (r.step as f64, f(v))))
                .collect()
        };
        let quality = vec![
            series("mask iou", val(&|v| v.mask_iou), [200, 40, 40]),
            series("add recall", val(&|v| v.add_recall), [40, 40, 200]),
        ];
        let err = vec![series(
            "median corr err mm",
            val(&|v| v.median_corr_err_mm),
            [0, 0, 0],
        )];
        let charts = [
            dpod_plot::line_chart("training loss", "step", &losses, true, 640, 400),
            dpod_plot::line_chart("validation", "step", &quality, false, 640, 400),
            dpod_plot::line_chart("validation error", "step", &err, true, 640, 400),
        ];
        let img = dpod_plot::charts_grid(&charts, 3);
        dpod_plot::save_png_atomic(&img, path).map_err(|e| TrainError::io(path, e))
    }
}
