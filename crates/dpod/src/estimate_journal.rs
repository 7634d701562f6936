//! The journal of a `dpod estimate` run (`RESULTS.partial` beside the results CSV): a header
//! line with the settings that decide the results, then one JSON line per finished image (its
//! results rows, crop figures and stage times) and, with multi-view refinement, one per
//! refined scene. Each line is flushed to disk when written, so a killed run loses at most the
//! image in progress; `--resume` reads the journal back (a torn last line is dropped), skips
//! what it holds and goes on. The results files are written from the journal at the end, and
//! the journal is removed after them.
use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use dpod_eval::Estimate;
use serde_json::{json, Value};

use crate::crop_quality::CropQuality;
use crate::estimate::StageTimes;

/// The first line's marker and version.
const MAGIC: &str = "dpod_estimate_journal";
const VERSION: u64 = 1;

/// One finished image.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageRecord {
    pub estimates: Vec<Estimate>,
    pub quality: Vec<CropQuality>,
    pub times: StageTimes,
}

/// One scene after multi-view refinement: its final rows and the refiner's seconds.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneRecord {
    pub estimates: Vec<Estimate>,
    pub refine_s: f64,
}

/// An open journal.
pub struct Journal {
    path: PathBuf,
    file: File,
    /// (scene, image) → its record.
    pub images: BTreeMap<(u32, u32), ImageRecord>,
    /// Scene → its refined record.
    pub scenes: BTreeMap<u32, SceneRecord>,
}

fn estimate_json(e: &Estimate) -> Result<Value> {
    let finite = e.r.iter().chain(&e.t).chain([&e.score, &e.time]);
    if !finite.into_iter().all(|v| v.is_finite()) {
        bail!(
            "scene {} image {} object {}: a non-finite pose or score cannot be recorded",
            e.scene_id,
            e.im_id,
            e.obj_id
        );
    }
    Ok(json!({
        "scene_id": e.scene_id, "im_id": e.im_id, "obj_id": e.obj_id, "score": e.score,
        "R": e.r, "t": e.t, "time": e.time,
    }))
}

fn estimate_from(v: &Value) -> Option<Estimate> {
    let u = |k: &str| v.get(k)?.as_u64().and_then(|x| u32::try_from(x).ok());
    let f = |k: &str| v.get(k)?.as_f64();
    let arr = |k: &str, n: usize| -> Option<Vec<f64>> {
        let a = v.get(k)?.as_array()?;
        (a.len() == n).then(|| a.iter().map(Value::as_f64).collect::<Option<Vec<_>>>())?
    };
    Some(Estimate {
        scene_id: u("scene_id")?,
        im_id: u("im_id")?,
        obj_id: u("obj_id")?,
        score: f("score")?,
        r: arr("R", 9)?.try_into().ok()?,
        t: arr("t", 3)?.try_into().ok()?,
        time: f("time")?,
    })
}

fn quality_json(q: &CropQuality) -> Value {
    let opt = |v: Option<f64>| v.filter(|x| x.is_finite());
    json!([
        q.obj_id,
        q.mask_iou,
        q.box_iou,
        opt(q.corr_err_mm),
        opt(q.centre_err_mm),
        opt(q.true_pose_inliers)
    ])
}

fn quality_from(v: &Value) -> Option<CropQuality> {
    let a = v.as_array()?;
    // 5 in a journal from before `true_pose_inliers`.
    if !(5..=6).contains(&a.len()) {
        return None;
    }
    Some(CropQuality {
        obj_id: u32::try_from(a[0].as_u64()?).ok()?,
        mask_iou: a[1].as_f64()?,
        box_iou: a[2].as_f64()?,
        corr_err_mm: a[3].as_f64(),
        centre_err_mm: a[4].as_f64(),
        true_pose_inliers: a.get(5).and_then(Value::as_f64),
    })
}

impl Journal {
    /// The journal path of a results CSV: `RESULTS.partial`.
    pub fn path_for(results: &Path) -> PathBuf {
        let mut s = results.as_os_str().to_owned();
        s.push(".partial");
        PathBuf::from(s)
    }

    /// Starts a new journal at `path` with the run's `settings` (a JSON object).
    pub fn create(path: &Path, settings: &Value) -> Result<Self> {
        let mut file =
            File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let header = json!({ MAGIC: VERSION, "settings": settings });
        writeln!(file, "{header}")
            .and_then(|_| file.sync_data())
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            images: BTreeMap::new(),
            scenes: BTreeMap::new(),
        })
    }

    /// Reopens the journal of a killed run. Its settings must equal `settings` (the error
    /// names the first that differs); a torn last line (the kill came mid-write) is dropped.
    pub fn resume(path: &Path, settings: &Value) -> Result<Self> {
        let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let mut images = BTreeMap::new();
        let mut scenes = BTreeMap::new();
        // Bytes up to the end of the last complete, valid line.
        let mut keep = 0usize;
        let mut offset = 0usize;
        for (n, line) in text.split_inclusive(|&b| b == b'\n').enumerate() {
            offset += line.len();
            let complete = line.ends_with(b"\n");
            let parsed: Option<Value> = serde_json::from_slice(line).ok();
            let Some(v) = parsed.filter(|_| complete) else {
                if n == 0 {
                    bail!(
                        "{}: not a dpod estimate journal (no complete header line)",
                        path.display()
                    );
                }
                // A torn or garbled line: only the last one may be (a kill mid-write).
                if offset < text.len() {
                    bail!(
                        "{}:{}: damaged journal line (delete the file to start again)",
                        path.display(),
                        n + 1
                    );
                }
                break;
            };
            if n == 0 {
                if v.get(MAGIC).and_then(Value::as_u64) != Some(VERSION) {
                    bail!("{}: not a dpod estimate journal", path.display());
                }
                let old = v.get("settings").cloned().unwrap_or(Value::Null);
                check_same_settings(path, &old, settings)?;
            } else {
                let bad = || format!("{}:{}: damaged journal line", path.display(), n + 1);
                let ests = |v: &Value| -> Option<Vec<Estimate>> {
                    v.get("estimates")?
                        .as_array()?
                        .iter()
                        .map(estimate_from)
                        .collect()
                };
                if let Some(sid) = v.get("scene_refined").and_then(Value::as_u64) {
                    let rec = SceneRecord {
                        estimates: ests(&v).with_context(bad)?,
                        refine_s: v.get("refine_s").and_then(Value::as_f64).unwrap_or(0.0),
                    };
                    scenes.insert(u32::try_from(sid).with_context(bad)?, rec);
                } else {
                    let key = (
                        v.get("scene_id").and_then(Value::as_u64),
                        v.get("im_id").and_then(Value::as_u64),
                    );
                    let (Some(s), Some(i)) = key else {
                        bail!(bad());
                    };
                    let quality = v
                        .get("quality")
                        .and_then(Value::as_array)
                        .map(|a| a.iter().map(quality_from).collect::<Option<Vec<_>>>())
                        .with_context(bad)?
                        .with_context(bad)?;
                    let times: StageTimes =
                        serde_json::from_value(v.get("times").cloned().unwrap_or(Value::Null))
                            .with_context(bad)?;
                    let rec = ImageRecord {
                        estimates: ests(&v).with_context(bad)?,
                        quality,
                        times,
                    };
                    let s = u32::try_from(s).with_context(bad)?;
                    let i = u32::try_from(i).with_context(bad)?;
                    images.insert((s, i), rec);
                }
            }
            keep = offset;
        }
        let file = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        // Cut a torn last line so that the next record starts on a line of its own.
        file.set_len(keep as u64)
            .with_context(|| format!("truncating {}", path.display()))?;
        let mut j = Self {
            path: path.to_path_buf(),
            file,
            images,
            scenes,
        };
        use std::io::Seek;
        j.file
            .seek(std::io::SeekFrom::End(0))
            .with_context(|| format!("seeking {}", path.display()))?;
        Ok(j)
    }

    fn append(&mut self, v: &Value) -> Result<()> {
        writeln!(self.file, "{v}")
            .and_then(|_| self.file.sync_data())
            .with_context(|| format!("writing {}", self.path.display()))
    }

    /// Records a finished image.
    pub fn record_image(&mut self, scene_id: u32, im_id: u32, rec: ImageRecord) -> Result<()> {
        let v = json!({
            "scene_id": scene_id, "im_id": im_id,
            "estimates": rec.estimates.iter().map(estimate_json).collect::<Result<Vec<_>>>()?,
            "quality": rec.quality.iter().map(quality_json).collect::<Vec<_>>(),
            "times": rec.times,
        });
        self.append(&v)?;
        self.images.insert((scene_id, im_id), rec);
        Ok(())
    }

    /// Records a scene's multi-view refined rows.
    pub fn record_scene(&mut self, scene_id: u32, rec: SceneRecord) -> Result<()> {
        let v = json!({
            "scene_refined": scene_id,
            "estimates": rec.estimates.iter().map(estimate_json).collect::<Result<Vec<_>>>()?,
            "refine_s": rec.refine_s,
        });
        self.append(&v)?;
        self.scenes.insert(scene_id, rec);
        Ok(())
    }

    /// The images of `scene_id` the journal holds.
    pub fn done_images(&self, scene_id: u32) -> impl Iterator<Item = (u32, &ImageRecord)> {
        self.images
            .range((scene_id, 0)..=(scene_id, u32::MAX))
            .map(|(&(_, i), r)| (i, r))
    }

    /// Deletes the journal (after the results files are written).
    pub fn remove(self) -> Result<()> {
        drop(self.file);
        std::fs::remove_file(&self.path)
            .with_context(|| format!("removing {}", self.path.display()))
    }
}

/// Error unless the journal's settings are the run's, naming the first that differs.
fn check_same_settings(path: &Path, old: &Value, new: &Value) -> Result<()> {
    if old == new {
        return Ok(());
    }
    let (Some(o), Some(n)) = (old.as_object(), new.as_object()) else {
        bail!("{}: the journal has no settings", path.display());
    };
    for (k, v) in n {
        let was = o.get(k).unwrap_or(&Value::Null);
        if was != v {
            bail!(
                "{}: the unfinished run used {k} = {was}, this one {k} = {v}; resume with the \
                 same settings, or delete the journal to start again",
                path.display()
            );
        }
    }
    bail!(
        "{}: the unfinished run was made with other settings; delete the journal to start again",
        path.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn est(im: u32, x: f64) -> Estimate {
        Estimate {
            scene_id: 2,
            im_id: im,
            obj_id: 5,
            score: 0.1 + x,
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            t: [x, -x / 3.0, 1000.0 + x],
            time: 0.123456789,
        }
    }

    #[test]
    fn resume_reads_back_exact_records_and_drops_a_torn_line() {
        let dir = std::env::temp_dir().join(format!("dpod-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("r.csv.partial");
        let settings = json!({"variant": "rgb", "split": "test"});
        let mut j = Journal::create(&p, &settings).unwrap();
        let q = CropQuality {
            obj_id: 5,
            mask_iou: 0.5,
            box_iou: 0.25,
            corr_err_mm: Some(1.0 / 3.0),
            centre_err_mm: None,
            true_pose_inliers: Some(2.0 / 7.0),
        };
        let rec = ImageRecord {
            estimates: vec![est(1, 0.1), est(1, 1.0 / 7.0)],
            quality: vec![q],
            times: StageTimes {
                load: 0.1,
                pipeline: 1.0 / 3.0,
                images: 1,
                ..Default::default()
            },
        };
        j.record_image(2, 1, rec.clone()).unwrap();
        j.record_scene(
            2,
            SceneRecord {
                estimates: vec![est(1, 2.0)],
                refine_s: 4.5,
            },
        )
        .unwrap();
        drop(j);
        // A kill in the middle of the next line.
        let mut f = std::fs::OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"{\"scene_id\": 2, \"im_id\": 3, \"estim")
            .unwrap();
        drop(f);
        let mut j = Journal::resume(&p, &settings).unwrap();
        assert_eq!(
            j.images[&(2, 1)],
            rec,
            "bit-identical floats after the round trip"
        );
        assert_eq!(j.scenes[&2].refine_s, 4.5);
        assert_eq!(j.done_images(2).count(), 1);
        assert_eq!(j.done_images(3).count(), 0);
        j.record_image(2, 3, rec.clone()).unwrap();
        drop(j);
        let lines = std::fs::read_to_string(&p).unwrap();
        assert_eq!(lines.lines().count(), 4, "the torn line was cut");
        assert!(lines.ends_with('\n'));
        let j = Journal::resume(&p, &settings).unwrap();
        assert_eq!(j.images.len(), 2);
        let other = json!({"variant": "rgbd", "split": "test"});
        let e = Journal::resume(&p, &other).err().unwrap().to_string();
        assert!(e.contains("variant") && e.contains("rgbd"), "{e}");
        j.remove().unwrap();
        assert!(!p.exists());
    }

    #[test]
    fn crop_figures_of_a_journal_from_before_true_pose_inliers_still_read() {
        let q = quality_from(&json!([5, 0.5, 0.25, 2.0, null])).unwrap();
        assert_eq!(
            (q.obj_id, q.corr_err_mm, q.centre_err_mm),
            (5, Some(2.0), None)
        );
        assert_eq!(q.true_pose_inliers, None);
        assert!(quality_from(&json!([5, 0.5, 0.25, 2.0])).is_none());
        assert!(quality_from(&json!([5, 0.5, 0.25, 2.0, 1.0, 0.5, 0.1])).is_none());
    }

    #[test]
    fn a_damaged_line_before_the_end_is_an_error() {
        let dir = std::env::temp_dir().join(format!("dpod-journal-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("r.csv.partial");
        let settings = json!({"variant": "rgb"});
        drop(Journal::create(&p, &settings).unwrap());
        let mut f = std::fs::OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"garbage\n{\"scene_id\": 1}\n").unwrap();
        drop(f);
        let e = Journal::resume(&p, &settings).err().unwrap().to_string();
        assert!(e.contains(":2: damaged journal line"), "{e}");
        std::fs::write(&p, b"not json\n").unwrap();
        let e = Journal::resume(&p, &settings).err().unwrap().to_string();
        assert!(e.contains("not a dpod estimate journal"), "{e}");
    }
}
