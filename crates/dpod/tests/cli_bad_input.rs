//! `dpod estimate`, `eval`, `detect`, `refine`, `solve` and `render` given bad input (issue 18):
//! every case must exit with an error that names the option or file and the value, print no
//! panic, and leave what was already on disk as it was. The last two tests run the real
//! pipeline on a tiny synthetic dataset: an image that does not fit its camera is refused,
//! and a killed `dpod estimate --resume`s to the results of an unbroken run.
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn dpod(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dpod"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("running dpod")
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A new empty folder for one test.
fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dpod-cli-bad-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Checks that the command failed cleanly and that its error contains every needle.
fn assert_refused(out: &Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "expected a refusal, got success: {err}"
    );
    assert!(!err.contains("panicked"), "panic: {err}");
    for n in needles {
        assert!(err.contains(n), "the error should mention {n:?}: {err}");
    }
}

const DEMO_NETS: &str = "../../assets/demo/cenet/networks.json";

#[test]
fn estimate_refuses_colliding_and_unwritable_outputs_before_any_work() {
    let d = tmp("estimate-outputs");
    let ds = s(&d);
    // `--out r.json`: the CSV and the JSON beside it would be one file.
    let out = d.join("r.json");
    let o = dpod(&[
        "estimate",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--out",
        s(&out),
    ]);
    assert_refused(&o, &["--out", "the JSON written beside --out", "same file"]);
    // `--correspondence-errors` naming the results.
    let out = d.join("r.csv");
    let o = dpod(&[
        "estimate",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--out",
        s(&out),
        "--correspondence-errors",
        s(&d.join("./r.csv")),
    ]);
    assert_refused(&o, &["--out and --correspondence-errors"]);
    // An output folder that cannot be created (a file is in the way): refused at once.
    std::fs::write(d.join("file"), b"keep").unwrap();
    let t = Instant::now();
    let o = dpod(&[
        "estimate",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--out",
        s(&d.join("file/r.csv")),
    ]);
    assert_refused(&o, &["--out", "file"]);
    assert!(
        t.elapsed() < Duration::from_secs(20),
        "checked before the work"
    );
    assert_eq!(std::fs::read(d.join("file")).unwrap(), b"keep");
    // The detections file as an output.
    let dets = d.join("dets.json");
    std::fs::write(&dets, b"[]").unwrap();
    let o = dpod(&[
        "estimate",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--detections",
        s(&dets),
        "--out",
        s(&d.join("x.csv")),
        "--correspondence-errors",
        s(&dets),
    ]);
    assert_refused(&o, &["is the input --detections"]);
    assert_eq!(std::fs::read(&dets).unwrap(), b"[]");
    // A detection box a trillion pixels away is refused with the file and the detection.
    let far = d.join("far_boxes.json");
    std::fs::write(
        &far,
        br#"[{"scene_id": 0, "image_id": 0, "category_id": 1, "bbox": [1e12, 0, 10, 10], "score": 1}]"#,
    )
    .unwrap();
    let o = dpod(&[
        "estimate",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--detections",
        s(&far),
        "--out",
        s(&d.join("far.csv")),
    ]);
    assert_refused(&o, &["far_boxes.json", "detection 0 has box"]);
    // A journal of an unfinished run is not silently thrown away.
    let partial = d.join("y.csv.partial");
    std::fs::write(&partial, b"{}\n").unwrap();
    let o = dpod(&[
        "estimate",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--out",
        s(&d.join("y.csv")),
    ]);
    assert_refused(&o, &["unfinished run", "--resume"]);
    assert_eq!(std::fs::read(&partial).unwrap(), b"{}\n");
    // Bad option values.
    for (opt, val, needle) in [
        ("--variant", "rgbx", "--variant"),
        ("--refine", "magic", "--refine"),
        ("--sampling", "nearest", "--sampling"),
        ("--camera-poses", "gt:x", "--camera-poses"),
        ("--pnp-threshold", "0", "--pnp-threshold"),
        ("--pnp-threshold", "NaN", "--pnp-threshold"),
        ("--pnp-threshold", "inf", "--pnp-threshold"),
        ("--pnp-refit", "object", "--pnp-refit"),
        ("--pnp-refit", "object-space:0", "--pnp-refit"),
        ("--pnp-refit", "object-space:NaN", "--pnp-refit"),
        ("--pnp-refit", "reprojection:2", "--pnp-refit"),
    ] {
        let o = dpod(&[
            "estimate",
            "--dataset",
            ds,
            "--models",
            DEMO_NETS,
            "--out",
            s(&out),
            opt,
            val,
        ]);
        assert_refused(&o, &[needle, val]);
    }
    let o = dpod(&[
        "estimate",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--out",
        s(&out),
        "--refine",
        "multiview",
        "--views",
        "0",
    ]);
    assert_refused(&o, &["--views", "0"]);
}

#[test]
fn eval_detect_refine_solve_render_refuse_bad_options_and_outputs() {
    let d = tmp("others");
    let ds = s(&d);
    let results = d.join("r.csv");
    std::fs::write(&results, b"scene_id,im_id,obj_id,score,R,t,time\n").unwrap();
    // `dpod eval --out` naming its input.
    let o = dpod(&[
        "eval",
        "--dataset",
        ds,
        "--results",
        s(&results),
        "--out",
        s(&results),
    ]);
    assert_refused(&o, &["--out", "is the input --results"]);
    assert!(std::fs::read(&results).unwrap().starts_with(b"scene_id"));
    // `dpod detect`: option ranges, a malformed --baseline (named, and refused before the
    // detector is read), a --baseline that --out would overwrite, and an output under a file.
    // Nothing is written.
    std::fs::write(d.join("file"), b"keep").unwrap();
    let bad = d.join("bad_base.json");
    std::fs::write(&bad, b"not json").unwrap();
    let out = d.join("dets.json");
    for (args, needles) in [
        (vec!["--score", "2"], vec!["--score", "2"]),
        (vec!["--score", "NaN"], vec!["--score", "NaN"]),
        (vec!["--per-object", "0"], vec!["--per-object", "0"]),
        (
            vec!["--baseline", s(&bad)],
            vec!["bad_base.json", "not a BOP detections list"],
        ),
        (
            vec!["--baseline", s(&out)],
            vec!["--out", "is the input --baseline"],
        ),
    ] {
        let mut a = vec![
            "detect",
            "--dataset",
            ds,
            "--detector",
            "x.safetensors",
            "--out",
            s(&out),
        ];
        a.extend(args);
        assert_refused(&dpod(&a), &needles);
        assert!(!out.exists());
    }
    let o = dpod(&[
        "detect",
        "--dataset",
        ds,
        "--detector",
        "x.safetensors",
        "--out",
        s(&d.join("file/dets.json")),
    ]);
    assert_refused(&o, &["--out"]);
    // `dpod refine`.
    let o = dpod(&[
        "refine",
        "--dataset",
        ds,
        "--models",
        DEMO_NETS,
        "--estimates",
        s(&results),
        "--out",
        s(&results),
    ]);
    assert_refused(&o, &["--out", "is the input --estimates"]);
    for (opt, val) in [
        ("--iterations", "0"),
        ("--keep-initial-below", "1.5"),
        ("--keep-initial-below", "-0.1"),
        ("--keep-initial-below", "NaN"),
    ] {
        let o = dpod(&[
            "refine",
            "--dataset",
            ds,
            "--models",
            DEMO_NETS,
            "--estimates",
            s(&results),
            "--out",
            s(&d.join("o.csv")),
            &format!("{opt}={val}"),
        ]);
        assert_refused(&o, &[opt, val]);
    }
    // `dpod solve` option ranges.
    let case = d.join("case.json");
    std::fs::write(
        &case,
        br#"{"points_model": [[0,0,0]], "points_camera": [[0,0,0]]}"#,
    )
    .unwrap();
    for (opt, val) in [
        ("--threshold", "NaN"),
        ("--threshold", "-1"),
        ("--confidence", "1.5"),
        ("--max-iterations", "0"),
    ] {
        let o = dpod(&["solve", "kabsch", "--input", s(&case), opt, val]);
        assert_refused(&o, &[opt, val]);
    }
    // `dpod render --out` under a file.
    let o = dpod(&[
        "render",
        "--dataset",
        ds,
        "--scene",
        "0",
        "--image",
        "0",
        "--out",
        s(&d.join("file/render")),
    ]);
    assert_refused(&o, &["--out"]);
    assert_eq!(std::fs::read(d.join("file")).unwrap(), b"keep");
}

#[test]
fn an_os_error_is_printed_once() {
    let d = tmp("os-error");
    let missing = d.join("missing.json");
    let o = dpod(&["solve", "pnp", "--input", s(&missing)]);
    assert_refused(&o, &["missing.json"]);
    let err = String::from_utf8_lossy(&o.stderr);
    let os = std::io::Error::from(std::io::ErrorKind::NotFound).to_string();
    let os = if err.contains("No such file or directory") {
        "No such file or directory".to_string()
    } else {
        os
    };
    assert_eq!(err.matches(&os).count(), 1, "{err}");
}

/// A tiny synthetic dataset of the demo object (five images, one instance each).
fn demo_dataset(dir: &Path) {
    let models = repo().join("assets/demo/models");
    let o = dpod(&[
        "synth",
        "--models",
        s(&models),
        "--out",
        s(dir),
        "--images",
        "5",
        "--objects-per-image",
        "1",
        "--seed",
        "4",
    ]);
    assert!(
        o.status.success(),
        "dpod synth: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// The results CSV without its time column (times differ between runs).
fn rows_without_time(p: &Path) -> Vec<String> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
        .collect()
}

#[test]
fn estimate_on_a_real_dataset_refuses_misfit_images_and_resumes_after_a_kill() {
    let d = tmp("resume");
    let ds = d.join("dataset");
    demo_dataset(&ds);
    let nets = s(&repo().join("assets/demo/cenet/networks.json")).to_string();
    let est = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "estimate",
            "--dataset",
            s(&ds),
            "--models",
            &nets,
            "--out",
            s(out),
        ];
        a.extend_from_slice(extra);
        Command::new(env!("CARGO_BIN_EXE_dpod"))
            .args(&a)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    // The unbroken run.
    let full = d.join("full.csv");
    let o = est(&full, &[]).wait_with_output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        !Journal::path_for(&full).exists(),
        "journal removed at the end"
    );
    let rows = rows_without_time(&full);
    assert!(rows.len() >= 4, "a header and poses: {rows:?}");
    // Killed once the journal holds an image, then resumed.
    let part = d.join("part.csv");
    let journal = Journal::path_for(&part);
    let mut child = est(&part, &[]);
    let t = Instant::now();
    loop {
        let lines = std::fs::read_to_string(&journal)
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if lines >= 2 {
            break;
        }
        if let Ok(Some(status)) = child.try_wait() {
            panic!("estimate ended ({status}) before it could be killed");
        }
        assert!(t.elapsed() < Duration::from_secs(300), "no image finished");
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(journal.exists());
    assert!(!part.exists(), "no results file before the end");
    let o = est(&part, &["--resume"]).wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("resuming:"), "{err}");
    assert_eq!(rows_without_time(&part), rows, "resumed = unbroken");
    assert!(!journal.exists());
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(part.with_extension("json")).unwrap())
            .unwrap();
    assert_eq!(
        json["results"].as_array().unwrap().len(),
        rows.len() - 1,
        "the JSON has the CSV's rows"
    );
    assert_eq!(json["timings_s"]["images"], 5);
    let leftovers: Vec<_> = std::fs::read_dir(&d)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp") || n.ends_with(".partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    // An image smaller than its camera: refused, naming the file.
    let rgb_dir = ds.join("test/000000/rgb");
    let first = std::fs::read_dir(&rgb_dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .min()
        .unwrap();
    image::RgbImage::new(32, 24).save(&first).unwrap();
    let o = est(&d.join("misfit.csv"), &[]).wait_with_output().unwrap();
    let name = first.file_name().unwrap().to_str().unwrap();
    assert_refused(&o, &[name, "32x24"]);
}

use dpod::estimate_journal::Journal;
