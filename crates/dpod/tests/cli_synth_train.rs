//! `dpod synth`, `synth-crops`, `demo`, `demo-object`, `train` and `convert-weights` with
//! hostile arguments: each is refused with a non-zero exit, no panic, an error naming the
//! option and the value, and nothing written or clobbered. Every refusal comes before any GPU
//! work (milliseconds); one case synthesizes three tiny images to check `--overwrite`, one
//! dumps three crops of a training config.
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn demo_models() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/demo/models"
    ))
}

fn demo_train_config() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/demo/cenet/train.json"
    ))
}

/// A fresh, absent path under the temporary folder.
fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpod-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_file(&d);
    d
}

fn dpod(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpod"))
        .args(args)
        .output()
        .expect("dpod runs")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temporary path")
}

/// The command failed without a panic, and its error contains every one of `needles`.
#[track_caller]
fn refused(args: &[&str], needles: &[&str]) -> String {
    let out = dpod(args);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!out.status.success(), "{args:?} succeeded: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: {n:?} not in the error {err:?}");
    }
    err
}

#[track_caller]
fn succeeded(args: &[&str]) {
    let out = dpod(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn synth_refuses_bad_ranges_and_writes_nothing() {
    let models = demo_models();
    let out = tmp("synth-ranges");
    let empty = tmp("synth-empty-backgrounds");
    std::fs::create_dir_all(&empty).unwrap();
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["--static-scene", "0"],
            &["--static-scene must be a finite angle in (0, 180] degrees, not 0"],
        ),
        (&["--static-scene=-5"], &["--static-scene", "not -5"]),
        (&["--static-scene", "-5"], &["--static-scene", "not -5"]),
        (&["--static-scene", "nan"], &["--static-scene", "not NaN"]),
        (&["--static-scene", "inf"], &["--static-scene", "not inf"]),
        (&["--static-scene", "181"], &["--static-scene", "not 181"]),
        (
            &["--images", "0"],
            &["--images must be in 1..=1000000, not 0"],
        ),
        (
            &["--objects-per-image", "0"],
            &["--objects-per-image", "not 0"],
        ),
        (
            &["--objects-per-image", "129"],
            &["--objects-per-image", "not 129"],
        ),
        (&["--split", "../x"], &["--split", "\"../x\""]),
        (&["--split", "models"], &["--split", "\"models\""]),
        (
            &["--obj-ids", "7"],
            &["--obj-ids 7", "obj_000007.ply", "the models there are 1"],
        ),
        (&["--backgrounds", s(&empty)], &["--backgrounds", "no JPEG"]),
        (
            &["--backgrounds", "/nonexistent-dpod-backgrounds"],
            &["--backgrounds /nonexistent-dpod-backgrounds"],
        ),
    ];
    for (extra, needles) in cases {
        let mut args = vec!["synth", "--models", s(&models), "--out", s(&out)];
        args.extend_from_slice(extra);
        refused(&args, needles);
        assert!(!out.exists(), "{extra:?} created --out");
    }
    refused(
        &[
            "synth",
            "--models",
            "/nonexistent-dpod-models",
            "--out",
            s(&out),
        ],
        &["--models /nonexistent-dpod-models"],
    );
    assert!(!out.exists());
    // An --out that cannot be a folder fails at once.
    let file = tmp("synth-file");
    std::fs::write(&file, b"keep").unwrap();
    refused(
        &["synth", "--models", s(&models), "--out", s(&file)],
        &["--out", "is a file"],
    );
    let under = file.join("sub");
    refused(
        &["synth", "--models", s(&models), "--out", s(&under)],
        &["--out", "cannot create the folder"],
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
    let _ = std::fs::remove_file(&file);
    let _ = std::fs::remove_dir_all(&empty);
}

#[test]
fn synth_keeps_a_non_empty_folder_and_overwrites_only_its_own_dataset() {
    let models = demo_models();
    let out = tmp("synth-overwrite");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    let base = ["synth", "--models", s(&models), "--out", s(&out)];
    refused(
        &base,
        &["--out", "is not empty", "notes.txt", "--overwrite"],
    );
    let mut over = base.to_vec();
    over.push("--overwrite");
    refused(&over, &["notes.txt", "which dpod synth does not write"]);
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);
    std::fs::remove_file(out.join("notes.txt")).unwrap();

    // A real dataset of two images, then refused, then replaced by one of one image.
    let tiny = ["--objects-per-image", "1", "--seed", "3"];
    let mut first = base.to_vec();
    first.extend_from_slice(&tiny);
    first.extend_from_slice(&["--images", "2"]);
    succeeded(&first);
    let rgb = out.join("test/000000/rgb");
    let second_image = rgb.join("000001.png");
    assert!(second_image.exists());
    let gt_before = std::fs::read(out.join("test/000000/scene_gt.json")).unwrap();
    let mut again = base.to_vec();
    again.extend_from_slice(&tiny);
    refused(&again, &["is not empty"]);
    assert!(second_image.exists());
    assert_eq!(
        std::fs::read(out.join("test/000000/scene_gt.json")).unwrap(),
        gt_before
    );
    // Models inside --out would be deleted by --overwrite: refused.
    refused(
        &[
            "synth",
            "--models",
            s(&out.join("models")),
            "--out",
            s(&out),
            "--overwrite",
        ],
        &["--models", "lies inside --out"],
    );
    assert!(out.join("models/obj_000001.ply").exists());
    let mut replace = over.clone();
    replace.extend_from_slice(&tiny);
    replace.extend_from_slice(&["--images", "1"]);
    succeeded(&replace);
    let images: Vec<_> = std::fs::read_dir(&rgb).unwrap().collect();
    assert_eq!(images.len(), 1, "the old second image is gone");
    let gt = std::fs::read_to_string(out.join("test/000000/scene_gt.json")).unwrap();
    assert!(gt.contains("\"0\"") && !gt.contains("\"1\""), "{gt}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn synth_crops_refuses_bad_ranges() {
    let models = demo_models();
    let out = tmp("crops");
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["--count", "0"],
            &["--count must be in 1..=1000000, not 0"],
        ),
        (
            &["--elevation", "60", "10"],
            &["--elevation must be LOW HIGH with -90 <= LOW <= HIGH <= 90 degrees, not 60 10"],
        ),
        (
            &["--elevation", "-100", "10"],
            &["--elevation", "not -100 10"],
        ),
        (
            &["--elevation", "nan", "10"],
            &["--elevation", "not NaN 10"],
        ),
        (&["--elevation", "0", "inf"], &["--elevation", "not 0 inf"]),
        (
            &["--elevation", "-10", "30", "--roll", "200"],
            &["--roll must be a finite angle in [0, 180] degrees, not 200"],
        ),
        (
            &["--elevation", "0", "30", "--roll", "-5"],
            &["--roll", "not -5"],
        ),
        (
            &["--elevation", "0", "30", "--roll", "nan"],
            &["--roll", "not NaN"],
        ),
        (
            &["--modality", "x"],
            &["--modality must be rgb or depth, not \"x\""],
        ),
        (
            &["--size", "8"],
            &["--size must be in 16..=1024 pixels, not 8"],
        ),
        (&["--size", "5000"], &["--size", "not 5000"]),
        (&["--framing", "tight"], &["--framing", "tight"]),
    ];
    for (extra, needles) in cases {
        let mut args = vec!["synth-crops", "--models", s(&models), "--out", s(&out)];
        args.extend_from_slice(extra);
        refused(&args, needles);
        assert!(!out.exists(), "{extra:?} created --out");
    }
}

/// Width and height of a PNG file (its IHDR chunk).
fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let be = |i: usize| u32::from_be_bytes(b[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

#[test]
fn synth_crops_dumps_the_crops_of_a_training_config() {
    let mut cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(demo_train_config()).unwrap()).unwrap();
    cfg["models"] = serde_json::json!(s(&demo_models()));
    cfg["network"]["input_size"] = serde_json::json!(32);
    cfg["sampler"]["camera_resolution"] = serde_json::json!(true);
    cfg["sampler"]["photometric"] = serde_json::json!({ "white_balance": 0.1 });
    let dir = tmp("crops-config");
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("train.json");
    std::fs::write(&config, cfg.to_string()).unwrap();
    let out = dir.join("crops");
    // Options that the config already decides are refused with it.
    for extra in [["--models", s(&demo_models())], ["--size", "64"]] {
        let mut args = vec!["synth-crops", "--config", s(&config), "--out", s(&out)];
        args.extend_from_slice(&extra);
        refused(&args, &[extra[0], "--config"]);
        assert!(!out.exists());
    }
    // A bad sampler setting names the file and the field, and writes nothing.
    let mut bad = cfg.clone();
    bad["sampler"]["photometric"]["blur"] = serde_json::json!(3.0);
    let bad_config = dir.join("bad.json");
    std::fs::write(&bad_config, bad.to_string()).unwrap();
    refused(
        &["synth-crops", "--config", s(&bad_config), "--out", s(&out)],
        &["bad.json", "sampler.photometric.blur"],
    );
    assert!(!out.exists());
    // A backgrounds folder that is not there fails before `--out` is made.
    let mut bad = cfg.clone();
    bad["backgrounds"] = serde_json::json!("/nonexistent-dpod-backgrounds");
    std::fs::write(&bad_config, bad.to_string()).unwrap();
    refused(
        &["synth-crops", "--config", s(&bad_config), "--out", s(&out)],
        &["/nonexistent-dpod-backgrounds"],
    );
    assert!(!out.exists());
    succeeded(&[
        "synth-crops",
        "--config",
        s(&config),
        "--out",
        s(&out),
        "--count",
        "3",
    ]);
    for k in 0..3 {
        for part in ["input", "mask", "nocs"] {
            let png = out.join(format!("{k:06}_{part}.png"));
            assert_eq!(png_size(&png), (32, 32), "{}", png.display());
        }
    }
    assert!(!out.join("000003_input.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `synth-crops --task detect`: the demo detector config's training scenes, each image, its
/// boxes drawn and `boxes.json` listing the labelled boxes inside the image; the scene images
/// are the same for the same seed; without `--config` the task is refused.
#[test]
fn synth_crops_dumps_the_scenes_of_a_detector_config() {
    let config = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/demo/detector/train.json"
    ));
    let dir = tmp("scenes-config");
    let out = dir.join("scenes");
    refused(
        &["synth-crops", "--task", "detect", "--out", s(&out)],
        &["--config"],
    );
    assert!(!out.exists());
    for run in ["a", "b"] {
        let out = dir.join(run);
        succeeded(&[
            "synth-crops",
            "--task",
            "detect",
            "--config",
            s(&config),
            "--out",
            s(&out),
            "--count",
            "2",
            "--seed",
            "4",
        ]);
        for k in 0..2 {
            for name in [format!("{k:06}.png"), format!("{k:06}_boxes.png")] {
                assert_eq!(png_size(&out.join(&name)), (256, 192), "{name}");
            }
        }
        assert!(!out.join("000002.png").exists());
        let listing: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("boxes.json")).unwrap())
                .unwrap();
        let images = listing.as_array().expect("a list");
        assert_eq!(images.len(), 2);
        let labelled: usize = images
            .iter()
            .map(|im| {
                let boxes = im["boxes"].as_array().unwrap();
                for b in boxes {
                    let v: Vec<f64> = b
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_f64().unwrap())
                        .collect();
                    assert_eq!(v[0], 1.0, "the demo detector's one object id: {v:?}");
                    assert!(
                        0.0 <= v[1]
                            && v[1] < v[3]
                            && v[3] <= 256.0
                            && 0.0 <= v[2]
                            && v[2] < v[4]
                            && v[4] <= 192.0,
                        "a box inside the image: {v:?}"
                    );
                }
                boxes.len()
            })
            .sum();
        assert!(labelled > 0, "{listing}");
    }
    for name in ["000000.png", "000001.png", "boxes.json"] {
        assert_eq!(
            std::fs::read(dir.join("a").join(name)).unwrap(),
            std::fs::read(dir.join("b").join(name)).unwrap(),
            "{name}: the same seed, the same scenes"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn demo_refuses_bad_ranges() {
    let out = tmp("demo");
    let models = demo_models();
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["--images", "0"],
            &["--images must be in 1..=1000000, not 0"],
        ),
        (
            &["--objects", "0"],
            &["--objects must be in 1..=128, not 0"],
        ),
        (&["--objects", "500"], &["--objects", "not 500"]),
        (&["--variant", "x"], &["--variant", "\"x\""]),
        (&["--refine", "x"], &["--refine", "\"x\""]),
        (
            &["--models", "/nonexistent-dpod-models"],
            &["--models /nonexistent-dpod-models"],
        ),
        (
            &["--networks", "/nonexistent-dpod-networks.json"],
            &["--networks /nonexistent-dpod-networks.json"],
        ),
    ];
    for (extra, needles) in cases {
        let mut args = vec!["demo", "--out", s(&out)];
        if !extra.contains(&"--models") {
            args.extend_from_slice(&["--models", s(&models)]);
        }
        args.extend_from_slice(extra);
        refused(&args, needles);
        assert!(!out.exists(), "{extra:?} created --out");
    }
}

/// A safetensors file with no tensors whose metadata says it holds `step`.
fn fake_checkpoint(path: &Path, step: u64) {
    let header = format!(r#"{{"__metadata__":{{"dpod_train_step":"{step}"}}}}"#);
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn train_refuses_bad_steps_configs_and_resumes() {
    let config = demo_train_config();
    let out = tmp("train");
    let base = ["train", "--config", s(&config), "--out", s(&out)];
    let with = |extra: &[&'static str]| -> Vec<String> {
        base.iter()
            .chain(extra)
            .map(|a| a.to_string())
            .collect::<Vec<_>>()
    };
    let run = |args: &[String], needles: &[&str]| {
        let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        refused(&a, needles);
    };
    run(
        &with(&["--steps", "0"]),
        &["--steps must be at least 1, not 0"],
    );
    assert!(!out.exists());
    run(
        &with(&["--backgrounds", "/nonexistent-dpod-backgrounds"]),
        &["--backgrounds /nonexistent-dpod-backgrounds"],
    );
    assert!(!out.exists());
    run(
        &with(&["--resume"]),
        &["--resume", "no checkpoint", "checkpoint.safetensors"],
    );
    // A checkpoint at step 6: fewer steps are refused, for both tasks, before any work.
    fake_checkpoint(&out.join("checkpoint.safetensors"), 6);
    run(
        &with(&["--resume", "--steps", "3"]),
        &[
            "--steps 3 is below step 6 of the checkpoint",
            "--steps 6 or more",
        ],
    );
    let detector = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../assets/demo/detector/train.json"
    ));
    if detector.exists() {
        refused(
            &[
                "train",
                "--task",
                "detect",
                "--config",
                s(&detector),
                "--out",
                s(&out),
                "--resume",
                "--steps",
                "1",
            ],
            &["--steps 1 is below step 6"],
        );
    }
    // Bad config values name the key and the value.
    let text = std::fs::read_to_string(&config).unwrap();
    let good: serde_json::Value = serde_json::from_str(&text).unwrap();
    let dir = tmp("train-configs");
    std::fs::create_dir_all(&dir).unwrap();
    let cases: &[(&str, serde_json::Value, &str)] = &[
        (
            "batch_size",
            0.into(),
            "batch_size must be at least 1, not 0",
        ),
        (
            "lr",
            (-1.0).into(),
            "lr must be positive and finite, not -1",
        ),
        (
            "lr_gamma",
            0.0.into(),
            "lr_gamma must be positive and finite, not 0",
        ),
        ("weight_decay", (-0.5).into(), "weight_decay"),
        ("steps", 0.into(), "steps must be at least 1, not 0"),
        ("validation_samples", 0.into(), "validation_samples"),
    ];
    for (key, value, needle) in cases {
        let mut c = good.clone();
        c[*key] = value.clone();
        // Paths in the config are relative to it: keep them pointing at the assets.
        c["models"] = s(&demo_models()).into();
        let path = dir.join(format!("{key}.json"));
        std::fs::write(&path, serde_json::to_string(&c).unwrap()).unwrap();
        let fresh = tmp("train-fresh");
        refused(
            &["train", "--config", s(&path), "--out", s(&fresh)],
            &[needle, s(&path)],
        );
        assert!(!fresh.exists(), "{key}: --out created");
    }
    let mut c = good.clone();
    c["sampler"]["box_jitter"] = (-0.1).into();
    let path = dir.join("jitter.json");
    std::fs::write(&path, serde_json::to_string(&c).unwrap()).unwrap();
    refused(
        &["train", "--config", s(&path), "--out", s(&out)],
        &["sampler.box_jitter must be in [0, 1), not -0.1"],
    );
    refused(
        &[
            "train",
            "--config",
            "/nonexistent-dpod-train.json",
            "--out",
            s(&out),
        ],
        &["/nonexistent-dpod-train.json"],
    );
    // An --out that cannot be created.
    let file = dir.join("file");
    std::fs::write(&file, b"x").unwrap();
    refused(
        &[
            "train",
            "--config",
            s(&config),
            "--out",
            s(&file.join("run")),
        ],
        &["--out", "cannot create the folder"],
    );
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn demo_object_and_convert_weights_refuse_bad_paths() {
    let file = tmp("paths-file");
    std::fs::write(&file, b"keep").unwrap();
    refused(
        &["demo-object", "--out", s(&file)],
        &["--out", "is not a folder"],
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
    refused(
        &[
            "convert-weights",
            "--input",
            "/nonexistent-dpod-model.safetensors",
            "--out",
            s(&file),
        ],
        &["--input /nonexistent-dpod-model.safetensors"],
    );
    refused(
        &["convert-weights", "--input", s(&file), "--out", s(&file)],
        &["--out", "is the input --input"],
    );
    assert_eq!(std::fs::read(&file).unwrap(), b"keep");
    let _ = std::fs::remove_file(&file);
}

/// `convert-weights` with several inputs writes their mean, tensor by tensor (batch-norm
/// statistics included), and refuses inputs that are different networks, naming them.
#[test]
fn convert_weights_averages_several_runs_of_one_network() {
    use dpod_cenet::{CenetConfig, CenetWeights, EncoderKind, InitMode};
    let dir = tmp("soup");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = CenetConfig::small(EncoderKind::MobilenetV2, 0.5, 64, 16);
    let (a, b) = (
        CenetWeights::init(&cfg, 11, InitMode::Random).unwrap(),
        CenetWeights::init(&cfg, 12, InitMode::Random).unwrap(),
    );
    let (pa, pb, mean) = (dir.join("a"), dir.join("b"), dir.join("mean"));
    a.save(&pa).unwrap();
    b.save(&pb).unwrap();
    let out = dpod(&[
        "convert-weights",
        "--input",
        s(&pa),
        "--input",
        s(&pb),
        "--out",
        s(&mean),
        "--storage",
        "f32",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("the mean of"));
    let m = CenetWeights::load(&mean).unwrap();
    assert_eq!(m.config, cfg);
    assert_eq!(m.tensors.len(), a.tensors.len());
    let mut differing = 0;
    for (name, (shape, da)) in &a.tensors {
        let (sb, db) = b.get(name).unwrap();
        let (sm, dm) = m.get(name).unwrap();
        assert_eq!((sb, sm), (shape.as_slice(), shape.as_slice()), "{name}");
        for ((&x, &y), &z) in da.iter().zip(db).zip(dm) {
            let want = (x as f64 + y as f64) / 2.0;
            assert!(
                (z as f64 - want).abs() <= 1e-7 * want.abs().max(1.0),
                "{name}: mean of {x} and {y} is {want}, got {z}"
            );
            differing += usize::from(x != y);
        }
    }
    assert!(
        differing > 1000,
        "the two inputs differ in {differing} values"
    );
    // A network of another width is refused, naming both files, and the output is kept.
    let other = dir.join("other");
    CenetWeights::init(
        &CenetConfig::small(EncoderKind::MobilenetV2, 0.25, 64, 16),
        13,
        InitMode::Random,
    )
    .unwrap()
    .save(&other)
    .unwrap();
    let before = std::fs::read(&mean).unwrap();
    refused(
        &[
            "convert-weights",
            "--input",
            s(&pa),
            "--input",
            s(&other),
            "--out",
            s(&mean),
        ],
        &[s(&other), "another network"],
    );
    assert_eq!(std::fs::read(&mean).unwrap(), before);
    let _ = std::fs::remove_dir_all(&dir);
}
