//! `tracekit pointer`: a pointer trained on a few episodes of a gripper the bundled detector
//! cannot read (projection labels, and fit labels from imported noisy points), run through
//! `tracekit annotate --method model` on held-out episodes with other scenes and camera
//! shifts; the ONNX file in plain onnxruntime; bad input.

// The numbers behind docs/pointer.md are printed with --nocapture.
#![allow(clippy::print_stderr)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use tracekit_schema::annotations::Annotations;
use tracekit_schema::{DatasetReader, StepProjection};

use crate::common;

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

/// A synthetic set converted into a dataset, with the generator's truth per frame.
struct Set {
    _dir: tempfile::TempDir,
    rec: PathBuf,
    ds: PathBuf,
    /// (episode index, frame index) -> true pixel when visible.
    truth: HashMap<(i64, usize), Option<[f64; 2]>>,
}

fn make_set(episodes: usize, seed: u64, extra: &[&str]) -> Set {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let ds = dir.path().join("ds");
    let (e, s) = (episodes.to_string(), seed.to_string());
    let mut args = vec![
        "synth",
        "--out",
        rec.to_str().unwrap(),
        "--episodes",
        &e,
        "--seed",
        &s,
    ];
    args.extend_from_slice(&LOOK);
    args.extend_from_slice(extra);
    tk(&args);
    tk(&[
        "convert",
        rec.to_str().unwrap(),
        "--out",
        ds.to_str().unwrap(),
    ]);
    let rows = common::python(
        r#"
import json, sys, pyarrow.parquet as pq
rows = pq.read_table(sys.argv[1]).to_pylist()
print(json.dumps([[r["episode"], r["time_ns"], r["visible"], r["point_px"]] for r in rows]))
"#,
        &[&rec.join("ground_truth.parquet")],
    );
    let rows: Vec<(String, i64, bool, Option<[f64; 2]>)> = serde_json::from_str(&rows).unwrap();
    let by_time: HashMap<(String, i64), Option<[f64; 2]>> = rows
        .into_iter()
        .map(|(e, t, v, p)| ((e, t), p.filter(|_| v)))
        .collect();
    let reader = DatasetReader::open(&ds).unwrap();
    let mut truth = HashMap::new();
    for ep in reader.episodes() {
        let stem = Path::new(&ep.source)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let steps = reader
            .read_steps(ep.episode_index, &StepProjection::without_images())
            .unwrap();
        for (i, st) in steps.iter().enumerate() {
            truth.insert((ep.episode_index, i), by_time[&(stem.clone(), st.time_ns)]);
        }
    }
    Set {
        _dir: dir,
        rec,
        ds,
        truth,
    }
}

/// 12 held-out episodes: other scenes (another seed), the camera moved by up to 3 cm per
/// episode.
fn held_out() -> &'static Set {
    static SET: OnceLock<Set> = OnceLock::new();
    SET.get_or_init(|| make_set(12, 912, &["--camera-jitter", "0.03"]))
}

/// 5 training episodes (the 5th is the report's held-out episode), camera fixed.
fn training() -> &'static Set {
    static SET: OnceLock<Set> = OnceLock::new();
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
fn score(set: &Set) -> Score {
    let ann = Annotations::open(&set.ds).unwrap();
    let mut errors = Vec::new();
    let mut misses = 0;
    for q in &ann.meta().episodes {
        let pts = ann.points(q.episode_index).unwrap();
        for (i, p) in pts.point_px.iter().enumerate() {
            let Some(t) = set.truth[&(q.episode_index, i)] else {
                continue;
            };
            match p {
                Some(p) => errors.push((f64::from(p[0]) - t[0]).hypot(f64::from(p[1]) - t[1])),
                None => misses += 1,
            }
        }
    }
    errors.sort_by(f64::total_cmp);
    let pick = |q: f64| errors[((errors.len() - 1) as f64 * q).round() as usize];
    Score {
        median: if errors.is_empty() {
            f64::INFINITY
        } else {
            pick(0.5)
        },
        p95: if errors.is_empty() {
            f64::INFINITY
        } else {
            pick(0.95)
        },
        misses,
        visible: errors.len() + misses,
    }
}

/// Annotates the held-out set with `model` (replacing earlier annotations) and scores it.
fn annotate_held_out(model: &Path) -> Score {
    let set = held_out();
    let _ = std::fs::remove_dir_all(set.ds.join("annotations"));
    tk(&[
        "annotate",
        set.ds.to_str().unwrap(),
        "--method",
        "model",
        "--model",
        model.to_str().unwrap(),
    ]);
    score(set)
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
        train_set.ds.to_str().unwrap(),
        "--method",
        "projection",
    ]);
    let dir = tempfile::tempdir().unwrap();
    let model = dir.path().join("rig_pointer.onnx");
    let report = train(&train_set.ds, &model);
    assert_eq!(report["train_episodes"], serde_json::json!([0, 1, 2, 3]));
    assert_eq!(report["label_method"], "projection");
    assert!(report["loss"].as_array().unwrap().len() >= 10);

    let bundled = annotate_held_out(&common::repo().join("models/gripper_pointer.onnx"));
    let trained = annotate_held_out(&model);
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
        held_out().ds.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--json",
    ]);
    let eval: serde_json::Value = serde_json::from_str(&eval).unwrap();
    assert_eq!(eval["reference"], "model");
    assert!(eval["median_px"].as_f64().unwrap() < 0.5, "{eval}");

    onnxruntime_agrees(&model);
}

/// The model in plain onnxruntime (Python) gives the same heatmap peaks as through tracekit.
fn onnxruntime_agrees(model: &Path) {
    use tracekit_annotate::pointer::{PointerMethod, PointerOptions};
    let set = held_out();
    let reader = DatasetReader::open(&set.ds).unwrap();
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
        r#"
import json, sys, numpy as np, onnxruntime as ort
model, path, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
x = np.fromfile(path, dtype=np.uint8).reshape(n, 224, 224, 3).astype(np.float32)
x = (x * np.float32(0.00392156862745098)).transpose(0, 3, 1, 2).copy()
sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
heat = sess.run(["heatmap"], {"image": x})[0][:, 0]
out = []
for h in heat:
    i, j = np.unravel_index(np.argmax(h), h.shape)
    peak = float(h[i, j])
    floor = 0.5 * max(peak, 0.0)
    sw = si = sj = 0.0
    for a in range(max(i - 2, 0), min(i + 3, h.shape[0])):
        for b in range(max(j - 2, 0), min(j + 3, h.shape[1])):
            w = max(float(h[a, b]) - floor, 0.0)
            sw += w; si += w * a; sj += w * b
    out.append([4.0 * sj / sw, 4.0 * si / sw, peak])
print(json.dumps(out))
"#,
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
    let ds = set.ds.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p.onnx");
    let o = out.to_str().unwrap();
    let fails = |args: &[&str], want: &str| {
        let r = common::run(args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(!r.status.success() && err.contains(want), "{args:?}: {err}");
        assert!(!out.exists(), "nothing is written");
    };
    fails(&["pointer", "train", ds, "--out", o], "has no annotations");
    // Points on 10 frames only.
    let pts = dir.path().join("pts.csv");
    let mut csv = String::from("episode,frame,x,y\n");
    for f in 0..10 {
        let t = set.truth[&(0, f)].unwrap();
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
        "episode 7 does not exist",
    );
    let _ = &set.rec;
}
