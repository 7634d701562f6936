//! The training loop (see the crate docs).
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use dpod_cenet::{Cenet, CenetWeights, InitMode, TrainableCenet};
use dpod_geometry::{Camera, NocsFrame, PointSet};
use dpod_gpu::GpuContext;
use dpod_nn::AdamConfig;
use dpod_synth::{Backgrounds, CropSample, CropSampler};
use glam::DVec3;

use crate::checkpoint::same_config_but_steps;
use crate::data::{load_synth_models, model_ids, sampler_config, CropBatch, LoadedModel};
use crate::validate::ValidationObject;
use crate::{
    validate, Checkpoint, LogRow, TrainConfig, TrainError, TrainLog, ValidationMetrics, WeightMean,
};

/// Seed offset of the fixed validation set (disjoint from the training stream's seed).
const VALIDATION_SEED: u64 = 0x005e_ed0f_7a11_da7e;
/// Vertices used for ADD(-S) in validation.
const ADD_POINTS: usize = 2000;

/// How to run [`train`].
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// The run's output folder (created).
    pub out: PathBuf,
    /// Continue from `out/checkpoint.safetensors`. The config must be the same except for
    /// `steps`, which may extend the run (or end it early, not before the checkpoint's step);
    /// the learning-rate milestones stay those of the config.
    pub resume: bool,
    /// Stop after this step, as if killed there: nothing is saved beyond the last scheduled
    /// checkpoint (tests of resuming). The config's `steps` still defines the schedule.
    pub stop_after: Option<u64>,
    /// Draw a progress bar on stderr.
    pub progress: bool,
}

/// What a run did.
#[derive(Clone, Debug)]
pub struct TrainSummary {
    /// Last step done.
    pub step: u64,
    /// Steps done by this call (after a resume: those after the checkpoint).
    pub steps_run: u64,
    /// Training samples per second of this call's steps (data generation included).
    pub samples_per_s: f64,
    /// Losses of the first and the last step of the whole run.
    pub first_loss: f64,
    pub last_loss: f64,
    /// Mean loss over the run's first and last `min(20, steps / 5)` steps.
    pub first_mean_loss: f64,
    pub last_mean_loss: f64,
    pub validation: Option<ValidationMetrics>,
    pub model: PathBuf,
    /// With `average` in the config, at the end of the run: the averaged weights
    /// (`model_average.safetensors`), how many it holds, and their validation.
    pub average: Option<(PathBuf, u64, ValidationMetrics)>,
    /// With `interpolate_start`: `model_interpolated.safetensors` and its validation.
    pub interpolated: Option<(PathBuf, ValidationMetrics)>,
}

/// Runs (or resumes) the training described by `cfg` on `ctx`.
pub fn train(
    ctx: Arc<GpuContext>,
    cfg: &TrainConfig,
    opts: &TrainOptions,
) -> Result<TrainSummary, TrainError> {
    cfg.validate().map_err(TrainError::Config)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| TrainError::io(&opts.out, e))?;
    let cfg_json = serde_json::to_string_pretty(cfg).expect("config serialises");
    let ckpt_path = opts.out.join("checkpoint.safetensors");
    let log_path = opts.out.join("log.csv");

    let loaded = run_models(cfg)?;
    let target = &loaded[0];
    let frame = NocsFrame::new(
        DVec3::from_array(target.model.frame.min),
        DVec3::from_array(target.model.frame.size),
    )
    .map_err(|e| TrainError::Config(format!("object {}: {e}", cfg.object)))?;
    let step_k = target
        .model
        .mesh
        .positions
        .len()
        .div_ceil(ADD_POINTS)
        .max(1);
    let points: Vec<DVec3> = target
        .model
        .mesh
        .positions
        .iter()
        .step_by(step_k)
        .map(|p| DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        .collect();
    let points = PointSet::new(points)
        .map_err(|e| TrainError::Config(format!("object {} vertices: {e}", cfg.object)))?;
    let symmetric = !target.model.symmetries.is_empty();
    let diameter = target.info.diameter;
    let cam = &cfg.sampler.camera;
    let camera = Camera::new(cam.fx, cam.fy, cam.cx, cam.cy);

    let mut sampler = run_sampler(ctx.clone(), cfg, loaded)?;
    let val_set: Vec<CropSample> =
        sampler.sample(cfg.seed ^ VALIDATION_SEED, 0, cfg.validation_samples)?;

    // The network: fresh, pretrained encoder, or the checkpoint.
    let (weights, start, adam_state, mut log, mut average) = if opts.resume {
        let ck = Checkpoint::load(&ckpt_path)?;
        if !same_config_but_steps(&ck.train_config, &cfg_json) {
            return Err(TrainError::Config(format!(
                "{} was written by a different config; resume needs the same one (only steps \
                 may change)",
                ckpt_path.display()
            )));
        }
        check_resume_steps(cfg.steps, ck.step, &ckpt_path)?;
        let mut log = if log_path.exists() {
            TrainLog::load(&log_path)?
        } else {
            TrainLog::default()
        };
        log.truncate_after(ck.step);
        (ck.weights, ck.step, Some(ck.adam), log, ck.average)
    } else {
        (initial_weights(cfg)?, 0, None, TrainLog::default(), None)
    };
    let mut net = run_network(ctx.clone(), cfg, &weights)?;
    if let Some(a) = &adam_state {
        net.set_optimizer_state(a)?;
    }
    if !opts.resume {
        crate::average::remove_stale(
            &opts.out,
            &[
                "model_average.safetensors",
                "validation_average.json",
                "model_interpolated.safetensors",
                "validation_interpolated.json",
            ],
        )?;
    }
    std::fs::write(opts.out.join("config.json"), &cfg_json)
        .map_err(|e| TrainError::io(&opts.out.join("config.json"), e))?;

    let adam = AdamConfig {
        weight_decay: cfg.weight_decay as f32,
        ..Default::default()
    };
    let end = opts.stop_after.map_or(cfg.steps, |s| s.min(cfg.steps));
    let bar = progress_bar(opts.progress, start, cfg.steps);
    let bs = cfg.batch_size;
    let started = Instant::now();
    let obj = ValidationObject {
        frame,
        points: &points,
        diameter,
        symmetric,
        camera,
    };
    let mut last_val = log.rows.iter().rev().find_map(|r| r.validation);
    let mut step = start;
    // The weights after the schedule's last step, once it is done.
    let mut final_weights = None;
    while step < end {
        step += 1;
        let t0 = Instant::now();
        let batch = CropBatch::new(&sampler.sample(cfg.seed, (step - 1) * bs as u64, bs)?);
        let lr = cfg.lr_at(step);
        let loss = net.train_step(
            &batch.input,
            bs,
            &batch.targets(),
            cfg.alpha as f32,
            &adam,
            lr as f32,
            step,
        )?;
        if !loss.total.is_finite() {
            return Err(TrainError::Config(format!(
                "the loss is {} at step {step}; lower lr ({lr})",
                loss.total
            )));
        }
        let mut row = LogRow {
            step,
            loss: loss.total,
            dice: loss.dice,
            ce: loss.ce,
            lr,
            samples_per_s: bs as f64 / t0.elapsed().as_secs_f64(),
            validation: None,
        };
        let last = step == cfg.steps;
        let validating = step % cfg.validation_every == 0 || last;
        let checkpointing = step % cfg.checkpoint_every == 0 || last;
        let averaging = cfg.average.is_some_and(|a| a.takes(step));
        // One readback of the weights for whatever this step needs them for.
        let weights = if validating || checkpointing || averaging {
            Some(net.export()?)
        } else {
            None
        };
        if let (true, Some(w)) = (averaging, &weights) {
            match &mut average {
                Some(m) => m.add(w)?,
                None => average = Some(WeightMean::new(w.clone())),
            }
        }
        if let (true, Some(w)) = (validating, &weights) {
            let mut inf = Cenet::new(ctx.clone(), w)?;
            let m = validate(&mut inf, &val_set, &obj)?;
            row.validation = Some(m);
            last_val = Some(m);
            crate::average::write_validation(&opts.out.join("validation.json"), step, None, &m)?;
        }
        log.rows.push(row);
        if let Some(b) = &bar {
            b.set_position(step);
            let v = last_val.map_or(String::new(), |v| {
                format!(" | val iou {:.3} add {:.2}", v.mask_iou, v.add_recall)
            });
            b.set_message(format!("loss {:.4}{v}", loss.total));
        }
        if let (true, Some(w)) = (checkpointing, weights) {
            let ck = Checkpoint {
                step,
                train_config: cfg_json.clone(),
                weights: w,
                adam: net.optimizer_state()?,
                average: average.clone(),
            };
            ck.save(&ckpt_path)?;
            if last {
                final_weights = Some(ck.weights);
            }
            log.save(&log_path)?;
            log.plot(&opts.out.join("curves.png"))?;
        }
    }
    if let Some(b) = &bar {
        b.finish();
    }
    let model = opts.out.join("model.safetensors");
    let mut averaged = None;
    let mut interpolated = None;
    if let Some(w) = final_weights {
        w.save(&model)?;
        if let Some(a) = &average {
            let p = opts.out.join("model_average.safetensors");
            a.mean.save(&p)?;
            let mut inf = Cenet::new(ctx.clone(), &a.mean)?;
            let m = validate(&mut inf, &val_set, &obj)?;
            let v = opts.out.join("validation_average.json");
            crate::average::write_validation(&v, step, Some(a.count), &m)?;
            averaged = Some((p, a.count, m));
        }
        if let Some(alpha) = cfg.interpolate_start {
            let end = average.as_ref().map_or(&w, |a| &a.mean);
            let mixed = crate::average::interpolate(&initial_weights(cfg)?, end, alpha)?;
            let p = opts.out.join("model_interpolated.safetensors");
            mixed.save(&p)?;
            let mut inf = Cenet::new(ctx.clone(), &mixed)?;
            let m = validate(&mut inf, &val_set, &obj)?;
            let v = opts.out.join("validation_interpolated.json");
            crate::average::write_validation(&v, step, None, &m)?;
            interpolated = Some((p, m));
        }
    }
    let steps_run = step - start;
    let k = (log.rows.len() / 5).clamp(1, 20);
    let mean = |r: &[LogRow]| r.iter().map(|r| r.loss).sum::<f64>() / r.len().max(1) as f64;
    Ok(TrainSummary {
        step,
        steps_run,
        samples_per_s: (steps_run as usize * bs) as f64 / started.elapsed().as_secs_f64(),
        first_loss: log.rows.first().map_or(f64::NAN, |r| r.loss),
        last_loss: log.rows.last().map_or(f64::NAN, |r| r.loss),
        first_mean_loss: mean(&log.rows[..k.min(log.rows.len())]),
        last_mean_loss: mean(&log.rows[log.rows.len().saturating_sub(k)..]),
        validation: last_val,
        model,
        average: averaged,
        interpolated,
    })
}

/// The models of a run: the object first (the sampler's target), then the occluders.
pub fn run_models(cfg: &TrainConfig) -> Result<Vec<LoadedModel>, TrainError> {
    let mut ids = vec![cfg.object];
    let occluders = match &cfg.occluders {
        Some(o) => o.clone(),
        None => model_ids(&cfg.models)?,
    };
    ids.extend(occluders.into_iter().filter(|&i| i != cfg.object));
    load_synth_models(&cfg.models, &ids)
}

/// The crop sampler of a run over `models` (from [`run_models`]) and its backgrounds.
pub fn run_sampler(
    ctx: Arc<GpuContext>,
    cfg: &TrainConfig,
    models: Vec<LoadedModel>,
) -> Result<CropSampler, TrainError> {
    let backgrounds = match &cfg.backgrounds {
        Some(d) => Backgrounds::from_dir(d)?,
        None => Backgrounds::procedural(),
    };
    let models = models.into_iter().map(|l| l.model).collect();
    Ok(CropSampler::new(
        ctx,
        models,
        backgrounds,
        sampler_config(cfg)?,
    )?)
}

/// The weights a fresh run starts from: `init_weights`, or initialised from the seed, then the
/// pretrained encoder where the config names one. `init_weights` may differ from the config's
/// network in the crop size alone (a later stage at larger crops, as the paper's 128 × 128 of
/// its implementation details): every layer is a convolution, so no tensor depends on it,
/// which is checked.
pub fn initial_weights(cfg: &TrainConfig) -> Result<CenetWeights, TrainError> {
    let mut w = match &cfg.init_weights {
        Some(p) => {
            let mut w = CenetWeights::load(p)?;
            if w.config != cfg.network {
                let resized = dpod_cenet::CenetConfig {
                    input_size: cfg.network.input_size,
                    ..w.config.clone()
                };
                if resized != cfg.network {
                    return Err(TrainError::Config(format!(
                        "init_weights {} has network {:?}, the config asks for {:?}",
                        p.display(),
                        w.config,
                        cfg.network
                    )));
                }
                // Read again as the config's network: the file must hold exactly its tensors.
                let carried = CenetWeights::load_with_config(p, &cfg.network)?;
                eprintln!(
                    "init_weights {}: {} px crops, trained on from {} px",
                    p.display(),
                    cfg.network.input_size,
                    w.config.input_size
                );
                w = carried;
            }
            w
        }
        None => CenetWeights::init(&cfg.network, cfg.seed, InitMode::Kaiming)?,
    };
    if let Some(p) = &cfg.pretrained_encoder {
        w.load_encoder(p)?;
    }
    Ok(w)
}

/// `weights` uploaded for training, the config's layers frozen.
pub fn run_network(
    ctx: Arc<GpuContext>,
    cfg: &TrainConfig,
    weights: &CenetWeights,
) -> Result<TrainableCenet, TrainError> {
    let mut net = TrainableCenet::new(ctx, weights)?;
    let frozen = net.freeze(&cfg.frozen);
    if !cfg.frozen.is_empty() && frozen == 0 {
        return Err(TrainError::Config(format!(
            "frozen prefixes {:?} match no layer",
            cfg.frozen
        )));
    }
    Ok(net)
}

/// A resumed run may end at any step from its checkpoint's on, not before.
pub(crate) fn check_resume_steps(steps: u64, ck_step: u64, ckpt: &Path) -> Result<(), TrainError> {
    if steps < ck_step {
        return Err(TrainError::Config(format!(
            "steps {steps} is below step {ck_step} of {}: a resumed run can only continue \
             (ask for at least {ck_step} steps)",
            ckpt.display()
        )));
    }
    Ok(())
}

pub(crate) fn progress_bar(show: bool, start: u64, total: u64) -> Option<indicatif::ProgressBar> {
    if !show {
        return None;
    }
    let b = indicatif::ProgressBar::new(total);
    b.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} eta {eta} {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    b.set_position(start);
    Some(b)
}
