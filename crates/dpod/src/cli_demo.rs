//! `dpod demo`: the bundled demo object, end to end (see `dpod::demo`).
use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

#[derive(Args)]
#[command(
    after_help = "Example (from the repository root):\n  cargo run --release -- demo\n  \
    dpod demo --images 8 --out /tmp/demo"
)]
pub struct DemoArgs {
    /// The demo object's models folder.
    #[arg(long, default_value = "assets/demo/models")]
    models: PathBuf,
    /// Networks config: object id → trained CENet.
    #[arg(long, default_value = "assets/demo/cenet/networks.json")]
    networks: PathBuf,
    /// Output folder: the rendered dataset, results.csv, overlay PNGs.
    #[arg(long, default_value = "demo-out")]
    out: PathBuf,
    /// Images to render (1..=1000000).
    #[arg(long, default_value_t = 4)]
    images: usize,
    /// Instances of the object per image (1..=128).
    #[arg(long, default_value_t = 2)]
    objects: usize,
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// rgb (PnP-RANSAC), rgb-dkabsch (correspondences lifted with the rendered depth,
    /// Kabsch-RANSAC) or both.
    #[arg(long, default_value = "both")]
    variant: String,
    /// `none` or `icp` (point-to-plane ICP of each pose against the rendered depth).
    #[arg(long, default_value = "none")]
    refine: String,
    /// `gt` (the rendered objects' visible boxes) or `builtin` (the detector of the networks
    /// config).
    #[arg(long, default_value = "gt")]
    detections: String,
}

pub fn run(args: &DemoArgs) -> Result<()> {
    use dpod::pipeline::Variant;
    let variants = match args.variant.as_str() {
        "rgb" => vec![Variant::Rgb],
        "rgb-dkabsch" => vec![Variant::RgbDKabsch],
        "both" => vec![Variant::Rgb, Variant::RgbDKabsch],
        v => anyhow::bail!("--variant must be rgb, rgb-dkabsch or both, not {v:?}"),
    };
    let icp = match args.refine.as_str() {
        "none" => false,
        "icp" => true,
        r => anyhow::bail!("--refine must be none or icp, not {r:?}"),
    };
    let builtin_detector = match args.detections.as_str() {
        "gt" => false,
        "builtin" => true,
        d => anyhow::bail!("--detections must be gt or builtin, not {d:?}"),
    };
    use crate::cli_synth::{check_count, check_dir, check_file, MAX_IMAGES};
    check_count("--images", args.images, 1, MAX_IMAGES)?;
    check_count(
        "--objects",
        args.objects,
        1,
        dpod::render::MAX_INSTANCES_PER_VIEW,
    )?;
    check_dir("--models", &args.models)?;
    check_file("--models", &args.models.join("models_info.json"))?;
    check_file("--networks", &args.networks)?;
    dpod::outputs::prepare_dir("--out", &args.out)?;
    let ctx = dpod::gpu::GpuContext::shared()?;
    eprintln!(
        "demo on {}: rendering {} images of the demo object",
        ctx.adapter, args.images
    );
    for variant in variants {
        let name = if variant == Variant::Rgb {
            "rgb"
        } else {
            "rgb-dkabsch"
        };
        let cfg = dpod::demo::DemoConfig {
            models: args.models.clone(),
            networks: args.networks.clone(),
            out: args.out.join(name),
            images: args.images,
            objects_per_image: args.objects,
            seed: args.seed,
            variant,
            icp,
            builtin_detector,
        };
        let r = dpod::demo::run_demo(&ctx, &cfg)?;
        println!("\nvariant {name}:");
        println!("image  object  rot err (deg)  trans err (mm)  ADD (mm)  ADD < 0.1 d");
        for i in &r.instances {
            match i.errors {
                Some((re, te, add)) => println!(
                    "{:5}  {:6}  {:13.2}  {:14.1}  {:8.1}  {}",
                    i.im_id,
                    i.obj_id,
                    re,
                    te,
                    add,
                    if add < 0.1 * i.diameter { "yes" } else { "no" }
                ),
                None => println!("{:5}  {:6}  no pose", i.im_id, i.obj_id),
            }
        }
        let t = &r.times;
        println!(
            "{name}: ADD(-S) recall {:.3}, AR {:.3} ({}), {:.0} ms per image (pipeline {:.0} ms)",
            r.report.add_recall,
            r.report.ar,
            r.report.ar_label,
            1e3 * (t.load + t.detect + t.pipeline + t.refine) / t.images.max(1) as f64,
            1e3 * t.pipeline / t.images.max(1) as f64
        );
        println!(
            "overlays (estimate blue, ground truth green): {}",
            cfg.out.display()
        );
    }
    Ok(())
}
