//! The loop for uncalibrated rigs: `tracekit frames` out, a pointing model's answers in
//! (`--import-points`), a camera fitted from a few of them (`--method fit`), on synthetic
//! recordings whose true gripper pixels are known. Answers are made from the ground truth with
//! Gaussian pointing noise and gross outliers, in Molmo2's `<points coords=..>` format.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use tracekit_schema::Rng;
use tracekit_schema::annotations::{AnnotationMeta, Annotations};
use tracekit_schema::{DatasetMeta, DatasetReader, StepProjection};

use crate::common;

/// A converted synthetic dataset with the generator's true pixel of every frame (also the
/// ground truth of `rig_pointer`).
pub(crate) struct Rig {
    _dir: tempfile::TempDir,
    pub(crate) dataset: PathBuf,
    /// Per episode index: the true pixel of each frame (None: not visible).
    pub(crate) truth: Vec<Vec<Option<[f64; 2]>>>,
    /// Per episode index: the source stem.
    stems: Vec<String>,
    width: u32,
    height: u32,
}

fn tracekit_ok(args: &[&str]) -> String {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn make_rig(extra: &[&str]) -> Rig {
    make_rig_of(20, extra)
}

/// `tracekit synth --episodes EPISODES EXTRA..`, converted, with the truth of every frame.
pub(crate) fn make_rig_of(episodes: usize, extra: &[&str]) -> Rig {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let dataset = dir.path().join("ds");
    let episodes = episodes.to_string();
    let mut synth = vec![
        "synth",
        "--out",
        rec.to_str().unwrap(),
        "--episodes",
        &episodes,
    ];
    synth.extend_from_slice(extra);
    tracekit_ok(&synth);
    tracekit_ok(&[
        "convert",
        rec.to_str().unwrap(),
        "--out",
        dataset.to_str().unwrap(),
    ]);
    let truth = common::python(
        include_str!("py/rig_truth.py"),
        &[&rec.join("ground_truth.parquet")],
    );
    let truth: Vec<(String, i64, bool, Option<[f64; 2]>)> = serde_json::from_str(&truth).unwrap();
    let truth: HashMap<(String, i64), Option<[f64; 2]>> = truth
        .into_iter()
        .map(|(e, t, v, p)| ((e, t), p.filter(|_| v)))
        .collect();
    let reader = DatasetReader::open(&dataset).unwrap();
    let cam = reader.meta().third_view().unwrap().clone();
    let mut per_episode = Vec::new();
    let mut stems = Vec::new();
    for (i, ep) in reader.episodes().iter().enumerate() {
        assert_eq!(ep.episode_index, i as i64);
        let stem = Path::new(&ep.source)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let steps = reader
            .read_steps(ep.episode_index, &StepProjection::without_images())
            .unwrap();
        per_episode.push(
            steps
                .iter()
                .map(|s| truth[&(stem.clone(), s.time_ns)])
                .collect(),
        );
        stems.push(stem);
    }
    Rig {
        _dir: dir,
        dataset,
        truth: per_episode,
        stems,
        width: cam.width,
        height: cam.height,
    }
}

/// One dataset, camera fixed.
fn rig() -> &'static Rig {
    static RIG: OnceLock<Rig> = OnceLock::new();
    RIG.get_or_init(|| make_rig(&["--seed", "15"]))
}

/// Two recording days: from episode 10 on the third view stands 12 cm further back and to the
/// side, and a little higher.
fn two_days() -> &'static Rig {
    static RIG: OnceLock<Rig> = OnceLock::new();
    RIG.get_or_init(|| make_rig(&["--seed", "16", "--camera-move", "10:0.10,-0.12,0.06"]))
}

/// What the dataset knows of its camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Known {
    /// Intrinsics (CameraInfo) but no extrinsic, as a ROS 1 bag without `/tf_static` gives.
    Intrinsics,
    /// Nothing.
    Nothing,
}

/// A copy of the dataset's files (steps shared by hard links) with its calibration reduced.
pub(crate) fn variant(rig: &Rig, known: Known, into: &Path) -> PathBuf {
    let ds = into.join("ds");
    copy_tree(&rig.dataset, &ds);
    let mut meta = DatasetMeta::load(&ds).unwrap();
    for c in &mut meta.cameras {
        match known {
            Known::Intrinsics => {
                if let Some(cal) = &mut c.calibration {
                    cal.base_from_camera = None;
                }
            }
            Known::Nothing => c.calibration = None,
        }
    }
    std::fs::remove_file(ds.join("dataset.json")).unwrap();
    meta.save(&ds).unwrap();
    ds
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            if entry.file_name() != "annotations" {
                copy_tree(&entry.path(), &target);
            }
        } else if entry.file_name() == "dataset.json" {
            std::fs::copy(entry.path(), &target).unwrap();
        } else {
            std::fs::hard_link(entry.path(), &target).unwrap();
        }
    }
}

/// Box-Muller on `1 - u` (never 0), the draw these fixtures were made with.
fn gauss(rng: &mut Rng) -> f64 {
    let u1 = 1.0 - rng.f64();
    let u2 = rng.f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A Molmo2 answer for a frame: the truth with noise, or (outliers) anywhere in the image.
fn answer(rig: &Rig, truth: [f64; 2], noise: f64, outliers: f64, rng: &mut Rng) -> String {
    let (w, h) = (f64::from(rig.width), f64::from(rig.height));
    let [x, y] = if rng.f64() < outliers {
        [rng.f64() * w, rng.f64() * h]
    } else {
        [truth[0] + noise * gauss(rng), truth[1] + noise * gauss(rng)]
    };
    let (x, y) = (
        (1000.0 * x / w).clamp(0.0, 1000.0),
        (1000.0 * y / h).clamp(0.0, 1000.0),
    );
    format!("<points coords=\"1 1 {x:.1} {y:.1}\" alt=\"robot gripper\">robot gripper</points>")
}

/// Answers (JSONL) for a random `fraction` of the visible frames.
pub(crate) fn random_answers(
    rig: &Rig,
    fraction: f64,
    noise: f64,
    outliers: f64,
    seed: u64,
) -> String {
    let mut rng = Rng::from_state(seed);
    let mut out = String::new();
    for (e, frames) in rig.truth.iter().enumerate() {
        for (f, t) in frames.iter().enumerate() {
            let Some(t) = t else { continue };
            if rng.f64() >= fraction {
                continue;
            }
            let a = answer(rig, *t, noise, outliers, &mut rng);
            out +=
                &serde_json::json!({"episode": rig.stems[e], "frame": f, "answer": a}).to_string();
            out.push('\n');
        }
    }
    out
}

/// Errors of the annotated points against the truth over every visible frame, sorted, and the
/// number of visible frames without a point.
pub(crate) fn errors(rig: &Rig, ds: &Path) -> (Vec<f64>, usize) {
    let ann = Annotations::open(ds).unwrap();
    let mut errs = Vec::new();
    let mut missing = 0;
    for (e, frames) in rig.truth.iter().enumerate() {
        let points = ann.points(e as i64).unwrap();
        assert_eq!(points.len(), frames.len());
        for (t, p) in frames.iter().zip(&points.point_px) {
            let Some(t) = t else { continue };
            match p {
                Some(p) => errs.push(
                    ((f64::from(p[0]) - t[0]).powi(2) + (f64::from(p[1]) - t[1]).powi(2)).sqrt(),
                ),
                None => missing += 1,
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    (errs, missing)
}

pub(crate) fn pct(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

struct Outcome {
    median: f64,
    p95: f64,
    valid: f64,
    summary: serde_json::Value,
    method_info: serde_json::Value,
}

/// `tracekit annotate DS --method fit --import-points FILE EXTRA..` with `answers` in FILE
/// (`name` beside the dataset).
pub(crate) fn annotate_fit(
    ds: &Path,
    name: &str,
    answers: &str,
    extra: &[&str],
) -> std::process::Output {
    let file = ds.parent().unwrap().join(name);
    std::fs::write(&file, answers).unwrap();
    let mut args = vec![
        "annotate",
        ds.to_str().unwrap(),
        "--method",
        "fit",
        "--import-points",
        file.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    common::run(&args)
}

/// Annotate `ds` with `--method fit` on `answers`, then measure against the truth.
fn fit_and_measure(rig: &Rig, ds: &Path, answers: &str, extra: &[&str]) -> Outcome {
    let mut extra = extra.to_vec();
    extra.push("--json");
    let out = annotate_fit(ds, "answers.jsonl", answers, &extra);
    assert!(
        out.status.success(),
        "annotate: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (errs, missing) = errors(rig, ds);
    let meta = AnnotationMeta::load(&ds.join("annotations")).unwrap();
    Outcome {
        median: pct(&errs, 0.5),
        p95: pct(&errs, 0.95),
        valid: errs.len() as f64 / (errs.len() + missing) as f64,
        summary,
        method_info: meta.method_info,
    }
}

fn frames_in(rig: &Rig) -> usize {
    rig.truth.iter().map(Vec::len).sum()
}

#[test]
fn with_intrinsics_one_percent_of_frames_place_every_frame() {
    let rig = rig();
    let dir = tempfile::tempdir().unwrap();
    let ds = variant(rig, Known::Intrinsics, dir.path());
    let answers = random_answers(rig, 0.01, 3.0, 0.2, 7);
    let rows = answers.lines().count();
    let o = fit_and_measure(rig, &ds, &answers, &[]);
    let what = format!(
        "{rows} answers for {} frames: median {:.2} px, p95 {:.2} px, valid {:.3}, fit {}",
        frames_in(rig),
        o.median,
        o.p95,
        o.valid,
        o.summary["fit"]
    );
    assert!(o.median < 1.5 && o.p95 < 3.0, "{what}");
    assert!(o.valid > 0.99, "{what}");
    assert_eq!(o.method_info["intrinsics_known"], true, "{what}");
    let cameras = o.method_info["cameras"].as_array().unwrap();
    assert_eq!(cameras.len(), 1, "{what}");
    assert_eq!(cameras[0]["model"], "extrinsic", "{what}");
    // The saved camera carries its inliers, RMS and the frames it rests on.
    let used = cameras[0]["frames_used"].as_array().unwrap();
    assert_eq!(used.len() as u64, cameras[0]["inliers"].as_u64().unwrap());
    assert!(cameras[0]["rmse_px"].as_f64().unwrap() > 0.5, "{what}");
    let meta = AnnotationMeta::load(&ds.join("annotations")).unwrap();
    assert!(meta.fitted_camera.is_some());
}

#[test]
fn a_calibration_file_gives_the_intrinsics() {
    let rig = rig();
    let dir = tempfile::tempdir().unwrap();
    let mut cal = DatasetMeta::load(&rig.dataset)
        .unwrap()
        .third_view()
        .unwrap()
        .calibration
        .unwrap();
    cal.base_from_camera = None;
    let ds = variant(rig, Known::Nothing, dir.path());
    let file = dir.path().join("intrinsics.json");
    std::fs::write(&file, serde_json::to_string(&cal).unwrap()).unwrap();
    let answers = random_answers(rig, 0.01, 3.0, 0.2, 7);
    let o = fit_and_measure(
        rig,
        &ds,
        &answers,
        &["--intrinsics", file.to_str().unwrap()],
    );
    assert_eq!(o.method_info["intrinsics_known"], true);
    assert!(
        o.median < 1.5 && o.p95 < 3.0,
        "{:.2} {:.2}",
        o.median,
        o.p95
    );
    // A file that is not a camera is an error naming it.
    std::fs::write(&file, "{\"fx\": 1}").unwrap();
    let out = annotate_fit(
        &ds,
        "a.jsonl",
        &answers,
        &["--intrinsics", file.to_str().unwrap()],
    );
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("intrinsics.json"));
}

#[test]
fn without_intrinsics_ten_percent_of_frames_fit_the_full_camera() {
    let rig = rig();
    let dir = tempfile::tempdir().unwrap();
    let ds = variant(rig, Known::Nothing, dir.path());
    let answers = random_answers(rig, 0.10, 3.0, 0.2, 8);
    let o = fit_and_measure(rig, &ds, &answers, &[]);
    let what = format!(
        "median {:.2} px, p95 {:.2} px, valid {:.3}, fit {}",
        o.median, o.p95, o.valid, o.summary["fit"]
    );
    assert!(o.median < 1.5, "{what}");
    assert_eq!(o.method_info["intrinsics_known"], false, "{what}");
    assert_eq!(o.method_info["cameras"][0]["model"], "full", "{what}");
}

/// Read `frames.jsonl` rows.
fn frame_rows(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("frames.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn a_camera_that_moved_between_days_gets_two_cameras() {
    let rig = two_days();
    let dir = tempfile::tempdir().unwrap();
    let ds = variant(rig, Known::Intrinsics, dir.path());
    // Four frames per episode (about 2.7 % of the frames) from `tracekit frames`: with fewer,
    // the episodes at the boundary have too little evidence of their own to pick a day.
    let out = dir.path().join("frames");
    tracekit_ok(&[
        "frames",
        ds.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--per-episode",
        "4",
    ]);
    let mut rng = Rng::from_state(21);
    let mut answers = String::new();
    for row in frame_rows(&out) {
        let (e, f) = (
            row["episode"].as_u64().unwrap() as usize,
            row["frame"].as_u64().unwrap() as usize,
        );
        let Some(t) = rig.truth[e][f] else { continue };
        let mut row = row;
        row["answer"] = answer(rig, t, 3.0, 0.2, &mut rng).into();
        answers += &row.to_string();
        answers.push('\n');
    }
    let o = fit_and_measure(rig, &ds, &answers, &[]);
    let cameras = o.method_info["cameras"].as_array().unwrap();
    let what = format!(
        "median {:.2} px, p95 {:.2} px, valid {:.3}, cameras {}",
        o.median,
        o.p95,
        o.valid,
        serde_json::Value::Array(
            cameras
                .iter()
                .map(|c| serde_json::json!([
                    c["first_episode"],
                    c["last_episode"],
                    c["inliers"],
                    c["correspondences"],
                    c["rmse_px"]
                ]))
                .collect()
        )
    );
    assert_eq!(cameras.len(), 2, "{what}");
    assert_eq!(cameras[0]["first_episode"], 0, "{what}");
    assert_eq!(cameras[1]["first_episode"], 10, "{what}");
    assert_eq!(cameras[1]["last_episode"], 19, "{what}");
    assert!(o.median < 1.5 && o.p95 < 3.0, "{what}");
    // Each day on its own within the bounds.
    let ann = Annotations::open(&ds).unwrap();
    for (days, name) in [(0..10, "day 1"), (10..20, "day 2")] {
        let mut errs = Vec::new();
        for e in days {
            let p = ann.points(e as i64).unwrap();
            for (t, q) in rig.truth[e].iter().zip(&p.point_px) {
                if let (Some(t), Some(q)) = (t, q) {
                    errs.push(
                        ((f64::from(q[0]) - t[0]).powi(2) + (f64::from(q[1]) - t[1]).powi(2))
                            .sqrt(),
                    );
                }
            }
        }
        errs.sort_by(f64::total_cmp);
        assert!(
            pct(&errs, 0.5) < 1.5 && pct(&errs, 0.95) < 3.0,
            "{name}: median {:.2}, p95 {:.2}; {what}",
            pct(&errs, 0.5),
            pct(&errs, 0.95)
        );
    }
    // One camera only (--max-cameras 1) cannot explain both days.
    let one = fit_and_measure(rig, &ds, &answers, &["--max-cameras", "1"]);
    assert!(one.p95 > 3.0, "one camera: p95 {:.2}", one.p95);
}

#[test]
fn frames_then_import_round_trips_exactly() {
    let rig = rig();
    let dir = tempfile::tempdir().unwrap();
    let ds = variant(rig, Known::Nothing, dir.path());
    let out = dir.path().join("frames");
    let line = tracekit_ok(&[
        "frames",
        ds.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--per-episode",
        "4",
        "--episodes",
        "0..6",
    ]);
    assert!(line.contains("24 frames"), "{line}");
    let rows = frame_rows(&out);
    assert_eq!(rows.len(), 24);
    let reader = DatasetReader::open(&ds).unwrap();
    let cam = reader.meta().third_view().unwrap().clone();
    let ci = reader
        .meta()
        .cameras
        .iter()
        .position(|c| c.name == cam.name)
        .unwrap();
    let mut answers = String::new();
    let mut want: HashMap<(i64, i64), [f32; 2]> = HashMap::new();
    for row in &rows {
        let (e, f) = (
            row["episode"].as_i64().unwrap(),
            row["frame"].as_i64().unwrap(),
        );
        // The stored bytes, not re-encoded, and the row's fields.
        let steps = reader
            .read_steps(e, &StepProjection::cameras(&[&cam.name]))
            .unwrap();
        let bytes = std::fs::read(out.join(row["file"].as_str().unwrap())).unwrap();
        assert_eq!(bytes, steps[f as usize].images[ci].bytes, "{row}");
        assert_eq!(row["time_ns"].as_i64().unwrap(), steps[f as usize].time_ns);
        assert_eq!(row["source"], rig.stems[e as usize].as_str());
        assert_eq!(
            (row["width"].as_u64(), row["height"].as_u64()),
            (Some(u64::from(rig.width)), Some(u64::from(rig.height)))
        );
        // Answers at the true pixels, in the row as written.
        let t = rig.truth[e as usize][f as usize].expect("visible");
        let t32 = [t[0] as f32, t[1] as f32];
        want.insert((e, f), t32);
        let mut row = row.clone();
        row["x"] = f64::from(t32[0]).into();
        row["y"] = f64::from(t32[1]).into();
        answers += &row.to_string();
        answers.push('\n');
    }
    // Four frames per episode, spread: no two within 5 frames of each other.
    for e in 0..6 {
        let mut f: Vec<i64> = want.keys().filter(|k| k.0 == e).map(|k| k.1).collect();
        f.sort();
        assert_eq!(f.len(), 4);
        assert!(f.windows(2).all(|w| w[1] - w[0] > 5), "episode {e}: {f:?}");
    }
    let file = dir.path().join("answers.jsonl");
    std::fs::write(&file, answers).unwrap();
    tracekit_ok(&[
        "annotate",
        ds.to_str().unwrap(),
        "--import-points",
        file.to_str().unwrap(),
        "--episodes",
        "0..6",
        "--max-gap",
        "0",
    ]);
    let ann = Annotations::open(&ds).unwrap();
    for e in 0..6 {
        let p = ann.points(e).unwrap();
        for (f, q) in p.point_px.iter().enumerate() {
            assert_eq!(
                *q,
                want.get(&(e, f as i64)).copied(),
                "episode {e} frame {f}"
            );
        }
    }
    // The output folder is not overwritten.
    let again = common::run(&[
        "frames",
        ds.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
}

#[test]
fn answers_that_refer_to_nothing_are_errors_with_counts() {
    let rig = rig();
    let dir = tempfile::tempdir().unwrap();
    let ds = variant(rig, Known::Intrinsics, dir.path());
    let annotate = |name: &str, text: &str| annotate_fit(&ds, name, text, &[]);
    let run = |name: &str, text: &str| {
        let out = annotate(name, text);
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    // A file for another dataset: no episode matches.
    let other: String = (0..30)
        .map(|i| format!("{{\"episode\": \"run_{i:03}\", \"frame\": 3, \"x\": 10, \"y\": 20}}\n"))
        .collect();
    let (ok, err) = run("other.jsonl", &other);
    assert!(!ok);
    assert!(
        err.contains("another dataset")
            && err.contains("0 of 30 rows")
            && err.contains("30 name no episode"),
        "{err}"
    );
    // Unparsable answers: every bad line counted.
    let mut bad = random_answers(rig, 0.02, 1.0, 0.0, 3);
    bad += "{\"episode\": 0, \"frame\": 2, \"answer\": \"<points coords=\\\"1 1 1500 20\\\">g</points>\"}\n";
    bad += "{\"episode\": 0, \"frame\": 3, \"answer\": \"<point x=\\\"abc\\\" y=\\\"1\\\">\"}\n";
    bad += "not json\n";
    let (ok, err) = run("bad.jsonl", &bad);
    assert!(!ok);
    assert!(
        err.contains("3 of") && err.contains("rows are malformed"),
        "{err}"
    );
    // Every answer says "no gripper".
    let none: String = (0..20)
        .map(|f| format!("{{\"episode\": 0, \"frame\": {f}, \"answer\": \"There are none.\"}}\n"))
        .collect();
    let (ok, err) = run("none.jsonl", &none);
    assert!(!ok);
    assert!(err.contains("no matched row holds a point"), "{err}");
    // Frames that do not exist beside good answers: annotated, and counted in the summary.
    let mut some = random_answers(rig, 0.02, 1.0, 0.0, 4);
    some += "{\"episode\": 0, \"frame\": 99999, \"x\": 1, \"y\": 2}\n";
    let out = annotate("some.jsonl", &some);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = String::from_utf8_lossy(&out.stdout);
    assert!(line.contains("1 imported rows matched no frame"), "{line}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("a frame the episode does not have"));
}

/// The error table of docs/pointer.md: `cargo test --test tests fit::error_table -- --ignored
/// --nocapture`. Prints, does not assert.
#[test]
#[ignore]
#[allow(clippy::print_stdout)]
fn error_table() {
    let rig = rig();
    println!(
        "{} frames, {} episodes, {}x{}",
        frames_in(rig),
        rig.truth.len(),
        rig.width,
        rig.height
    );
    println!(
        "| known | pointed | noise px | outliers | answers | median px | p95 px | valid | inliers | RMS px | fit s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for known in [Known::Intrinsics, Known::Nothing] {
        for fraction in [0.005, 0.01, 0.03, 0.10, 0.30] {
            for (noise, outliers) in [(1.0, 0.0), (3.0, 0.2), (5.0, 0.3)] {
                let dir = tempfile::tempdir().unwrap();
                let ds = variant(rig, known, dir.path());
                let answers = random_answers(rig, fraction, noise, outliers, 7);
                let n = answers.lines().count();
                let out = annotate_fit(&ds, "answers.jsonl", &answers, &["--json"]);
                let label = format!(
                    "| {} | {:.1} % | {noise} | {:.0} % | {n} |",
                    if known == Known::Intrinsics {
                        "intrinsics"
                    } else {
                        "nothing"
                    },
                    100.0 * fraction,
                    100.0 * outliers
                );
                if !out.status.success() {
                    let err = String::from_utf8_lossy(&out.stderr);
                    println!(
                        "{label} error: {} |||||",
                        err.trim().lines().last().unwrap_or("")
                    );
                    continue;
                }
                let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
                let (errs, missing) = errors(rig, &ds);
                let fit = &s["fit"];
                let inl: u64 = fit["cameras"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|c| c["inliers"].as_u64().unwrap())
                    .sum();
                let cor: u64 = fit["cameras"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|c| c["correspondences"].as_u64().unwrap())
                    .sum();
                let rms = fit["cameras"][0]["rmse_px"].as_f64().unwrap_or(f64::NAN);
                println!(
                    "{label} {:.2} | {:.2} | {:.3} | {inl}/{cor} | {rms:.2} | {:.3} |",
                    pct(&errs, 0.5),
                    pct(&errs, 0.95),
                    errs.len() as f64 / (errs.len() + missing) as f64,
                    fit["fit_secs"].as_f64().unwrap()
                );
            }
        }
    }
}
