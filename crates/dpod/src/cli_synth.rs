//! `dpod synth`, `dpod synth-crops` and `dpod demo-object`, and the argument checks the
//! other commands share: every option is checked before any GPU work, and errors name the
//! option and the value.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use dpod::mesh::{Mesh, ModelInfo};
use dpod::synth::{synthesize, SynthConfig};

/// The most images `dpod synth` / `dpod demo` write: BOP image ids have six digits.
pub(crate) const MAX_IMAGES: usize = 1_000_000;

/// `value` must lie in `lo..=hi`.
pub(crate) fn check_count(option: &str, value: usize, lo: usize, hi: usize) -> Result<()> {
    if value < lo || value > hi {
        bail!("{option} must be in {lo}..={hi}, not {value}");
    }
    Ok(())
}

/// `path` must be an existing folder.
pub(crate) fn check_dir(option: &str, path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => bail!("{option} {} is a file, not a folder", path.display()),
        Err(e) => bail!("{option} {}: {e}", path.display()),
    }
}

/// `path` must be an existing file.
pub(crate) fn check_file(option: &str, path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(_) => bail!("{option} {} is a folder, not a file", path.display()),
        Err(e) => bail!("{option} {}: {e}", path.display()),
    }
}

/// A background-photo folder must exist and hold at least one JPEG or PNG.
pub(crate) fn check_backgrounds(option: &str, dir: &Path) -> Result<()> {
    check_dir(option, dir)?;
    let photos = dpod::synth_crops::list_images(dir).with_context(|| option.to_string())?;
    if photos.is_empty() {
        bail!(
            "{option} {} holds no JPEG or PNG images (leave {option} out for procedural \
             backgrounds)",
            dir.display()
        );
    }
    Ok(())
}

/// `value` must be a finite angle in `(0, hi]` (`open_zero`) or `[0, hi]` degrees.
fn check_angle(option: &str, value: f64, open_zero: bool, hi: f64) -> Result<()> {
    let ok = value.is_finite() && value <= hi && if open_zero { value > 0.0 } else { value >= 0.0 };
    if !ok {
        let lo = if open_zero { "(0" } else { "[0" };
        bail!("{option} must be a finite angle in {lo}, {hi}] degrees, not {value}");
    }
    Ok(())
}

/// The ids of every `obj_NNNNNN.ply` of a folder, ascending.
fn model_ids(dir: &Path) -> Result<Vec<u32>> {
    dpod::mesh::model_ids(dir).with_context(|| format!("reading {}", dir.display()))
}

/// Checks `--models` and `--obj-ids` (every id must have a model) without loading a mesh.
pub(crate) fn check_models(option: &str, dir: &Path, only: &[u32]) -> Result<Vec<u32>> {
    check_dir(option, dir)?;
    let ids = model_ids(dir)?;
    if ids.is_empty() {
        bail!("{option} {}: no obj_NNNNNN.ply models there", dir.display());
    }
    let list = ids
        .iter()
        .map(|i| i.to_string())
        .collect::<Vec<_>>()
        .join(", ");
    for id in only {
        if !ids.contains(id) {
            bail!(
                "--obj-ids {id}: no obj_{id:06}.ply in {}; the models there are {list}",
                dir.display()
            );
        }
    }
    Ok(ids)
}

#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  dpod synth --models assets/demo/models --out /tmp/demo_synth --images 20 --seed 1\n\n\
    --out must be empty or new: dpod synth refuses a folder that holds anything. With \
    --overwrite it first deletes a dataset an earlier dpod synth wrote there (camera.json, \
    test_targets_bop19.json, models/ and the split folders holding scene 000000); a folder \
    holding anything else is still refused, and nothing is deleted. A synth that fails \
    removes the partial dataset it wrote."
)]
pub struct SynthArgs {
    /// Folder with obj_NNNNNN.ply models (and models_info.json; computed from the meshes if absent).
    #[arg(long)]
    models: PathBuf,
    /// Output dataset folder (BOP layout, scene 000000 of the split); must be empty or new.
    #[arg(long)]
    out: PathBuf,
    /// Replace the dataset an earlier `dpod synth` wrote to --out (only such a dataset: any
    /// other file there makes synth refuse).
    #[arg(long)]
    overwrite: bool,
    /// Number of images (1..=1000000).
    #[arg(long, default_value_t = 10)]
    images: usize,
    /// Objects per image (1..=128; ids drawn at random from the models, repeats allowed).
    #[arg(long, default_value_t = 3)]
    objects_per_image: usize,
    /// Only these object ids (comma separated).
    #[arg(long, value_delimiter = ',')]
    obj_ids: Vec<u32>,
    /// Split folder name (letters, digits, '_' and '-').
    #[arg(long, default_value = "test")]
    split: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder of background photos (e.g. ../shared/data/backgrounds); procedural otherwise.
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// One static scene for all images, the camera rotated about it by up to DEG degrees,
    /// 0 < DEG <= 180 (a calibrated multi-view sequence: scene_camera.json gets cam_R_w2c /
    /// cam_t_w2c).
    #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
    static_scene: Option<f64>,
}

/// Reads every `obj_NNNNNN.ply` of a folder (only the ids of `only` when it is not empty), with
/// `models_info.json` when present.
pub fn load_model_folder(
    dir: &Path,
    only: &[u32],
) -> Result<(BTreeMap<u32, Mesh>, BTreeMap<u32, ModelInfo>)> {
    let ids = check_models("--models", dir, only)?;
    let mut meshes = BTreeMap::new();
    for id in ids {
        if only.is_empty() || only.contains(&id) {
            let path = dir.join(format!("obj_{id:06}.ply"));
            meshes.insert(id, dpod::mesh::load_mesh(&path)?);
        }
    }
    let info_path = dir.join("models_info.json");
    let mut infos = if info_path.exists() {
        dpod::mesh::load_models_info(&info_path)?
    } else {
        BTreeMap::new()
    };
    for (id, mesh) in &meshes {
        infos
            .entry(*id)
            .or_insert_with(|| ModelInfo::from_mesh(mesh));
    }
    Ok((meshes, infos))
}

/// Names `dpod synth` writes at the top of a dataset (besides the split folders).
const SYNTH_FILES: [&str; 2] = ["camera.json", "test_targets_bop19.json"];
/// Names `dpod synth` writes in a split's scene folder `000000`.
const SYNTH_SCENE: [&str; 7] = [
    "rgb",
    "depth",
    "mask",
    "mask_visib",
    "scene_gt.json",
    "scene_camera.json",
    "scene_gt_info.json",
];

/// A temporary of an atomic write of one of `names` (`.NAME.PID.N.tmp`) or a write probe.
fn is_temporary(name: &str, names: &[&str]) -> bool {
    name.starts_with(".dpod-write-")
        || (name.ends_with(".tmp") && names.iter().any(|n| name.starts_with(&format!(".{n}."))))
}

fn entry_names(dir: &Path) -> Result<Vec<(String, bool)>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let e = e.with_context(|| format!("reading {}", dir.display()))?;
        let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
        out.push((e.file_name().to_string_lossy().into_owned(), is_dir));
    }
    out.sort();
    Ok(out)
}

/// What an earlier `dpod synth` wrote to `out`: the top-level entries to delete. Fails,
/// naming the first one, when `out` holds anything synth does not write.
fn synth_dataset_entries(out: &Path) -> Result<Vec<PathBuf>> {
    let foreign = |p: &Path| -> anyhow::Error {
        anyhow::anyhow!(
            "--out {} holds {}, which dpod synth does not write: --overwrite only replaces a \
             dataset of dpod synth; move it away or choose another --out",
            out.display(),
            p.display()
        )
    };
    let mut remove = Vec::new();
    for (name, is_dir) in entry_names(out)? {
        let path = out.join(&name);
        let ok = if !is_dir {
            SYNTH_FILES.contains(&name.as_str()) || is_temporary(&name, &SYNTH_FILES)
        } else if name == "models" {
            for (n, d) in entry_names(&path)? {
                let model = n.starts_with("obj_") && n.ends_with(".ply");
                if d || !(model || n == "models_info.json" || n.ends_with(".tmp")) {
                    return Err(foreign(&path.join(n)));
                }
            }
            true
        } else {
            // A split folder: scene 000000 only, holding synth's names only.
            for (n, d) in entry_names(&path)? {
                if !(d && n == "000000") {
                    return Err(foreign(&path.join(n)));
                }
                let scene = path.join(&n);
                for (s, sd) in entry_names(&scene)? {
                    let known = SYNTH_SCENE.contains(&s.as_str()) && (sd != s.ends_with(".json"));
                    if !(known || (!sd && is_temporary(&s, &SYNTH_SCENE))) {
                        return Err(foreign(&scene.join(s)));
                    }
                    if sd {
                        for (f, fd) in entry_names(&scene.join(&s))? {
                            if fd || !(f.ends_with(".png") || f.ends_with(".tmp")) {
                                return Err(foreign(&scene.join(&s).join(f)));
                            }
                        }
                    }
                }
            }
            true
        };
        if !ok {
            return Err(foreign(&path));
        }
        remove.push(path);
    }
    Ok(remove)
}

fn remove_entries(entries: &[PathBuf]) -> Result<()> {
    for p in entries {
        let r = if p.is_dir() {
            std::fs::remove_dir_all(p)
        } else {
            std::fs::remove_file(p)
        };
        r.with_context(|| format!("--overwrite: removing {}", p.display()))?;
    }
    Ok(())
}

/// `inner` lies inside `outer` (both existing).
fn is_inside(inner: &Path, outer: &Path) -> bool {
    match (inner.canonicalize(), outer.canonicalize()) {
        (Ok(i), Ok(o)) => i.starts_with(o),
        _ => false,
    }
}

/// Checks every option of `dpod synth` (nothing is written): the entries an `--overwrite`
/// will delete.
fn check_synth_args(args: &SynthArgs) -> Result<Vec<PathBuf>> {
    check_count("--images", args.images, 1, MAX_IMAGES)?;
    check_count(
        "--objects-per-image",
        args.objects_per_image,
        1,
        dpod::render::MAX_INSTANCES_PER_VIEW,
    )?;
    if let Some(deg) = args.static_scene {
        check_angle("--static-scene", deg, true, 180.0)?;
    }
    let split_ok = !args.split.is_empty()
        && args.split != "models"
        && args
            .split
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if !split_ok {
        bail!(
            "--split must be a folder name of letters, digits, '_' and '-' other than \
             \"models\", not {:?}",
            args.split
        );
    }
    check_models("--models", &args.models, &args.obj_ids)?;
    if let Some(b) = &args.backgrounds {
        check_backgrounds("--backgrounds", b)?;
    }
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {} is a file, not a folder", args.out.display());
    }
    let existing = if args.out.is_dir() {
        entry_names(&args.out)?
            .into_iter()
            .filter(|(n, _)| !n.starts_with(".dpod-write-"))
            .collect()
    } else {
        Vec::new()
    };
    if existing.is_empty() {
        return Ok(Vec::new());
    }
    if !args.overwrite {
        bail!(
            "--out {} is not empty (it holds {}{}): dpod synth writes into an empty or new \
             folder; pass --overwrite to replace a dataset an earlier dpod synth wrote there",
            args.out.display(),
            existing[0].0,
            if existing.len() > 1 { ", …" } else { "" }
        );
    }
    for (option, input) in [
        ("--models", Some(&args.models)),
        ("--backgrounds", args.backgrounds.as_ref()),
    ] {
        if let Some(p) = input {
            if is_inside(p, &args.out) {
                bail!(
                    "{option} {} lies inside --out {}, which --overwrite would delete: copy it \
                     elsewhere first",
                    p.display(),
                    args.out.display()
                );
            }
        }
    }
    synth_dataset_entries(&args.out)
}

pub fn run(args: &SynthArgs) -> Result<()> {
    let old = check_synth_args(args)?;
    dpod::outputs::prepare_dir("--out", &args.out)?;
    let (meshes, infos) = load_model_folder(&args.models, &args.obj_ids)?;
    let cfg = SynthConfig {
        images: args.images,
        objects_per_image: args.objects_per_image,
        seed: args.seed,
        backgrounds: args.backgrounds.clone(),
        static_scene_max_angle: args.static_scene,
        ..Default::default()
    };
    cfg.validate()?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    // Only now, with everything checked and the GPU up, the old dataset goes.
    remove_entries(&old)?;
    let started = std::time::Instant::now();
    let result = synthesize(
        &ctx,
        &meshes,
        &infos,
        &cfg,
        &args.out,
        &args.split,
        |done, all| {
            eprint!("\rsynth: {done}/{all} images");
        },
    );
    eprintln!();
    if let Err(e) = result {
        // No partial dataset stays behind: everything in --out is this run's.
        if let Ok(partial) = synth_dataset_entries(&args.out) {
            let _ = remove_entries(&partial);
        }
        return Err(e.context(format!(
            "synthesizing into {} (the partial dataset was removed)",
            args.out.display()
        )));
    }
    println!(
        "wrote {} images of {} objects to {} in {:.1} s",
        args.images,
        meshes.len(),
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

#[derive(clap::Args)]
#[command(after_help = "Example:\n  dpod demo-object --out assets/demo/models")]
pub struct DemoObjectArgs {
    /// Output models folder (obj_000001.ply and models_info.json are written there).
    #[arg(long, default_value = "assets/demo/models")]
    out: PathBuf,
}

/// Writes the procedural demo object (see `dpod_mesh::primitives::demo_object`).
pub fn run_demo_object(args: &DemoObjectArgs) -> Result<()> {
    dpod::outputs::prepare_dir("--out", &args.out)?;
    let mesh = dpod::mesh::primitives::demo_object();
    let path = args.out.join("obj_000001.ply");
    dpod::mesh::write_ply_binary(&mesh, &path)?;
    let mut infos = BTreeMap::new();
    infos.insert(1, ModelInfo::from_mesh(&mesh));
    dpod::mesh::write_models_info(&args.out.join("models_info.json"), &infos)?;
    println!(
        "wrote {} ({} vertices, {} triangles, diameter {:.1} mm)",
        path.display(),
        mesh.positions.len(),
        mesh.triangles.len(),
        infos[&1].diameter
    );
    Ok(())
}

/// The most samples `dpod synth-crops` writes.
const MAX_CROPS: usize = 1_000_000;
/// Crop sides `dpod synth-crops` accepts.
const CROP_SIZES: (u32, u32) = (16, 1024);

#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  dpod synth-crops --models assets/demo/models --out /tmp/crops --count 16\n  \
    dpod synth-crops --models assets/demo/models --out /tmp/crops --elevation 0 90 --roll 30\n  \
    dpod synth-crops --config assets/lmo/cenet/obj_000009/stage3.json --out /tmp/crops"
)]
pub struct SynthCropsArgs {
    /// Folder with obj_NNNNNN.ply models (and models_info.json).
    #[arg(long, required_unless_present = "config")]
    models: Option<PathBuf>,
    /// A CENet training config: the crops its run trains on (its object, occluders,
    /// backgrounds, crop size, modality and every `sampler` setting), instead of the options
    /// that describe them here.
    #[arg(
        long,
        conflicts_with_all = ["models", "backgrounds", "modality", "size", "elevation", "framing"]
    )]
    config: Option<PathBuf>,
    /// What the config trains: `cenet` crops, or `detect`, the detector's scenes (with
    /// `--config` only; written as NNNNNN.png, NNNNNN_boxes.png with the labelled boxes in
    /// green and the visible but unlabelled objects in grey, and `boxes.json`).
    #[arg(long, value_enum, default_value = "cenet", requires = "config")]
    task: crate::cli_train::Task,
    /// Output folder: NNNNNN_input.png, NNNNNN_mask.png, NNNNNN_nocs.png per sample.
    #[arg(long)]
    out: PathBuf,
    /// Number of samples (1..=1000000).
    #[arg(long, default_value_t = 16)]
    count: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder of background photos; procedural backgrounds otherwise.
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// rgb or depth.
    #[arg(long, default_value = "rgb")]
    modality: String,
    /// Crop size, pixels (16..=1024).
    #[arg(long, default_value_t = 128)]
    size: u32,
    /// Camera elevations LOW HIGH (degrees above the model's xy plane, -90 <= LOW <= HIGH <=
    /// 90): view-sphere rotations, as `sampler.rotations` of a training config; uniform
    /// rotations otherwise.
    #[arg(long, num_args = 2, value_names = ["LOW", "HIGH"], allow_negative_numbers = true)]
    elevation: Option<Vec<f64>>,
    /// With --elevation: the largest roll about the optical axis, degrees (0..=180).
    #[arg(
        long,
        default_value_t = 180.0,
        requires = "elevation",
        allow_negative_numbers = true
    )]
    roll: f64,
    /// The box the crops are squared around, as `sampler.framing` of a training config: the
    /// target's whole projected box, or the box of its visible pixels after occlusion.
    #[arg(long, value_enum, default_value = "whole")]
    framing: Framing,
}

/// `--framing` of `dpod synth-crops`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Framing {
    Whole,
    Visible,
}

/// Checks every option of `dpod synth-crops` (nothing is written).
fn check_synth_crops_args(args: &SynthCropsArgs) -> Result<dpod::synth_crops::Modality> {
    use dpod::synth_crops::Modality;
    check_count("--count", args.count, 1, MAX_CROPS)?;
    let modality = match args.modality.as_str() {
        "rgb" => Modality::Rgb,
        "depth" => Modality::Depth,
        other => bail!("--modality must be rgb or depth, not {other:?}"),
    };
    if args.size < CROP_SIZES.0 || args.size > CROP_SIZES.1 {
        bail!(
            "--size must be in {}..={} pixels, not {}",
            CROP_SIZES.0,
            CROP_SIZES.1,
            args.size
        );
    }
    if let Some(e) = &args.elevation {
        let ok = e.len() == 2
            && e.iter()
                .all(|v| v.is_finite() && (-90.0..=90.0).contains(v))
            && e[0] <= e[1];
        if !ok {
            let shown: Vec<String> = e.iter().map(|v| v.to_string()).collect();
            bail!(
                "--elevation must be LOW HIGH with -90 <= LOW <= HIGH <= 90 degrees, not {}",
                shown.join(" ")
            );
        }
        check_angle("--roll", args.roll, false, 180.0)?;
    }
    if let Some(m) = &args.models {
        check_models("--models", m, &[])?;
    }
    if let Some(b) = &args.backgrounds {
        check_backgrounds("--backgrounds", b)?;
    }
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {} is a file, not a folder", args.out.display());
    }
    Ok(modality)
}

/// Dumps CENet training crops as PNGs so a person can inspect them.
pub fn run_synth_crops(args: &SynthCropsArgs) -> Result<()> {
    use dpod::synth_crops::Modality;
    let modality = check_synth_crops_args(args)?;
    if args.task == crate::cli_train::Task::Detect {
        let config = args.config.as_deref().expect("clap requires --config");
        return write_detector_scenes(args, config);
    }
    let train_config = args
        .config
        .as_deref()
        .map(dpod_train::TrainConfig::load)
        .transpose()?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    let (mut sampler, s, modality) = match &train_config {
        Some(cfg) => {
            // Everything the config names is loaded before `--out` is touched.
            let models = dpod_train::run_models(cfg)?;
            let sampler = dpod_train::run_sampler(ctx.clone(), cfg, models)?;
            dpod::outputs::prepare_dir("--out", &args.out)?;
            let modality = sampler.config.modality;
            (sampler, cfg.network.input_size as u32, modality)
        }
        None => (
            option_sampler(ctx.clone(), args, modality)?,
            args.size,
            modality,
        ),
    };
    // Batches whose NOCS images (16 bytes a pixel) fit the device's storage-binding limit.
    let limit = ctx.limits.max_storage_buffer_binding_size as usize;
    let batch = (limit / (16 * (s * s) as usize)).clamp(1, 32);
    let mut done = 0;
    while done < args.count {
        let n = (args.count - done).min(batch);
        for (i, smp) in sampler
            .sample(args.seed, done as u64, n)?
            .iter()
            .enumerate()
        {
            let k = done + i;
            let input = match modality {
                Modality::Rgb => smp.rgb.clone(),
                Modality::Depth => smp
                    .input
                    .iter()
                    .flat_map(|v| [((v / 100.0).clamp(-1.0, 1.0) * 127.0 + 128.0) as u8; 3])
                    .collect(),
            };
            let img = |data: Vec<u8>| dpod::data::RgbImage {
                width: s,
                height: s,
                data,
            };
            dpod::data::save_rgb_png(&args.out.join(format!("{k:06}_input.png")), &img(input))?;
            dpod::data::save_mask_png(&args.out.join(format!("{k:06}_mask.png")), s, s, &smp.mask)?;
            let nocs = smp
                .nocs
                .iter()
                .flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
                .collect();
            dpod::data::save_rgb_png(&args.out.join(format!("{k:06}_nocs.png")), &img(nocs))?;
        }
        done += n;
        eprint!("\rsynth-crops: {done}/{}", args.count);
    }
    eprintln!();
    println!("wrote {} samples to {}", args.count, args.out.display());
    Ok(())
}

/// `dpod synth-crops --task detect`: `--count` training scenes of the detector config
/// `config` from `--seed`, the images, the images with their boxes drawn, and `boxes.json`
/// (per image: `boxes` as `[object id, x0, y0, x1, y1]`, `ignore` as `[x0, y0, x1, y1]`).
fn write_detector_scenes(args: &SynthCropsArgs, config: &Path) -> Result<()> {
    let cfg = dpod_train::DetectTrainConfig::load(config)?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    // Everything the config names is loaded before `--out` is touched.
    let mut sampler = dpod_train::scene_sampler(ctx, &cfg)?;
    dpod::outputs::prepare_dir("--out", &args.out)?;
    let (w, h) = (cfg.network.input_width, cfg.network.input_height);
    let mut listing = Vec::new();
    let mut done = 0;
    while done < args.count {
        let n = (args.count - done).min(8);
        for (i, smp) in sampler
            .sample(args.seed, done as u64, n)?
            .iter()
            .enumerate()
        {
            let k = done + i;
            let image = dpod::overlay::to_image(w, h, &smp.rgb)
                .context("a scene image of the wrong size")?;
            dpod_plot::save_png_atomic(&image, &args.out.join(format!("{k:06}.png")))?;
            let mut drawn = image;
            let rect = |img: &mut image::RgbImage, b: &[f32; 4], colour: [u8; 3]| {
                let (x0, y0) = (b[0].floor() as i64, b[1].floor() as i64);
                let (x1, y1) = (b[2].ceil() as i64, b[3].ceil() as i64);
                dpod_plot::draw_rect(
                    img,
                    x0,
                    y0,
                    (x1 - x0).max(1) as u32,
                    (y1 - y0).max(1) as u32,
                    colour,
                );
            };
            for b in &smp.ignore {
                rect(&mut drawn, b, [160, 160, 160]);
            }
            for (_, b) in &smp.boxes {
                rect(&mut drawn, b, [0, 255, 0]);
            }
            dpod_plot::save_png_atomic(&drawn, &args.out.join(format!("{k:06}_boxes.png")))?;
            listing.push(serde_json::json!({
                "image": k,
                "boxes": smp.boxes.iter().map(|(m, b)| {
                    serde_json::json!([cfg.objects[*m], b[0], b[1], b[2], b[3]])
                }).collect::<Vec<_>>(),
                "ignore": smp.ignore,
            }));
        }
        done += n;
        eprint!("\rsynth-crops: {done}/{}", args.count);
    }
    eprintln!();
    let json = serde_json::to_string_pretty(&listing).expect("boxes serialise");
    let path = args.out.join("boxes.json");
    dpod_mesh::write_atomic(&path, json.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {} scenes to {}", args.count, args.out.display());
    Ok(())
}

/// The crop sampler the options of `dpod synth-crops` describe (without `--config`).
fn option_sampler(
    ctx: std::sync::Arc<dpod::gpu::GpuContext>,
    args: &SynthCropsArgs,
    modality: dpod::synth_crops::Modality,
) -> Result<dpod::synth_crops::CropSampler> {
    use dpod::synth_crops::{
        Backgrounds, CropFraming, CropSampler, CropSamplerConfig, RotationPrior, SynthModel,
    };
    let models_dir = args
        .models
        .as_ref()
        .context("--models or --config is required")?;
    let rotations = match &args.elevation {
        Some(e) => RotationPrior::ViewSphere {
            elevation: (e[0], e[1]),
            roll: args.roll,
        },
        None => RotationPrior::Uniform,
    };
    rotations.validate().map_err(anyhow::Error::msg)?;
    dpod::outputs::prepare_dir("--out", &args.out)?;
    let (meshes, infos) = load_model_folder(models_dir, &[])?;
    let mut models = Vec::new();
    for (id, mesh) in meshes {
        let info = &infos[&id];
        let cont = info.continuous_symmetry_pairs();
        models.push(SynthModel {
            mesh,
            frame: dpod::render::NocsFrame {
                min: info.min,
                size: info.size.map(|s| if s > 0.0 { s } else { 1.0 }),
            },
            symmetries: dpod::geometry::Symmetries::from_bop(&info.symmetries_discrete, &cont)
                .with_context(|| format!("symmetries of object {id}"))?,
        });
    }
    let backgrounds = match &args.backgrounds {
        Some(dir) => Backgrounds::from_dir(dir)?,
        None => Backgrounds::procedural(),
    };
    let cfg = CropSamplerConfig {
        size: args.size,
        modality,
        rotations,
        framing: match args.framing {
            Framing::Whole => CropFraming::Whole,
            Framing::Visible => CropFraming::Visible,
        },
        ..Default::default()
    };
    Ok(CropSampler::new(ctx, models, backgrounds, cfg)?)
}
