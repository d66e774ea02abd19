//! The ONNX pointer (default model and the mtcnn stand-ins through the same card path), its
//! errors, imported points and the camera fit, on synthetic recordings with ground truth.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use tracekit_annotate::{EpisodeInput, PointMethod};
use tracekit_annotate::{FitOptions, fit_camera};
use tracekit_annotate::{ImportOptions, ImportedPoints, PointUnits};
use tracekit_annotate::{PointerMethod, PointerOptions};
use tracekit_schema::{DatasetReader, Pose, StepProjection};

use crate::common;

/// Frames of a converted synthetic dataset with the generator's ground truth.
struct Synth {
    _dir: tempfile::TempDir,
    dataset: PathBuf,
    /// Per frame (episode index, frame index, jpeg, truth pixel if visible, ee position).
    frames: Vec<Frame>,
    width: u32,
    height: u32,
}

#[derive(Debug)]
struct Frame {
    episode: i64,
    frame: i64,
    jpeg: Vec<u8>,
    truth_px: Option<[f64; 2]>,
    ee: [f64; 3],
}

/// Three episodes of seed 77: the default pointer was built from seed 1000, so these frames
/// are new to it.
fn synth() -> &'static Synth {
    static SYNTH: OnceLock<Synth> = OnceLock::new();
    SYNTH.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let rec = dir.path().join("rec");
        let dataset = dir.path().join("ds");
        for args in [
            vec![
                "synth",
                "--out",
                rec.to_str().unwrap(),
                "--episodes",
                "3",
                "--seed",
                "77",
            ],
            vec![
                "convert",
                rec.to_str().unwrap(),
                "--out",
                dataset.to_str().unwrap(),
            ],
        ] {
            let out = common::run(&args);
            assert!(
                out.status.success(),
                "tracekit {args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        // Ground truth with pyarrow: (episode stem, time_ns) -> (visible, point_px, ee xyz).
        let truth = common::python(
            include_str!("py/pointer_truth.py"),
            &[&rec.join("ground_truth.parquet")],
        );
        let truth: Vec<(String, i64, bool, Option<[f64; 2]>, [f64; 3])> =
            serde_json::from_str(&truth).unwrap();
        let truth: HashMap<(String, i64), (bool, Option<[f64; 2]>, [f64; 3])> = truth
            .into_iter()
            .map(|(e, t, v, p, x)| ((e, t), (v, p, x)))
            .collect();
        let reader = DatasetReader::open(&dataset).unwrap();
        let cam = reader.meta().third_view().unwrap().clone();
        let ci = reader
            .meta()
            .cameras
            .iter()
            .position(|c| c.name == cam.name)
            .unwrap();
        let mut frames = Vec::new();
        for ep in reader.episodes() {
            let stem = Path::new(&ep.source)
                .file_stem()
                .unwrap()
                .to_string_lossy()
                .into_owned();
            let steps = reader
                .read_steps(ep.episode_index, &StepProjection::cameras(&[&cam.name]))
                .unwrap();
            for (i, s) in steps.iter().enumerate() {
                let (visible, px, ee) = truth[&(stem.clone(), s.time_ns)];
                frames.push(Frame {
                    episode: ep.episode_index,
                    frame: i as i64,
                    jpeg: s.images[ci].bytes.clone(),
                    truth_px: px.filter(|_| visible),
                    ee,
                });
            }
        }
        assert!(frames.len() > 200, "{} frames", frames.len());
        Synth {
            _dir: dir,
            dataset,
            frames,
            width: cam.width,
            height: cam.height,
        }
    })
}

fn default_pointer() -> PointerMethod {
    PointerMethod::load(
        &common::repo().join("models/gripper_pointer.onnx"),
        &PointerOptions::new().batch(16).threads(2),
    )
    .unwrap()
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// A base-frame position (as a pose, whose `position` is the schema's vector type).
fn position(xyz: [f64; 3]) -> Pose {
    Pose::from_xyz_xyzw(xyz, [0.0, 0.0, 0.0, 1.0]).unwrap()
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

#[test]
fn default_pointer_finds_the_synthetic_gripper_on_frames_it_was_not_built_from() {
    let s = synth();
    let pointer = default_pointer();
    let jpegs: Vec<&[u8]> = s.frames.iter().map(|f| f.jpeg.as_slice()).collect();
    let found = pointer.point_images(&jpegs).unwrap();
    assert_eq!(found.len(), s.frames.len());
    let mut errors = Vec::new();
    let mut misses = 0;
    for (f, d) in s.frames.iter().zip(&found) {
        let Some(truth) = f.truth_px else { continue };
        match d.point_px {
            Some(p) => errors.push(dist(p, truth)),
            None => misses += 1,
        }
    }
    errors.sort_by(f64::total_cmp);
    let visible = errors.len() + misses;
    let (median, p95) = (percentile(&errors, 0.5), percentile(&errors, 0.95));
    // Measured on seeds 5 and 77 (unseen): median 1.3 px, p95 3.8 px, no misses. The tool
    // point is the palm centre, inside a gripper about 20 x 25 px; the bounds leave room for
    // other scenes while staying well below the ~7 px of a plain colour centroid.
    let summary = format!(
        "{visible} visible frames: median {median:.2} px, p95 {p95:.2} px, max {:.2} px, {misses} misses",
        errors.last().copied().unwrap_or(0.0)
    );
    assert!(median < 2.0, "{summary}");
    assert!(p95 < 5.0, "{summary}");
    assert!(misses * 100 <= visible, "{summary}");
}

#[test]
fn the_pointer_is_a_point_method_on_dataset_episodes() {
    let s = synth();
    let reader = DatasetReader::open(&s.dataset).unwrap();
    let cam = reader.meta().third_view().unwrap().clone();
    let ep = &reader.episodes()[0];
    let steps = reader
        .read_steps(ep.episode_index, &StepProjection::cameras(&[&cam.name]))
        .unwrap();
    let frames: Vec<i64> = (0..steps.len() as i64).collect();
    let ci = reader
        .meta()
        .cameras
        .iter()
        .position(|c| c.name == cam.name)
        .unwrap();
    let pointer = default_pointer();
    assert!(pointer.needs_images());
    let input = EpisodeInput {
        record: ep,
        camera: &cam,
        camera_index: ci,
        steps: &steps,
        frame_indices: &frames,
    };
    let points = pointer.points(&input).unwrap();
    assert_eq!(points.len(), steps.len());
    let direct = pointer
        .point_images(
            &steps
                .iter()
                .map(|s| s.images[ci].bytes.as_slice())
                .collect::<Vec<_>>(),
        )
        .unwrap();
    for (p, d) in points.iter().zip(&direct) {
        assert_eq!(p.point_px, d.point_px);
        assert!((0.0..=1.0).contains(&p.confidence));
    }
    // Batch size does not change answers.
    let one = PointerMethod::load(
        &common::repo().join("models/gripper_pointer.onnx"),
        &PointerOptions::new().batch(1),
    )
    .unwrap();
    let again = one.point_images(&[&steps[3].images[ci].bytes]).unwrap();
    assert_eq!(again[0].point_px, direct[3].point_px);
    // Images without bytes are an error naming the frame.
    let bare = reader
        .read_steps(ep.episode_index, &StepProjection::without_images())
        .unwrap();
    let input = EpisodeInput {
        steps: &bare,
        ..input
    };
    let err = pointer.points(&input).unwrap_err().to_string();
    assert!(err.contains("frame 0"), "{err}");
}

#[test]
fn mtcnn_models_run_through_the_card_path_on_dataset_frames() {
    let s = synth();
    let onnx = common::shared_data().join("onnx");
    let cards = common::repo().join("models/cards");
    let jpegs: Vec<&[u8]> = s
        .frames
        .iter()
        .step_by(25)
        .map(|f| f.jpeg.as_slice())
        .collect();
    for (model, card) in [
        ("mtcnn_pnet.onnx", "mtcnn_pnet.toml"),
        ("mtcnn_onet.onnx", "mtcnn_onet.toml"),
    ] {
        let pointer = PointerMethod::load(
            &onnx.join(model),
            &PointerOptions::new().card(Some(cards.join(card))).batch(4),
        )
        .unwrap();
        let found = pointer.point_images(&jpegs).unwrap();
        assert_eq!(found.len(), jpegs.len());
        for d in &found {
            let p = d.point_px.unwrap_or_else(|| panic!("{model}: no point"));
            assert!(
                p[0] >= -0.5
                    && p[0] < s.width as f64 - 0.5
                    && p[1] >= -0.5
                    && p[1] < s.height as f64 - 0.5,
                "{model}: {p:?} outside the {}x{} image",
                s.width,
                s.height
            );
            assert!((0.0..=1.0).contains(&d.score), "{model}: score {}", d.score);
        }
        // The answers depend on the image: not every frame gives the same point.
        let first = found[0].point_px;
        assert!(
            found.iter().any(|d| d.point_px != first),
            "{model}: constant output"
        );
    }
}

#[test]
fn bad_models_and_cards_are_errors_naming_the_model_and_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let onnx = common::shared_data().join("onnx");
    let cards = common::repo().join("models/cards");
    // A file that is not a model.
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not a model at all").unwrap();
    std::fs::copy(cards.join("mtcnn_pnet.toml"), dir.path().join("junk.toml")).unwrap();
    let err = PointerMethod::load(&junk, &PointerOptions::new())
        .unwrap_err()
        .to_string();
    assert!(err.contains("junk.onnx"), "{err}");
    // A model without a card anywhere.
    let bare = dir.path().join("pnet.onnx");
    std::fs::copy(onnx.join("mtcnn_pnet.onnx"), &bare).unwrap();
    let err = PointerMethod::load(&bare, &PointerOptions::new())
        .unwrap_err()
        .to_string();
    assert!(err.contains("pnet.onnx") && err.contains("card"), "{err}");
    // The onet card on pnet: pnet's input is not the one the card describes.
    let err = PointerMethod::load(
        &onnx.join("mtcnn_pnet.onnx"),
        &PointerOptions::new().card(Some(cards.join("mtcnn_onet.toml"))),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("mtcnn_pnet.onnx") && err.contains("input_1"),
        "{err}"
    );
    // A card naming an output the model does not have.
    let text = std::fs::read_to_string(cards.join("mtcnn_onet.toml"))
        .unwrap()
        .replace("name = \"dense_6\"", "name = \"landmarks\"");
    let card = dir.path().join("wrong_output.toml");
    std::fs::write(&card, text).unwrap();
    let err = PointerMethod::load(
        &onnx.join("mtcnn_onet.onnx"),
        &PointerOptions::new().card(Some(card)),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("landmarks") && err.contains("dense_6"),
        "{err}"
    );
    // A model whose heatmap is NaN: sqrt(x - 2) of pixels in 0..1.
    let nan = dir.path().join("nan.onnx");
    common::python(include_str!("py/nan_heatmap_model.py"), &[&nan]);
    std::fs::copy(
        common::repo().join("models/gripper_pointer.toml"),
        dir.path().join("nan.toml"),
    )
    .unwrap();
    let pointer = PointerMethod::load(&nan, &PointerOptions::new()).unwrap();
    let err = pointer
        .point_images(&[synth().frames[0].jpeg.as_slice()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("nan.onnx") && err.contains("heatmap") && err.contains("not finite"),
        "{err}"
    );
    // A frame that is not an image.
    let err = default_pointer()
        .point_images(&[b"garbage".as_slice()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("frame 0"), "{err}");
}

#[test]
fn imported_points_in_every_format_and_rows_that_refer_to_nothing() {
    let s = synth();
    let reader = DatasetReader::open(&s.dataset).unwrap();
    let (w, h) = (s.width as f64, s.height as f64);
    let picks: Vec<&Frame> = s
        .frames
        .iter()
        .filter(|f| f.truth_px.is_some())
        .step_by(7)
        .take(12)
        .collect();
    let stem = |ep: i64| {
        Path::new(&reader.episode(ep).unwrap().source)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned()
    };
    let dir = tempfile::tempdir().unwrap();
    // CSV in pixels, CSV normalised, JSONL with Molmo (percent) and Molmo2 (0..1000) answers.
    let mut csv_px = String::from("episode,frame,x,y,score\n");
    let mut csv_norm = String::from("episode,frame,x,y\n");
    let mut jsonl = String::new();
    for (k, f) in picks.iter().enumerate() {
        let [x, y] = f.truth_px.unwrap();
        csv_px += &format!("{},{},{x},{y},0.75\n", f.episode, f.frame);
        csv_norm += &format!("{},{},{},{}\n", stem(f.episode), f.frame, x / w, y / h);
        let answer = if k % 2 == 0 {
            format!(
                "<point x=\"{:.3}\" y=\"{:.3}\" alt=\"robot gripper\">robot gripper</point>",
                100.0 * x / w,
                100.0 * y / h
            )
        } else {
            format!(
                "<points coords=\"1 1 {:.1} {:.1}\">robot gripper</points>",
                1000.0 * x / w,
                1000.0 * y / h
            )
        };
        jsonl += &serde_json::json!({"episode": f.episode, "frame": f.frame, "answer": answer})
            .to_string();
        jsonl.push('\n');
    }
    // Rows that refer to nothing: an unknown episode (index and name) and a frame past the end.
    csv_px += "99,0,10,10,1\n0,100000,10,10,1\n";
    csv_norm += "episode_9999,0,0.5,0.5\n";
    jsonl += "{\"episode\": 0, \"frame\": 1, \"answer\": \"There are none.\"}\n";
    let files = [
        ("px.csv", csv_px, PointUnits::Pixels, 0.02, 2),
        ("norm.csv", csv_norm, PointUnits::Normalized, 1e-4, 1),
        ("molmo.jsonl", jsonl, PointUnits::Pixels, 0.3, 0),
    ];
    for (name, text, units, tol, unknown) in files {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        let points = ImportedPoints::load(&path, &ImportOptions::new().units(units)).unwrap();
        let report = points.report(&reader).unwrap();
        assert_eq!(report.unmatched(), unknown, "{name}: {report:?}");
        assert_eq!(report.matched, report.rows - unknown, "{name}: {report:?}");
        let cam = reader.meta().third_view().unwrap().clone();
        for ep in reader.episodes() {
            let steps = reader
                .read_steps(ep.episode_index, &StepProjection::without_images())
                .unwrap();
            let frames: Vec<i64> = (0..steps.len() as i64).collect();
            let got = points
                .points(&EpisodeInput {
                    record: ep,
                    camera: &cam,
                    camera_index: 0,
                    steps: &steps,
                    frame_indices: &frames,
                })
                .unwrap();
            for (i, p) in got.iter().enumerate() {
                let want = picks
                    .iter()
                    .find(|f| f.episode == ep.episode_index && f.frame == i as i64);
                match (want, p.point_px) {
                    (Some(f), Some(q)) => {
                        assert!(
                            dist(q, f.truth_px.unwrap()) < tol,
                            "{name}: {q:?} vs {:?}",
                            f.truth_px
                        )
                    }
                    (None, None) => {}
                    other => panic!("{name}: episode {} frame {i}: {other:?}", ep.episode_index),
                }
            }
        }
    }
}

#[test]
fn a_camera_fitted_to_the_default_pointer_beats_the_raw_pointer() {
    let s = synth();
    let pointer = default_pointer();
    let jpegs: Vec<&[u8]> = s.frames.iter().map(|f| f.jpeg.as_slice()).collect();
    let found = pointer.point_images(&jpegs).unwrap();
    let (mut pts, mut px) = (Vec::new(), Vec::new());
    for (f, d) in s.frames.iter().zip(&found) {
        if let Some(p) = d.point_px {
            pts.push(position(f.ee).position);
            px.push(p);
        }
    }
    let fit = fit_camera(&pts, &px, s.width, s.height, &FitOptions::new()).unwrap();
    let (mut raw, mut fitted) = (Vec::new(), Vec::new());
    for (f, d) in s.frames.iter().zip(&found) {
        let (Some(truth), Some(p)) = (f.truth_px, d.point_px) else {
            continue;
        };
        raw.push(dist(p, truth));
        let q = fit.camera.project(&position(f.ee).position).unwrap();
        fitted.push(dist([q.x, q.y], truth));
    }
    raw.sort_by(f64::total_cmp);
    fitted.sort_by(f64::total_cmp);
    let summary = format!(
        "raw median {:.2} p95 {:.2}; fitted median {:.2} p95 {:.2}; inliers {:.2}, rmse {:.2} px",
        percentile(&raw, 0.5),
        percentile(&raw, 0.95),
        percentile(&fitted, 0.5),
        percentile(&fitted, 0.95),
        fit.inlier_ratio,
        fit.rmse_px
    );
    assert!(
        percentile(&fitted, 0.5) < percentile(&raw, 0.5),
        "{summary}"
    );
    assert!(
        percentile(&fitted, 0.95) < percentile(&raw, 0.95),
        "{summary}"
    );
    assert!(fit.inlier_ratio > 0.5, "{summary}");
}
