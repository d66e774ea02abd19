//! `tracekit pointer`: a pointer trained on a few episodes of a gripper the bundled detector
//! cannot read (projection labels, and fit labels from imported noisy points), run through
//! `tracekit annotate --method model` on held-out episodes with other scenes and camera
//! shifts; the ONNX file in plain onnxruntime; bad input.

// The numbers behind docs/pointer.md are printed with --nocapture.
#![allow(clippy::print_stderr)]

use std::path::Path;
use std::sync::{Mutex, MutexGuard, OnceLock};

use tracekit_schema::{DatasetReader, StepProjection};

use crate::common;
use crate::fit::{Known, Rig, annotate_fit, errors, make_rig_of, pct, random_answers, variant};

/// The look of the rig in these tests: an orange parallel gripper on a cluttered table under
/// varied lights.
const LOOK: [&str; 6] = [
    "--gripper",
    "parallel",
    "--background",
    "clutter",
    "--lighting",
    "varied",
];

fn tk(args: &[&str]) -> String {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A synthetic set of the rig's look, converted, with the generator's truth per frame (the
/// join of `tests/fit.rs`).
fn make_set(episodes: usize, seed: u64, extra: &[&str]) -> Rig {
    let seed = seed.to_string();
    let mut args = vec!["--seed", seed.as_str()];
    args.extend_from_slice(&LOOK);
    args.extend_from_slice(extra);
    make_rig_of(episodes, &args)
}

/// 12 held-out episodes: other scenes (another seed), the camera moved by up to 3 cm per
/// episode.
fn held_out() -> &'static Rig {
    static SET: OnceLock<Rig> = OnceLock::new();
    SET.get_or_init(|| make_set(12, 912, &["--camera-jitter", "0.03"]))
}

/// 5 training episodes (the 5th is the report's held-out episode), camera fixed.
fn training() -> &'static Rig {
    static SET: OnceLock<Rig> = OnceLock::new();
    SET.get_or_init(|| make_set(5, 911, &[]))
}

#[derive(Debug)]
struct Score {
    median: f64,
    p95: f64,
    misses: usize,
    visible: usize,
}

/// The dataset's current annotations against the truth, over every visible frame.
fn score(set: &Rig) -> Score {
    let (errors, misses) = errors(set, &set.dataset);
    let (median, p95) = if errors.is_empty() {
        (f64::INFINITY, f64::INFINITY)
    } else {
        (pct(&errors, 0.5), pct(&errors, 0.95))
    };
    Score {
        median,
        p95,
        misses,
        visible: errors.len() + misses,
    }
}

/// Annotates the held-out set with `model` (replacing earlier annotations) and scores it.
///
/// Tests run in parallel and share the held-out set: `HELD_OUT` keeps its annotations to one
/// test at a time; the guard is held while the caller reads them.
fn annotate_held_out(model: &Path) -> (Score, MutexGuard<'static, ()>) {
    static HELD_OUT: Mutex<()> = Mutex::new(());
    let guard = HELD_OUT
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let set = held_out();
    let _ = std::fs::remove_dir_all(set.dataset.join("annotations"));
    tk(&[
        "annotate",
        set.dataset.to_str().unwrap(),
        "--method",
        "model",
        "--model",
        model.to_str().unwrap(),
    ]);
    (score(set), guard)
}

fn train(ds: &Path, out: &Path) -> serde_json::Value {
    let started = std::time::Instant::now();
    tk(&[
        "pointer",
        "train",
        ds.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--steps",
        "250",
    ]);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.with_extension("report.json")).unwrap())
            .unwrap();
    eprintln!(
        "pointer train: {:.1} s wall ({:.1} s training), {} bytes, held out {}",
        started.elapsed().as_secs_f64(),
        report["train_seconds"],
        report["model_bytes"],
        report["holdout"]
    );
    report
}

fn assert_rig_pointer(what: &str, s: &Score) {
    let miss = s.misses as f64 / s.visible as f64;
    assert!(
        s.median < 3.0 && s.p95 < 8.0 && miss < 0.02,
        "{what}: {s:?} (want median < 3 px, p95 < 8 px, misses < 2 %)"
    );
}

#[test]
fn a_pointer_trained_on_projection_labels_reads_the_other_gripper() {
    let train_set = training();
    tk(&[
        "annotate",
        train_set.dataset.to_str().unwrap(),
        "--method",
        "projection",
    ]);
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("rig_pointer.onnx");
    let report = train(&train_set.dataset, &model);
    assert_eq!(report["train_episodes"], serde_json::json!([0, 1, 2, 3]));
    assert_eq!(report["label_method"], "projection");
    assert!(report["loss"].as_array().unwrap().len() >= 10);

    let (bundled, guard) = annotate_held_out(&common::repo().join("models/gripper_pointer.onnx"));
    drop(guard);
    let (trained, _guard) = annotate_held_out(&model);
    eprintln!("held out, bundled detector: {bundled:?}");
    eprintln!("held out, trained pointer (projection labels): {trained:?}");
    assert!(trained.visible > 1000, "{trained:?}");
    assert!(
        bundled.median > 20.0 || bundled.misses as f64 / bundled.visible as f64 > 0.5,
        "the bundled detector should not read this gripper: {bundled:?}"
    );
    assert_rig_pointer("projection labels", &trained);

    // `pointer eval` against the annotations it wrote itself agrees exactly.
    let eval = tk(&[
        "pointer",
        "eval",
        held_out().dataset.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--json",
    ]);
    let eval: serde_json::Value = serde_json::from_str(&eval).unwrap();
    assert_eq!(eval["reference"], "model");
    assert!(eval["median_px"].as_f64().unwrap() < 0.5, "{eval}");

    onnxruntime_agrees(&model);
}

#[test]
fn a_pointer_trained_on_fit_labels_from_noisy_points_reads_the_other_gripper() {
    // A copy of the training set that knows its camera's intrinsics but not where it stands,
    // pointed at 10 % of the visible frames with 3 px of noise and 20 % outliers (the answers
    // a large pointing model gives), fitted, then learnt from.
    let train_set = training();
    let dir = tempfile::tempdir().unwrap();
    let ds = variant(train_set, Known::Intrinsics, dir.path());
    let answers = random_answers(train_set, 0.10, 3.0, 0.20, 19);
    let out = annotate_fit(&ds, "answers.jsonl", &answers, &[]);
    assert!(
        out.status.success(),
        "annotate --method fit: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (label_errors, unlabelled) = errors(train_set, &ds);
    eprintln!(
        "fit labels ({} answers): median {:.2} px, p95 {:.2} px, {unlabelled} visible frames without a point",
        answers.lines().count(),
        pct(&label_errors, 0.5),
        pct(&label_errors, 0.95)
    );
    let model = dir.path().join("rig_pointer.onnx");
    let report = train(&ds, &model);
    assert_eq!(report["label_method"], "fit");
    assert_eq!(report["train_episodes"], serde_json::json!([0, 1, 2, 3]));

    let (trained, _guard) = annotate_held_out(&model);
    eprintln!("held out, trained pointer (fit labels): {trained:?}");
    assert!(trained.visible > 1000, "{trained:?}");
    assert_rig_pointer("fit labels", &trained);
}

/// The model in plain onnxruntime (Python) gives the same heatmap peaks as through tracekit.
fn onnxruntime_agrees(model: &Path) {
    use tracekit_annotate::{PointerMethod, PointerOptions};
    let set = held_out();
    let reader = DatasetReader::open(&set.dataset).unwrap();
    let steps = reader
        .read_steps(0, &StepProjection::cameras(&["third_view"]))
        .unwrap();
    let ci = reader
        .meta()
        .cameras
        .iter()
        .position(|c| c.name == "third_view")
        .unwrap();
    // Frames at the input size, so both sides see the same pixels.
    let frames: Vec<image::RgbImage> = steps
        .iter()
        .step_by(9)
        .map(|s| {
            let img = image::load_from_memory(&s.images[ci].bytes)
                .unwrap()
                .to_rgb8();
            image::imageops::resize(&img, 224, 224, image::imageops::FilterType::Triangle)
        })
        .collect();
    let pointer = PointerMethod::load(model, &PointerOptions::new().threads(2)).unwrap();
    let ours = pointer.point_frames(frames.clone()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("input.u8");
    let raw: Vec<u8> = frames.iter().flat_map(|f| f.as_raw().clone()).collect();
    std::fs::write(&input, raw).unwrap();
    let out = common::python(
        include_str!("py/onnxruntime_peaks.py"),
        &[model, &input, Path::new(&frames.len().to_string())],
    );
    let theirs: Vec<[f64; 3]> = serde_json::from_str(&out).unwrap();
    assert_eq!(theirs.len(), ours.len());
    for (a, b) in ours.iter().zip(&theirs) {
        let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-6);
        assert!(rel(f64::from(a.score), b[2]) < 1e-4, "{a:?} vs {b:?}");
        let p = a.point_px.expect("a point in every frame");
        assert!(
            rel(p[0], b[0]) < 1e-4 && rel(p[1], b[1]) < 1e-4,
            "{a:?} vs {b:?}"
        );
    }
}

#[test]
fn bad_input_is_refused_before_training() {
    let set = make_set(1, 913, &["--max-pauses", "0"]);
    let ds = set.dataset.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.onnx");
    let o = out.to_str().unwrap();
    let fails = |args: &[&str], want: &str| {
        let r = common::run(args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(want), "{args:?}: {err}");
        assert!(!out.exists(), "nothing is written");
    };
    // The library says what is missing, the command what to run.
    fails(
        &["pointer", "train", ds, "--out", o],
        "has no annotations to learn from; run `tracekit annotate` with --method projection, fit or --import-points first",
    );
    // Points on 10 frames only.
    let pts = dir.path().join("pts.csv");
    let mut csv = String::from("episode,frame,x,y\n");
    for f in 0..10 {
        let t = set.truth[0][f].unwrap();
        csv.push_str(&format!("0,{f},{},{}\n", t[0], t[1]));
    }
    std::fs::write(&pts, csv).unwrap();
    tk(&[
        "annotate",
        ds,
        "--import-points",
        pts.to_str().unwrap(),
        "--max-gap",
        "0",
    ]);
    fails(
        &["pointer", "train", ds, "--out", o],
        "only 10 valid annotated frames",
    );
    fails(
        &["pointer", "train", ds, "--out", o, "--camera", "left_eye"],
        "camera \"left_eye\" does not exist",
    );
    fails(
        &["pointer", "train", ds, "--out", o, "--camera", "wrist"],
        "not of \"wrist\"",
    );
    fails(
        &["pointer", "train", ds, "--out", o, "--episodes", "7"],
        "no episode 7 (the dataset has 1 episodes",
    );
}
