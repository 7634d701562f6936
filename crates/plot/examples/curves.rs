//! Writes a grid of example training-curve charts: `cargo run -p dpod-plot --example curves --
//! out.png`.
use dpod_plot::{charts_grid, line_chart, save_png_atomic, Series};

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "curves.png".into());
    let train: Vec<_> = (0..200)
        .map(|i| {
            (
                i as f64,
                2.0 * (-(i as f64) / 40.0).exp() + 0.05 * ((i as f64) * 0.7).sin().abs(),
            )
        })
        .collect();
    let val: Vec<_> = (0..20)
        .map(|i| ((i * 10) as f64, 2.2 * (-(i as f64) / 4.5).exp() + 0.1))
        .collect();
    let series = [
        Series::new("train loss", train, [31, 119, 180]),
        Series::new("val loss", val, [214, 39, 40]),
    ];
    let lr: Vec<_> = (1..200)
        .map(|i| (i as f64, 1e-3 * 0.98f64.powi(i)))
        .collect();
    let charts = [
        line_chart("Loss (CE + Dice)", "epoch", &series, false, 640, 400),
        line_chart("Loss, log scale", "epoch", &series, true, 640, 400),
        line_chart(
            "Learning rate",
            "step",
            &[Series::new("lr", lr, [44, 160, 44])],
            true,
            640,
            400,
        ),
        line_chart("No data", "x", &[], false, 640, 400),
    ];
    let grid = charts_grid(&charts, 2);
    save_png_atomic(&grid, std::path::Path::new(&path)).expect("saving the chart");
    println!("wrote {path}");
}
