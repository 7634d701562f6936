//! Pixel-level checks of the charts and primitives, and atomic saving.
use dpod_plot::{
    charts_grid, draw_line, draw_text, fill_rect, line_chart, save_png_atomic, text_size,
    ChartLayout, Series,
};
use image::{Rgb, RgbImage};

const RED: [u8; 3] = [220, 20, 30];
const BLUE: [u8; 3] = [20, 40, 210];

fn at(img: &RgbImage, p: (f32, f32)) -> [u8; 3] {
    img.get_pixel(p.0.floor() as u32, p.1.floor() as u32).0
}

fn count_color(img: &RgbImage, c: [u8; 3]) -> usize {
    img.pixels().filter(|p| p.0 == c).count()
}

#[test]
fn series_points_land_where_the_layout_says() {
    let pts = vec![(0.0, 1.0), (2.0, 4.0), (5.0, 2.0), (10.0, 0.5)];
    let series = [
        Series::new("train loss", pts.clone(), RED),
        Series::new("", vec![(1.0, 3.0), (9.0, 3.5)], BLUE),
    ];
    let (w, h) = (640, 400);
    let img = line_chart("Loss", "epoch", &series, false, w, h);
    assert_eq!(img.dimensions(), (w, h));
    let lay = ChartLayout::new("Loss", "epoch", &series, false, w, h);
    // The data range lies inside the axes.
    assert!(lay.x.min <= 0.0 && lay.x.max >= 10.0 && lay.y.min <= 0.5 && lay.y.max >= 4.0);
    assert!((4..=8).contains(&lay.x.ticks.len()) && (4..=8).contains(&lay.y.ticks.len()));
    for &(x, y) in &pts[..3] {
        let p = lay.to_pixel(x, y).unwrap();
        assert!(p.0 >= lay.left && p.0 <= lay.right && p.1 >= lay.top && p.1 <= lay.bottom);
        assert_eq!(at(&img, p), RED, "point ({x}, {y}) at {p:?}");
    }
    let p = lay.to_pixel(1.0, 3.0).unwrap();
    assert_eq!(at(&img, p), BLUE);
    // Midpoint of a segment is on the line too.
    let (a, b) = (
        lay.to_pixel(0.0, 1.0).unwrap(),
        lay.to_pixel(2.0, 4.0).unwrap(),
    );
    assert_eq!(at(&img, ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0)), RED);
    // A spot far from every curve is background or grid, not a series colour.
    let q = lay.to_pixel(9.0, 1.5).unwrap();
    assert!(![RED, BLUE].contains(&at(&img, q)));
    // The legend (top right) has a swatch for the named series only.
    let legend = |c| {
        let mut n = 0;
        for y in lay.top as u32..lay.top as u32 + 30 {
            for x in (lay.right as u32 - 120)..lay.right as u32 {
                n += (img.get_pixel(x, y).0 == c) as usize;
            }
        }
        n
    };
    assert!(legend(RED) > 10, "no red swatch");
    assert_eq!(legend(BLUE), 0, "swatch of an unnamed series");
    assert!(count_color(&img, BLUE) > 0);
}

#[test]
fn log_y_maps_decades_evenly_and_skips_non_positive_points() {
    let series = [Series::new(
        "lr",
        vec![(0.0, 1.0), (1.0, 0.1), (2.0, 0.01), (3.0, 0.0), (4.0, -1.0)],
        RED,
    )];
    let lay = ChartLayout::new("", "", &series, true, 500, 300);
    let p: Vec<_> = [1.0, 0.1, 0.01]
        .iter()
        .enumerate()
        .map(|(i, &y)| lay.to_pixel(i as f64, y).unwrap())
        .collect();
    assert!((p[0].1 - p[1].1 - (p[1].1 - p[2].1)).abs() < 1e-3, "{p:?}");
    assert!(lay.to_pixel(3.0, 0.0).is_none() && lay.to_pixel(4.0, -1.0).is_none());
    let img = line_chart("", "", &series, true, 500, 300);
    for q in &p {
        assert_eq!(at(&img, *q), RED);
    }
    // Skipped points do not stretch the x axis beyond the plottable ones.
    assert!(lay.x.max < 4.0, "{:?}", lay.x);
}

#[test]
fn non_finite_points_and_empty_series_are_ignored() {
    let series = [
        Series::new(
            "a",
            vec![
                (0.0, 1.0),
                (f64::NAN, 2.0),
                (1.0, f64::INFINITY),
                (2.0, 3.0),
            ],
            RED,
        ),
        Series::new("empty", vec![], BLUE),
    ];
    let lay = ChartLayout::new("t", "x", &series, false, 400, 300);
    assert!(lay.y.max < 10.0 && lay.x.max <= 2.5, "{lay:?}");
    let img = line_chart("t", "x", &series, false, 400, 300);
    assert_eq!(at(&img, lay.to_pixel(2.0, 3.0).unwrap()), RED);
    // No series at all, nothing plottable, and tiny images still draw.
    for (s, w, h) in [
        (&[][..], 300, 200),
        (&series[1..], 300, 200),
        (&series[..], 8, 5),
    ] {
        let img = line_chart("nothing", "x", s, true, w, h);
        assert_eq!(img.dimensions(), (w, h));
    }
    let single = [Series::new("one", vec![(3.0, 3.0)], RED)];
    let lay = ChartLayout::new("", "", &single, false, 300, 200);
    let img = line_chart("", "", &single, false, 300, 200);
    assert_eq!(at(&img, lay.to_pixel(3.0, 3.0).unwrap()), RED);
}

#[test]
fn text_draws_inside_its_box_only() {
    // `tight`: the text's glyphs reach every edge of its box.
    for (text, scale, tight) in [
        ("Loss 1.5E-3", 1, true),
        ("epoch: 12/40 (30%)", 2, false),
        ("A\nbc_,+-", 3, false),
        ("W\nTEST", 2, true),
    ] {
        let (w, h) = text_size(text, scale);
        let (x0, y0) = (7i64, 5i64);
        let mut img = RgbImage::from_pixel(w + 20, h + 20, Rgb([0, 0, 0]));
        draw_text(&mut img, x0, y0, text, [255, 255, 255], scale);
        let mut lit = 0;
        for (x, y, p) in img.enumerate_pixels() {
            if p.0 != [0, 0, 0] {
                lit += 1;
                let inside = (x as i64) >= x0
                    && (x as i64) < x0 + w as i64
                    && (y as i64) >= y0
                    && (y as i64) < y0 + h as i64;
                assert!(
                    inside,
                    "{text:?} x{scale}: pixel ({x}, {y}) outside its box"
                );
            }
        }
        assert!(lit > 0, "{text:?} drew nothing");
        if !tight {
            continue;
        }
        let col = |cx: i64| (0..img.height()).any(|y| img.get_pixel(cx as u32, y).0 != [0; 3]);
        let row = |ry: i64| (0..img.width()).any(|x| img.get_pixel(x, ry as u32).0 != [0; 3]);
        assert!(col(x0) && col(x0 + w as i64 - 1), "{text:?}");
        assert!(row(y0) && row(y0 + h as i64 - 1), "{text:?}");
    }
    // Lowercase draws as uppercase; text partly off the image is clipped.
    let mut a = RgbImage::new(40, 10);
    let mut b = RgbImage::new(40, 10);
    draw_text(&mut a, 1, 1, "loss", [9, 9, 9], 1);
    draw_text(&mut b, 1, 1, "LOSS", [9, 9, 9], 1);
    assert_eq!(a, b);
    draw_text(&mut a, -7, -3, "clipped text", [9, 9, 9], 2);
    draw_text(&mut a, 38, 8, "x", [9, 9, 9], 2);
}

#[test]
fn lines_are_clipped_without_panicking() {
    let mut img = RgbImage::new(50, 30);
    let c = [200, 100, 50];
    let far = [
        ((-100.0, -100.0), (200.0, 150.0)),
        ((-1e9, 15.0), (1e9, 15.0)),
        ((25.0, -1e30), (25.0, 1e30)),
        ((60.0, 40.0), (100.0, 90.0)),
        ((f32::NAN, 0.0), (10.0, 10.0)),
        ((0.0, f32::INFINITY), (10.0, 10.0)),
        ((-5.0, 29.9), (55.0, 29.9)),
    ];
    for (a, b) in far {
        for t in [1, 3, 8] {
            draw_line(&mut img, a, b, c, t);
        }
    }
    // The long horizontal and vertical lines crossed the whole image.
    assert!((0..50).all(|x| img.get_pixel(x, 15).0 == c));
    assert!((0..30).all(|y| img.get_pixel(25, y).0 == c));
    // A segment entirely outside leaves the image untouched.
    let mut clean = RgbImage::new(50, 30);
    draw_line(&mut clean, (60.0, 40.0), (100.0, 90.0), c, 3);
    draw_line(&mut clean, (-10.0, -1.0), (-1.0, -20.0), c, 1);
    assert!(clean.pixels().all(|p| p.0 == [0; 3]));
    // A 1-pixel diagonal paints exactly its pixels.
    let mut d = RgbImage::new(10, 10);
    draw_line(&mut d, (0.5, 0.5), (9.5, 9.5), c, 1);
    for (x, y, p) in d.enumerate_pixels() {
        assert_eq!(p.0 == c, x == y, "({x}, {y})");
    }
    // Rectangles clip too.
    fill_rect(&mut d, -5, -5, 8, 8, [1, 2, 3]);
    fill_rect(&mut d, 8, 8, 100, 100, [1, 2, 3]);
    assert_eq!(d.get_pixel(0, 0).0, [1, 2, 3]);
    assert_eq!(d.get_pixel(2, 2).0, [1, 2, 3]);
    assert_eq!(d.get_pixel(3, 3).0, c);
    assert_eq!(d.get_pixel(9, 9).0, [1, 2, 3]);
}

#[test]
fn grid_tiles_charts_row_by_row() {
    let a = RgbImage::from_pixel(4, 3, Rgb(RED));
    let b = RgbImage::from_pixel(2, 5, Rgb(BLUE));
    let c = RgbImage::from_pixel(4, 5, Rgb([1, 2, 3]));
    let g = charts_grid(&[a, b, c], 2);
    assert_eq!(g.dimensions(), (8, 10));
    assert_eq!(g.get_pixel(0, 0).0, RED);
    assert_eq!(g.get_pixel(3, 2).0, RED);
    assert_eq!(g.get_pixel(3, 4).0, [255; 3]);
    assert_eq!(g.get_pixel(4, 0).0, BLUE);
    assert_eq!(g.get_pixel(6, 0).0, [255; 3]);
    assert_eq!(g.get_pixel(0, 5).0, [1, 2, 3]);
    assert_eq!(g.get_pixel(7, 9).0, [255; 3]);
    assert_eq!(charts_grid(&[], 3).dimensions(), (1, 1));
    let one = RgbImage::new(3, 3);
    assert_eq!(
        charts_grid(std::slice::from_ref(&one), 0).dimensions(),
        (3, 3)
    );
    assert_eq!(charts_grid(&[one], 5).dimensions(), (3, 3));
}

#[test]
fn save_is_atomic_and_errors_name_the_path() {
    let dir = std::env::temp_dir().join(format!("dpod-plot-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let series = [Series::new(
        "x^2",
        (0..20).map(|i| (i as f64, (i * i) as f64)).collect(),
        RED,
    )];
    let img = line_chart("curve", "step", &series, false, 320, 240);
    let path = dir.join("chart.png");
    save_png_atomic(&img, &path).unwrap();
    // Overwriting works too.
    save_png_atomic(&img, &path).unwrap();
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["chart.png"], "temporary files left behind");
    let back = image::open(&path).unwrap().to_rgb8();
    assert_eq!(back, img);
    let bad = dir.join("no such dir").join("chart.png");
    let err = save_png_atomic(&img, &bad).unwrap_err();
    assert!(err.to_string().contains("no such dir"), "{err}");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}
