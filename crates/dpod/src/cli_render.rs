//! `dpod render`: every ground-truth instance of one BOP image, written as images and BOP
//! gt-info so a person can look and a script can compare.
use std::path::PathBuf;

use anyhow::{Context, Result};
use dpod::data::BopDataset;
use dpod::render::{gt_info, RenderOptions, Renderer};
use dpod::render_image::{gt_view, open_scene, write_outputs};

#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  dpod render --dataset ../shared/data/lmo --split test --scene 2 --image 3 --out /tmp/render3"
)]
pub struct RenderArgs {
    /// BOP dataset folder (with models/ and the split folders).
    #[arg(long)]
    dataset: PathBuf,
    /// Split folder name.
    #[arg(long, default_value = "test")]
    split: String,
    /// Scene id.
    #[arg(long)]
    scene: u32,
    /// Image id.
    #[arg(long)]
    image: u32,
    /// Output folder (created).
    #[arg(long)]
    out: PathBuf,
    /// Drop triangles facing away from the camera.
    #[arg(long)]
    cull_back_faces: bool,
}

pub fn run(args: &RenderArgs) -> Result<()> {
    dpod::outputs::prepare_dir("--out", &args.out)?;
    let dataset = BopDataset::open(&args.dataset)?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    let (scene, models) = open_scene(&dataset, &args.split, args.scene, &ctx)?;
    let view = gt_view(&models, &scene, args.image)?;
    let mut renderer = Renderer::new(ctx.clone());
    let opts = RenderOptions {
        cull_back_faces: args.cull_back_faces,
        ..Default::default()
    };
    let started = std::time::Instant::now();
    let (image, stats) = gt_info(&mut renderer, &models.store, &view, &opts)
        .with_context(|| format!("rendering image {}", args.image))?;
    let elapsed = started.elapsed();
    write_outputs(&args.out, args.image, &image, &stats)?;
    println!(
        "rendered {} instances of image {} ({}x{}) in {:.1} ms on {}; wrote {}",
        view.instances.len(),
        args.image,
        view.width,
        view.height,
        elapsed.as_secs_f64() * 1e3,
        ctx.adapter.name,
        args.out.display()
    );
    for (k, s) in stats.iter().enumerate() {
        println!(
            "  instance {k}: bbox_obj {:?} px_count_all {} px_count_visib {} visib_fract {:.3}",
            s.bbox_obj, s.px_count_all, s.px_count_visib, s.visib_fract
        );
    }
    Ok(())
}
