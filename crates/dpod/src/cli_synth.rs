//! `dpod synth` and `dpod demo-object`.
use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use dpod::mesh::{Mesh, ModelInfo};
use dpod::synth::{synthesize, SynthConfig};

#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  dpod synth --models assets/demo/models --out /tmp/demo_synth --images 20 --seed 1"
)]
pub struct SynthArgs {
    /// Folder with obj_NNNNNN.ply models (and models_info.json; computed from the meshes if absent).
    #[arg(long)]
    models: PathBuf,
    /// Output dataset folder (BOP layout, scene 000000 of the split).
    #[arg(long)]
    out: PathBuf,
    /// Number of images.
    #[arg(long, default_value_t = 10)]
    images: usize,
    /// Objects per image (ids drawn at random from the models, repeats allowed).
    #[arg(long, default_value_t = 3)]
    objects_per_image: usize,
    /// Only these object ids (comma separated).
    #[arg(long, value_delimiter = ',')]
    obj_ids: Vec<u32>,
    /// Split folder name.
    #[arg(long, default_value = "test")]
    split: String,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder of background photos (e.g. ../shared/data/backgrounds); procedural otherwise.
    #[arg(long)]
    backgrounds: Option<PathBuf>,
    /// One static scene for all images, the camera rotated about it by up to DEG degrees
    /// (a calibrated multi-view sequence: scene_camera.json gets cam_R_w2c / cam_t_w2c).
    #[arg(long, value_name = "DEG")]
    static_scene: Option<f64>,
}

/// Reads every `obj_NNNNNN.ply` of a folder, with `models_info.json` when present.
pub fn load_model_folder(
    dir: &std::path::Path,
    only: &[u32],
) -> Result<(BTreeMap<u32, Mesh>, BTreeMap<u32, ModelInfo>)> {
    let mut meshes = BTreeMap::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let path = entry?.path();
        let name = path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        let Some(id) = name
            .strip_prefix("obj_")
            .and_then(|s| s.strip_suffix(".ply"))
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        if only.is_empty() || only.contains(&id) {
            meshes.insert(id, dpod::mesh::load_mesh(&path)?);
        }
    }
    if meshes.is_empty() {
        bail!("no obj_NNNNNN.ply models in {}", dir.display());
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

pub fn run(args: &SynthArgs) -> Result<()> {
    let ctx = dpod::gpu::GpuContext::shared()?;
    let (meshes, infos) = load_model_folder(&args.models, &args.obj_ids)?;
    let cfg = SynthConfig {
        images: args.images,
        objects_per_image: args.objects_per_image,
        seed: args.seed,
        backgrounds: args.backgrounds.clone(),
        static_scene_max_angle: args.static_scene,
        ..Default::default()
    };
    let started = std::time::Instant::now();
    synthesize(
        &ctx,
        &meshes,
        &infos,
        &cfg,
        &args.out,
        &args.split,
        |done, all| {
            eprint!("\rsynth: {done}/{all} images");
        },
    )?;
    eprintln!();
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
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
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

#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  dpod synth-crops --models assets/demo/models --out /tmp/crops --count 16"
)]
pub struct SynthCropsArgs {
    /// Folder with obj_NNNNNN.ply models (and models_info.json).
    #[arg(long)]
    models: PathBuf,
    /// Output folder: NNNNNN_input.png, NNNNNN_mask.png, NNNNNN_nocs.png per sample.
    #[arg(long)]
    out: PathBuf,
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
    /// Crop size.
    #[arg(long, default_value_t = 128)]
    size: u32,
    /// Camera elevations LOW HIGH (degrees above the model's xy plane): view-sphere rotations,
    /// as `sampler.rotations` of a training config; uniform rotations otherwise.
    #[arg(long, num_args = 2, value_names = ["LOW", "HIGH"])]
    elevation: Option<Vec<f64>>,
    /// With --elevation: the largest roll about the optical axis, degrees.
    #[arg(long, default_value_t = 180.0, requires = "elevation")]
    roll: f64,
}

/// Dumps CENet training crops as PNGs so a person can inspect them.
pub fn run_synth_crops(args: &SynthCropsArgs) -> Result<()> {
    use dpod::synth_crops::{
        Backgrounds, CropSampler, CropSamplerConfig, Modality, RotationPrior, SynthModel,
    };
    let ctx = dpod::gpu::GpuContext::shared()?;
    let (meshes, infos) = load_model_folder(&args.models, &[])?;
    let modality = match args.modality.as_str() {
        "rgb" => Modality::Rgb,
        "depth" => Modality::Depth,
        other => bail!("--modality must be rgb or depth, not {other:?}"),
    };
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
    let rotations = match &args.elevation {
        Some(e) => RotationPrior::ViewSphere {
            elevation: (e[0], e[1]),
            roll: args.roll,
        },
        None => RotationPrior::Uniform,
    };
    rotations.validate().map_err(anyhow::Error::msg)?;
    let cfg = CropSamplerConfig {
        size: args.size,
        modality,
        rotations,
        ..Default::default()
    };
    let mut sampler = CropSampler::new(ctx, models, backgrounds, cfg)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let s = args.size;
    let mut done = 0;
    while done < args.count {
        let n = (args.count - done).min(32);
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
