//! Tests: the annotation stage (`tracekit annotate`): projection into the sidecar, traces
//! checked by an independent reader, resume after an interrupted run, sharded runs merged,
//! validation of annotations, and projection against the synthetic recorder's ground truth.

use std::path::{Path, PathBuf};

use tracekit_annotate::Error;
use tracekit_annotate::StageOptions;
use tracekit_annotate::{EpisodeInput, FramePoint, PointMethod};
use tracekit_annotate::{Projection, ProjectionOptions};
use tracekit_schema::annotations::{
    Annotations, AnnotationsWriter, EpisodeTraces, validate_annotations,
};
use tracekit_schema::{
    Camera, CameraMeta, CameraRole, DatasetMeta, DatasetReader, DatasetWriter, EncodedImage,
    Episode, Pose, Step, WriterOptions,
};

use crate::common;

fn png() -> Vec<u8> {
    let img = image::RgbImage::from_pixel(320, 240, image::Rgb([90, 120, 60]));
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

/// A camera 1.2 m above the table looking straight down.
fn overhead() -> Camera {
    // Half a turn about x: optical z points down, optical y along -y.
    let base_from_camera = Pose::from_xyz_xyzw([0.4, 0.0, 1.2], [1.0, 0.0, 0.0, 0.0]).unwrap();
    Camera::pinhole(320, 240, 260.0, 260.0, 159.5, 119.5).with_base_from_camera(base_from_camera)
}

/// A dataset of `episodes` episodes whose end effector sweeps across the table; every third
/// episode leaves the image for a few frames at its end.
fn make_dataset(dir: &Path, episodes: usize, calibrated: bool) -> PathBuf {
    let image = png();
    let cameras = vec![CameraMeta {
        name: "third_view".into(),
        role: CameraRole::ThirdView,
        width: 320,
        height: 240,
        encoding: "png".into(),
        calibration: calibrated.then(overhead),
    }];
    let mut writer =
        DatasetWriter::create(dir, DatasetMeta::new(30.0, cameras), WriterOptions::new()).unwrap();
    for e in 0..episodes {
        let len = 20 + 7 * e;
        let steps = (0..len)
            .map(|i| {
                let s = i as f32 / (len - 1) as f32;
                let far = if e % 3 == 2 && i + 3 >= len { 2.0 } else { 0.0 };
                Step {
                    timestamp: i as f64 / 30.0,
                    time_ns: 1_000_000_000 + i as i64 * 33_333_333,
                    images: vec![EncodedImage {
                        bytes: image.clone(),
                        path: None,
                    }],
                    state: [
                        0.25 + 0.3 * s + far,
                        -0.15 + 0.02 * e as f32 + 0.2 * s,
                        0.1 + 0.05 * (s * 6.0).sin(),
                        0.0,
                        0.0,
                        0.0,
                        1.0,
                        if s > 0.5 { 1.0 } else { 0.0 },
                    ],
                    action: [0.0; 7],
                    joints: None,
                }
            })
            .collect();
        writer
            .write_episode(&Episode {
                task: format!("task {}", e % 2),
                group: "table".into(),
                success: true,
                source: format!("rec_{e}"),
                start_time_ns: 1_000_000_000,
                steps,
            })
            .unwrap();
    }
    writer.finish().unwrap();
    dir.to_path_buf()
}

fn annotation_files(dataset: &Path) -> Vec<(String, Vec<u8>)> {
    ["points.parquet", "traces.parquet", "annotation.json"]
        .iter()
        .map(|n| {
            let path = dataset.join("annotations").join(n);
            (
                n.to_string(),
                std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
            )
        })
        .collect()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

fn run_ok(args: &[&str]) -> String {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn cli_projection_writes_traces_that_pyarrow_reads() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = make_dataset(&tmp.path().join("ds"), 6, true);
    let ds_s = ds.to_str().unwrap();
    let out = run_ok(&["annotate", ds_s, "--json"]);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    let frames: u64 = (0..6).map(|e| 20 + 7 * e).sum();
    assert_eq!(summary["frames"], frames);
    assert_eq!(summary["episodes"], 6);
    assert_eq!(summary["k"], 5);
    // Episodes 2 and 5 leave the image for their last 3 frames: flagged, not filled.
    assert_eq!(summary["outside_frames"], 6);
    assert_eq!(summary["filled_frames"], 0);
    let flagged: Vec<&String> = summary["flagged"].as_object().unwrap().keys().collect();
    assert_eq!(flagged, ["2", "5"]);

    // The files as any Parquet reader sees them; the frames recomputed with numpy's linspace,
    // the pixels recomputed from the state with the camera matrix, in Python.
    let check = include_str!("py/read_traces_with_pyarrow.py");
    let result: serde_json::Value =
        serde_json::from_str(common::python(check, &[&ds]).trim()).unwrap();
    assert_eq!(result["rows"], frames);
    assert_eq!(result["mismatch"], 0);
    assert!(result["worst_px"].as_f64().unwrap() < 1e-3, "{result}");

    // The dataset with its annotations validates.
    let out = common::run(&["validate", ds_s]);
    assert!(
        out.status.success(),
        "validate: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // K other than 5 and a selection.
    let ds2 = make_dataset(&tmp.path().join("ds2"), 4, true);
    run_ok(&[
        "annotate",
        ds2.to_str().unwrap(),
        "--points",
        "3",
        "--episodes",
        "1..=2",
    ]);
    let ann = Annotations::open(&ds2).unwrap();
    assert_eq!(ann.meta().k, 3);
    let eps: Vec<i64> = ann
        .meta()
        .episodes
        .iter()
        .map(|q| q.episode_index)
        .collect();
    assert_eq!(eps, [1, 2]);
    let traces = ann.traces(1).unwrap();
    assert_eq!(traces.len(), 27);
    assert_eq!(traces.step_frames(0), [0, 13, 26]);
    assert_eq!(traces.step_frames(25), [25, 25, 26]);
}

#[test]
fn missing_calibration_is_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = make_dataset(&tmp.path().join("ds"), 1, false);
    let out = common::run(&["annotate", ds.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("`third_view`") && err.contains("no calibration"),
        "{err}"
    );
    assert!(
        err.contains("--method model") && err.contains("--method fit"),
        "{err}"
    );
    assert!(!ds.join("annotations/points.parquet").exists());
    // Bad options fail before any work.
    for args in [
        vec!["--points", "1"],
        vec!["--shard", "3/3"],
        vec!["--episodes", "7"],
        vec!["--method", "model"],
    ] {
        let mut full = vec!["annotate", ds.to_str().unwrap()];
        full.extend(args.iter().copied());
        let out = common::run(&full);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    }
    // The command line names the flag an option error is about, and what to run instead.
    let calibrated = make_dataset(&tmp.path().join("calibrated"), 1, true);
    let out = common::run(&["annotate", calibrated.to_str().unwrap(), "--points", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("invalid option --points") && err.contains("at least 2 points"),
        "{err}"
    );
    let out = common::run(&["annotate", ds.to_str().unwrap(), "--merge"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no shard folders") && err.contains("tracekit annotate --shard I/N"),
        "{err}"
    );
}

/// Projection that fails on one episode, as a crash or a kill would stop a run part-way.
struct FailOn {
    inner: Projection,
    episode: i64,
}

impl PointMethod for FailOn {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn needs_images(&self) -> bool {
        false
    }
    fn points(&self, episode: &EpisodeInput<'_>) -> tracekit_annotate::Result<Vec<FramePoint>> {
        if episode.episode_index() == self.episode {
            return Err(Error::Method {
                method: "projection".into(),
                episode: self.episode,
                source: "interrupted".into(),
            });
        }
        self.inner.points(episode)
    }
    fn info(&self) -> serde_json::Value {
        self.inner.info()
    }
}

fn projection(reader: &DatasetReader) -> Projection {
    let camera = tracekit_annotate::camera_of(reader, None).unwrap();
    Projection::new(reader.dir(), camera, &ProjectionOptions::new()).unwrap()
}

#[test]
fn an_interrupted_run_resumes_to_the_same_files() {
    let tmp = tempfile::tempdir().unwrap();
    let fresh = make_dataset(&tmp.path().join("fresh"), 9, true);
    let resumed = tmp.path().join("resumed");
    copy_dir(&fresh, &resumed);

    let reader = DatasetReader::open(&fresh).unwrap();
    let options = StageOptions::new().threads(2);
    tracekit_annotate::annotate(&reader, &projection(&reader), &options, &()).unwrap();
    let expected = annotation_files(&fresh);

    let reader = DatasetReader::open(&resumed).unwrap();
    let failing = FailOn {
        inner: projection(&reader),
        episode: 6,
    };
    let err = tracekit_annotate::annotate(&reader, &failing, &StageOptions::new().threads(1), &())
        .unwrap_err();
    assert!(err.to_string().contains("episode 6"), "{err}");
    // No annotation files yet; finished episodes kept in the work folder.
    assert!(!resumed.join("annotations/points.parquet").exists());
    let work = resumed.join("annotations/work");
    let kept = std::fs::read_dir(&work)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with("ep-")
        })
        .count();
    assert!(kept >= 1, "finished episodes are kept");
    // A kill in the middle of writing leaves a temporary file and, at worst, a damaged
    // episode file: both are ignored and redone.
    let damaged = work.join("ep-00000008.parquet");
    let intact = kept - usize::from(damaged.exists());
    std::fs::write(work.join(".ep-00000007.parquet.999.tmp"), b"half").unwrap();
    std::fs::write(&damaged, b"PAR1 not really").unwrap();

    let summary =
        tracekit_annotate::annotate(&reader, &projection(&reader), &options, &()).unwrap();
    assert_eq!(summary.resumed_episodes, intact);
    assert!(summary.resumed_episodes >= 1);
    assert_eq!(annotation_files(&resumed), expected);
    assert!(!work.exists(), "the work folder is removed at the end");

    // Other settings do not reuse stale work: a run with K = 4 after an interrupted K = 5 run.
    let err = tracekit_annotate::annotate(&reader, &failing, &StageOptions::new(), &());
    assert!(err.is_err());
    let summary = tracekit_annotate::annotate(
        &reader,
        &projection(&reader),
        &StageOptions::new().points(4),
        &(),
    )
    .unwrap();
    assert_eq!(summary.resumed_episodes, 0);
    assert_eq!(Annotations::open(&resumed).unwrap().meta().k, 4);
}

#[test]
fn three_shards_merge_into_the_files_of_one_run() {
    let tmp = tempfile::tempdir().unwrap();
    let single = make_dataset(&tmp.path().join("single"), 8, true);
    let sharded = tmp.path().join("sharded");
    copy_dir(&single, &sharded);
    let sharded_s = sharded.to_str().unwrap();
    run_ok(&["annotate", single.to_str().unwrap()]);

    // Merging before every shard is done is refused.
    run_ok(&["annotate", sharded_s, "--shard", "0/3"]);
    let out = common::run(&["annotate", sharded_s, "--merge"]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("shards [1, 2] of 3 are missing"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    run_ok(&["annotate", sharded_s, "--shard", "2/3"]);
    run_ok(&["annotate", sharded_s, "--shard", "1/3"]);
    // Disjoint outputs, one folder per shard.
    let mut all = Vec::new();
    for i in 0..3 {
        let ann =
            Annotations::open_dir(&sharded.join(format!("annotations/shard-{i:05}-of-00003")))
                .unwrap();
        all.extend(ann.meta().episodes.iter().map(|q| q.episode_index));
    }
    all.sort();
    assert_eq!(all, (0..8).collect::<Vec<i64>>());
    let out = run_ok(&["annotate", sharded_s, "--merge", "--json"]);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["episodes"], 8);
    assert_eq!(annotation_files(&sharded), annotation_files(&single));
    assert!(!sharded.join("annotations/shard-00000-of-00003").exists());
}

#[test]
fn validation_finds_inconsistent_annotations() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = make_dataset(&tmp.path().join("ds"), 3, true);
    let reader = DatasetReader::open(&ds).unwrap();
    tracekit_annotate::annotate(&reader, &projection(&reader), &StageOptions::new(), &()).unwrap();
    assert!(validate_annotations(&reader).is_empty());

    // Rewrite the annotations with a wrong mask, a frame past the end, and one episode missing.
    let ann = Annotations::open(&ds).unwrap();
    let mut meta = ann.meta().clone();
    meta.episodes.clear();
    let episodes: Vec<_> = ann.iter_episodes().unwrap().map(|r| r.unwrap()).collect();
    let mut writer = AnnotationsWriter::create(&ds.join("annotations"), meta).unwrap();
    for (points, traces, quality) in episodes.into_iter().take(2) {
        let mut traces: EpisodeTraces = traces;
        if points.episode_index == 0 {
            traces.valid[1] = !traces.valid[1];
            traces.frames[7] = 99;
        }
        writer.write_episode(&points, &traces, quality).unwrap();
    }
    writer.finish().unwrap();
    let problems = validate_annotations(&reader);
    let text: Vec<String> = problems
        .iter()
        .map(|p| {
            format!(
                "{} {:?} {:?} {:?}: {}",
                p.file, p.episode, p.frame, p.column, p.message
            )
        })
        .collect();
    let has = |needle: &str| text.iter().any(|t| t.contains(needle));
    assert!(has("marked invalid but frame"), "{text:#?}");
    assert!(has("refers to frame 99, past the episode"), "{text:#?}");
    assert!(
        has("Some(2) None None: episode has no annotations"),
        "{text:#?}"
    );
    // And `tracekit validate` fails on it.
    let out = common::run(&["validate", ds.to_str().unwrap()]);
    assert!(!out.status.success());

    // A traces file that no longer matches annotation.json (an interrupted write).
    std::fs::write(ds.join("annotations/traces.parquet"), b"PAR1").unwrap();
    let problems = validate_annotations(&reader);
    assert!(
        problems.iter().any(|p| p.message.contains("interrupted")),
        "{problems:?}"
    );
}

#[test]
fn projection_on_synthetic_recordings_matches_ground_truth() {
    use arrow::array::{
        Array, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, StringArray,
    };
    use std::collections::HashMap;
    use tracekit_schema::StepProjection;

    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    let ds = tmp.path().join("ds");
    run_ok(&[
        "synth",
        "--out",
        rec.to_str().unwrap(),
        "--episodes",
        "2",
        "--seed",
        "3",
    ]);
    run_ok(&[
        "convert",
        rec.to_str().unwrap(),
        "--out",
        ds.to_str().unwrap(),
    ]);
    run_ok(&["annotate", ds.to_str().unwrap()]);

    // The generator's truth: (file stem, time_ns) -> (pixel, visible).
    let mut truth: HashMap<(String, i64), (Option<[f32; 2]>, bool)> = HashMap::new();
    for batch in tracekit_schema::read_parquet(&rec.join("ground_truth.parquet")).unwrap() {
        let col = |name: &str| batch.column_by_name(name).unwrap();
        let episode = col("episode")
            .as_any()
            .downcast_ref::<StringArray>()
            .unwrap();
        let time = col("time_ns")
            .as_any()
            .downcast_ref::<Int64Array>()
            .unwrap();
        let px = col("point_px")
            .as_any()
            .downcast_ref::<FixedSizeListArray>()
            .unwrap();
        let values = px.values().as_any().downcast_ref::<Float32Array>().unwrap();
        let visible = col("visible")
            .as_any()
            .downcast_ref::<BooleanArray>()
            .unwrap();
        for r in 0..batch.num_rows() {
            let o = (px.offset() + r) * 2;
            let p = px
                .is_valid(r)
                .then(|| [values.value(o), values.value(o + 1)]);
            truth.insert(
                (episode.value(r).to_string(), time.value(r)),
                (p, visible.value(r)),
            );
        }
    }

    let reader = DatasetReader::open(&ds).unwrap();
    let ann = Annotations::open(&ds).unwrap();
    let mut errors = Vec::new();
    for record in reader.episodes() {
        let stem = Path::new(&record.source)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let steps = reader
            .read_steps(record.episode_index, &StepProjection::without_images())
            .unwrap();
        let points = ann.points(record.episode_index).unwrap();
        assert_eq!(points.len(), steps.len());
        for (f, step) in steps.iter().enumerate() {
            let (gt, visible) = truth
                .get(&(stem.clone(), step.time_ns))
                .unwrap_or_else(|| panic!("{stem} frame at {} has no ground truth", step.time_ns));
            match (points.point_px[f], visible, gt) {
                (Some([x, y]), true, Some([gx, gy])) => {
                    errors.push(((x - gx).powi(2) + (y - gy).powi(2)).sqrt())
                }
                // Not visible (behind the camera or outside the image): no point.
                (None, false, _) => {}
                other => panic!("{stem} frame {f}: annotation vs truth {other:?}"),
            }
        }
    }
    errors.sort_by(f32::total_cmp);
    let max = *errors.last().unwrap();
    let median = errors[errors.len() / 2];
    assert!(errors.len() > 100, "{} frames compared", errors.len());
    assert!(
        max < 0.5,
        "projection error: median {median} px, max {max} px"
    );
}
