//! Tests: the dataset format (round trip, interop with pyarrow, validation, atomicity).

use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, Int64Array, RecordBatch};
use tracekit_schema::annotations::{
    AnnotationMeta, AnnotationsWriter, EpisodePoints, EpisodeQuality, EpisodeTraces,
};
use tracekit_schema::format;
use tracekit_schema::read_parquet;
use tracekit_schema::validate::{ValidateOptions, validate};
use tracekit_schema::write_batches;
use tracekit_schema::{
    Camera, CameraMeta, CameraRole, DatasetMeta, DatasetReader, DatasetWriter, EncodedImage,
    Episode, EpisodeInfo, Step, StepProjection, WriterOptions,
};

use crate::common;

fn meta() -> DatasetMeta {
    let cal = Camera::pinhole(32, 24, 30.0, 30.0, 15.5, 11.5);
    DatasetMeta::new(
        30.0,
        vec![
            CameraMeta {
                name: "third_view".into(),
                role: CameraRole::ThirdView,
                width: 32,
                height: 24,
                encoding: "jpeg".into(),
                calibration: Some(cal),
            },
            CameraMeta {
                name: "wrist".into(),
                role: CameraRole::Wrist,
                width: 16,
                height: 12,
                encoding: "jpeg".into(),
                calibration: None,
            },
        ],
    )
}

fn episode(n: usize, seed: u32, task: &str) -> Episode {
    let steps = (0..n)
        .map(|i| {
            let a = i as f32 * 0.01 + seed as f32;
            let (s, c) = (0.5 * a).sin_cos();
            Step {
                timestamp: i as f64 / 30.0,
                time_ns: 1_000_000_000 + i as i64 * 33_333_333,
                images: vec![
                    EncodedImage {
                        bytes: common::jpeg(seed + i as u32, 32, 24),
                        path: None,
                    },
                    EncodedImage {
                        bytes: common::jpeg(seed * 2 + i as u32, 16, 12),
                        path: Some(format!("wrist/{i}.jpg")),
                    },
                ],
                state: [a, -a, 0.3, 0.0, 0.0, s, c, (i % 2) as f32],
                action: [0.01, -0.01, 0.0, 0.0, 0.0, 0.005, (i % 2) as f32],
                joints: None,
            }
        })
        .collect();
    Episode {
        task: task.into(),
        group: "table".into(),
        success: seed.is_multiple_of(2),
        source: format!("rec_{seed}.mcap"),
        start_time_ns: 1_000_000_000,
        steps,
    }
}

fn write_dataset(dir: &Path, options: WriterOptions) -> Vec<Episode> {
    let episodes = vec![
        episode(5, 0, "poke the lion"),
        episode(17, 1, "put the tomato in the grey bowl"),
        episode(40, 2, "poke the lion"),
    ];
    let mut w = DatasetWriter::create(dir, meta(), options).unwrap();
    for e in &episodes {
        w.write_episode(e).unwrap();
    }
    let summary = w.finish().unwrap();
    assert_eq!(summary.episodes, 3);
    assert_eq!(summary.steps, 62);
    episodes
}

#[test]
fn round_trip_keeps_every_value() {
    let tmp = tempfile::tempdir().unwrap();
    // Small parts and row groups so that rolling and multi-group episodes are exercised.
    let episodes = write_dataset(
        tmp.path(),
        WriterOptions::new()
            .part_size_bytes(20_000)
            .rows_per_group(8),
    );
    let r = DatasetReader::open(tmp.path()).unwrap();
    assert_eq!(r.meta(), &meta());
    assert_eq!(r.tasks().len(), 2);
    assert_eq!(r.tasks()[0].task, "poke the lion");
    let parts: std::collections::HashSet<_> = r.episodes().iter().map(|e| &e.steps_file).collect();
    assert!(
        parts.len() >= 2,
        "expected the writer to roll parts: {parts:?}"
    );
    for (i, e) in episodes.iter().enumerate() {
        let rec = &r.episodes()[i];
        assert_eq!(rec.episode_index, i as i64);
        assert_eq!(rec.length, e.steps.len() as i64);
        assert_eq!(rec.success, e.success);
        assert_eq!(rec.source, e.source);
        assert_eq!(r.task(rec.task_index).unwrap().task, e.task);
        let steps = r.read_steps(i as i64, &StepProjection::all()).unwrap();
        assert_eq!(steps, e.steps, "episode {i}");
        let no_images = r
            .read_steps(i as i64, &StepProjection::without_images())
            .unwrap();
        assert!(
            no_images
                .iter()
                .all(|s| s.images.iter().all(|im| im.bytes.is_empty()))
        );
        assert_eq!(
            no_images[3.min(no_images.len() - 1)].state,
            e.steps[3.min(e.steps.len() - 1)].state
        );
        let third = r
            .read_steps(i as i64, &StepProjection::cameras(&["third_view"]))
            .unwrap();
        assert_eq!(third[0].images[0], e.steps[0].images[0]);
        assert!(third[0].images[1].bytes.is_empty());
    }
    // Global step index runs over the dataset.
    let b = r.read_batches(2, Some(&[format::INDEX])).unwrap();
    let idx: Vec<i64> = b
        .iter()
        .flat_map(|b| {
            b.column_by_name(format::INDEX)
                .unwrap()
                .as_any()
                .downcast_ref::<Int64Array>()
                .unwrap()
                .values()
                .to_vec()
        })
        .collect();
    assert_eq!(idx, (22..62).collect::<Vec<_>>());
    assert!(validate(tmp.path(), &ValidateOptions::new()).is_clean());
}

#[test]
fn same_episodes_same_bytes() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    write_dataset(a.path(), WriterOptions::new());
    write_dataset(b.path(), WriterOptions::new());
    for f in [
        "episodes.parquet",
        "tasks.parquet",
        "dataset.json",
        "steps/part-00000.parquet",
    ] {
        assert_eq!(
            std::fs::read(a.path().join(f)).unwrap(),
            std::fs::read(b.path().join(f)).unwrap(),
            "{f} differs"
        );
    }
}

#[test]
fn pyarrow_reads_every_file_with_the_documented_types() {
    let tmp = tempfile::tempdir().unwrap();
    write_dataset(tmp.path(), WriterOptions::new().part_size_bytes(20_000));
    let out = common::python(
        include_str!("py/pyarrow_documented_types.py"),
        &[tmp.path()],
    );
    assert!(out.contains("episodes.parquet 3"), "{out}");
    assert!(out.contains("tasks.parquet 2"), "{out}");
    for line in [
        "episode_index int64 False",
        "frame_index int64 False",
        "timestamp double False",
        "time_ns int64 False",
        "observation.images.third_view struct<bytes: binary, path: string> True",
        "observation.images.wrist struct<bytes: binary, path: string> True",
        "observation.state fixed_size_list<item: float not null>[8] False",
        "action fixed_size_list<item: float not null>[7] False",
        "task_index int64 False",
        "index int64 False",
        "success bool False",
        "source string False",
        "start_time_ns int64 False",
        "steps_file string False",
        "task string False",
        "group string False",
    ] {
        assert!(out.contains(line), "pyarrow does not show `{line}`:\n{out}");
    }
    let parts = out.lines().filter(|l| l.starts_with("steps/part-")).count();
    assert!(parts >= 2, "{out}");
}

/// Rewrites the part of episode 0 with `edit` applied to its batches.
fn rewrite_part(dir: &Path, edit: impl Fn(RecordBatch) -> RecordBatch) {
    let path = dir.join("steps/part-00000.parquet");
    let batches: Vec<RecordBatch> = read_parquet(&path).unwrap().into_iter().map(edit).collect();
    write_batches(&path, batches[0].schema(), &batches).unwrap();
}

fn replace_column(batch: RecordBatch, name: &str, column: Arc<dyn Array>) -> RecordBatch {
    let i = batch.schema().index_of(name).unwrap();
    let mut cols = batch.columns().to_vec();
    cols[i] = column;
    RecordBatch::try_new(batch.schema(), cols).unwrap()
}

fn problems(dir: &Path) -> Vec<String> {
    validate(dir, &ValidateOptions::new())
        .problems
        .iter()
        .map(|p| p.to_string())
        .collect()
}

#[test]
fn validate_finds_a_gap_in_frame_indices() {
    let tmp = tempfile::tempdir().unwrap();
    write_dataset(tmp.path(), WriterOptions::new());
    rewrite_part(tmp.path(), |b| {
        let frames = b
            .column_by_name(format::FRAME_INDEX)
            .unwrap()
            .as_any()
            .downcast_ref::<Int64Array>()
            .unwrap();
        let ep = b
            .column_by_name(format::EPISODE_INDEX)
            .unwrap()
            .as_any()
            .downcast_ref::<Int64Array>()
            .unwrap();
        // Episode 1 skips frame 3.
        let new: Int64Array = (0..b.num_rows())
            .map(|i| {
                if ep.value(i) == 1 && frames.value(i) >= 3 {
                    frames.value(i) + 1
                } else {
                    frames.value(i)
                }
            })
            .collect();
        replace_column(b, format::FRAME_INDEX, Arc::new(new))
    });
    let p = problems(tmp.path());
    assert!(
        p.iter()
            .any(|p| p.contains("episode 1 frame 4 column frame_index") && p.contains("gap")),
        "{p:#?}"
    );
}

#[test]
fn validate_finds_nan_and_non_unit_quaternions() {
    let tmp = tempfile::tempdir().unwrap();
    let mut eps = vec![
        episode(6, 0, "poke the lion"),
        episode(6, 1, "poke the lion"),
    ];
    eps[0].steps[2].state[1] = f32::NAN;
    eps[1].steps[4].state[3] = 0.5; // |q| = sqrt(1.25)
    let mut w = DatasetWriter::create(tmp.path(), meta(), WriterOptions::new()).unwrap();
    for e in &eps {
        w.write_episode(e).unwrap();
    }
    w.finish().unwrap();
    let p = problems(tmp.path());
    assert!(
        p.iter()
            .any(|p| p.contains("episode 0 frame 2 column observation.state: non-finite")),
        "{p:#?}"
    );
    assert!(
        p.iter().any(|p| p.contains(
            "episode 1 frame 4 column observation.state: orientation quaternion has norm"
        )),
        "{p:#?}"
    );
    assert_eq!(p.len(), 2, "{p:#?}");
}

#[test]
fn validate_finds_a_truncated_part() {
    let tmp = tempfile::tempdir().unwrap();
    write_dataset(tmp.path(), WriterOptions::new());
    let part = tmp.path().join("steps/part-00000.parquet");
    let bytes = std::fs::read(&part).unwrap();
    std::fs::write(&part, &bytes[..bytes.len() / 2]).unwrap();
    let p = problems(tmp.path());
    assert!(
        p.iter()
            .any(|p| p.contains("steps/part-00000.parquet: not a complete Parquet file")),
        "{p:#?}"
    );
    // The CLI says so too, with exit code 1.
    let out = common::run(&["validate", tmp.path().to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stdout).contains("truncated or corrupt"));
}

#[test]
fn validate_reports_a_clean_dataset_as_clean_from_the_cli() {
    let tmp = tempfile::tempdir().unwrap();
    write_dataset(tmp.path(), WriterOptions::new());
    let out = common::run(&["validate", "--json", tmp.path().to_str().unwrap()]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["episodes"], 3);
    assert_eq!(report["steps"], 62);
    assert_eq!(report["images_decoded"], 18);
    assert_eq!(report["problems"].as_array().unwrap().len(), 0);
}

#[test]
fn validate_finds_undecodable_images() {
    let tmp = tempfile::tempdir().unwrap();
    let mut e = episode(4, 0, "poke the lion");
    e.steps[3].images[0].bytes.truncate(10);
    let mut w = DatasetWriter::create(tmp.path(), meta(), WriterOptions::new()).unwrap();
    w.write_episode(&e).unwrap();
    w.finish().unwrap();
    let p = problems(tmp.path());
    assert!(
        p.iter().any(|p| p.contains(
            "episode 0 frame 3 column observation.images.third_view: image does not decode"
        )),
        "{p:#?}"
    );
}

fn info(e: &Episode) -> EpisodeInfo {
    EpisodeInfo {
        task: e.task.clone(),
        group: e.group.clone(),
        success: e.success,
        source: e.source.clone(),
        start_time_ns: e.start_time_ns,
    }
}

/// The two datasets' episodes, tasks and first step part are the same bytes.
fn assert_same_tables(a: &Path, b: &Path) {
    for name in [
        "episodes.parquet",
        "tasks.parquet",
        "steps/part-00000.parquet",
    ] {
        assert_eq!(
            std::fs::read(a.join(name)).unwrap(),
            std::fs::read(b.join(name)).unwrap(),
            "{name}"
        );
    }
}

#[test]
fn streamed_episodes_equal_whole_ones_and_aborts_leave_no_trace() {
    let whole = tempfile::tempdir().unwrap();
    let options = || WriterOptions::new().rows_per_group(8);
    let episodes = write_dataset(whole.path(), options());
    let streamed = tempfile::tempdir().unwrap();
    let mut w = DatasetWriter::create(streamed.path(), meta(), options()).unwrap();
    // An aborted episode before any row is written costs nothing, not even its task.
    w.begin_episode(EpisodeInfo {
        task: "a task nobody finished".into(),
        ..info(&episodes[0])
    })
    .unwrap();
    w.push_step(episodes[0].steps[0].clone()).unwrap();
    assert!(!w.abort_episode(), "nothing had reached the part");
    for e in &episodes {
        assert!(w.push_step(e.steps[0].clone()).is_err(), "no episode begun");
        w.begin_episode(info(e)).unwrap();
        assert!(w.begin_episode(info(e)).is_err(), "one episode at a time");
        for step in &e.steps {
            w.push_step(step.clone()).unwrap();
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
    // Same rows, same row groups (8 rows each), same bytes.
    assert_same_tables(whole.path(), streamed.path());

    // An episode that fails after some of its rows were written takes its part with it; the
    // dataset stays valid with the closed parts.
    let tmp = tempfile::tempdir().unwrap();
    let mut w = DatasetWriter::create(tmp.path(), meta(), options()).unwrap();
    w.write_episode(&episodes[0]).unwrap();
    w.begin_episode(info(&episodes[2])).unwrap();
    for step in &episodes[2].steps[..20] {
        w.push_step(step.clone()).unwrap();
    }
    assert!(w.abort_episode(), "16 rows had been written");
    w.write_episode(&episodes[1]).unwrap();
    w.finish().unwrap();
    let r = DatasetReader::open(tmp.path()).unwrap();
    let sources: Vec<_> = r.episodes().iter().map(|e| e.source.as_str()).collect();
    assert_eq!(sources, [episodes[1].source.as_str()]);
    let tasks: Vec<_> = r.tasks().iter().map(|t| t.task.as_str()).collect();
    assert_eq!(
        tasks,
        [episodes[1].task.as_str()],
        "the lost part's task is gone"
    );
    let b = r.read_batches(0, Some(&[format::INDEX])).unwrap();
    let first = b[0].column_by_name(format::INDEX).unwrap();
    let first = first.as_any().downcast_ref::<Int64Array>().unwrap();
    assert_eq!(
        first.value(0),
        0,
        "the global index starts again where the part began"
    );
    assert_eq!(
        r.read_steps(0, &StepProjection::all()).unwrap(),
        episodes[1].steps
    );
    assert!(validate(tmp.path(), &ValidateOptions::new()).is_clean());
}

#[test]
fn a_long_row_group_handed_over_in_slices_is_the_whole_row_group_and_aborts_for_free() {
    // 150 steps, one row group: the streamed episode reaches the encoder 64 rows at a time.
    let long = episode(150, 3, "stack the cups");
    let short = episode(9, 4, "poke the lion");
    let whole = tempfile::tempdir().unwrap();
    let mut w = DatasetWriter::create(whole.path(), meta(), WriterOptions::new()).unwrap();
    w.write_episode(&long).unwrap();
    w.write_episode(&short).unwrap();
    w.finish().unwrap();

    let streamed = tempfile::tempdir().unwrap();
    let mut w = DatasetWriter::create(streamed.path(), meta(), WriterOptions::new()).unwrap();
    // Two slices of a row group are encoded, a third buffered, and the episode is given up:
    // none of it reached the part, so the part and the next global index are untouched.
    w.begin_episode(EpisodeInfo {
        task: "a task nobody finished".into(),
        ..info(&long)
    })
    .unwrap();
    for step in &long.steps[..140] {
        w.push_step(step.clone()).unwrap();
    }
    assert!(!w.abort_episode(), "the row group was still in progress");
    for e in [&long, &short] {
        w.begin_episode(info(e)).unwrap();
        for step in &e.steps {
            w.push_step(step.clone()).unwrap();
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
    assert_same_tables(whole.path(), streamed.path());
    let r = DatasetReader::open(streamed.path()).unwrap();
    assert_eq!(r.read_steps(0, &StepProjection::all()).unwrap(), long.steps);
    assert_eq!(
        r.read_steps(1, &StepProjection::all()).unwrap(),
        short.steps
    );
    assert!(validate(streamed.path(), &ValidateOptions::new()).is_clean());
}

#[test]
fn a_dropped_writer_leaves_no_part_a_reader_accepts() {
    let tmp = tempfile::tempdir().unwrap();
    {
        let mut w = DatasetWriter::create(tmp.path(), meta(), WriterOptions::new()).unwrap();
        w.write_episode(&episode(9, 0, "poke the lion")).unwrap();
        w.write_episode(&episode(9, 1, "poke the lion")).unwrap();
        // dropped without finish()
    }
    let names: Vec<_> = std::fs::read_dir(tmp.path().join("steps"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(names.is_empty(), "{names:?}");
    let r = DatasetReader::open(tmp.path()).unwrap();
    assert!(r.episodes().is_empty());
    assert!(validate(tmp.path(), &ValidateOptions::new()).is_clean());
}

#[test]
fn a_crashed_writer_leaves_only_complete_parts_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let mut w = DatasetWriter::create(tmp.path(), meta(), WriterOptions::new()).unwrap();
    w.write_episode(&episode(5, 0, "poke the lion")).unwrap();
    w.finish().unwrap();
    // A crash: a resumed run is writing part 1 when the process dies (no Drop runs).
    let mut open =
        DatasetWriter::create(tmp.path(), meta(), WriterOptions::new().resume(true)).unwrap();
    open.write_episode(&episode(7, 1, "poke the lion")).unwrap();
    std::mem::forget(open);
    let r = DatasetReader::open(tmp.path()).unwrap();
    assert_eq!(r.episodes().len(), 1, "only the closed part counts");
    assert!(validate(tmp.path(), &ValidateOptions::new()).is_clean());
    // Resuming skips what is in and cleans up the unfinished part.
    let mut again =
        DatasetWriter::create(tmp.path(), meta(), WriterOptions::new().resume(true)).unwrap();
    assert!(again.has_source("rec_0.mcap"));
    assert!(!again.has_source("rec_1.mcap"));
    again
        .write_episode(&episode(7, 1, "poke the lion"))
        .unwrap();
    again.finish().unwrap();
    let r = DatasetReader::open(tmp.path()).unwrap();
    let sources: Vec<_> = r.episodes().iter().map(|e| e.source.as_str()).collect();
    assert_eq!(sources, ["rec_0.mcap", "rec_1.mcap"]);
    let names: Vec<_> = std::fs::read_dir(tmp.path().join("steps"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    assert!(validate(tmp.path(), &ValidateOptions::new()).is_clean());
}

#[test]
fn existing_dataset_is_not_overwritten_without_resume() {
    let tmp = tempfile::tempdir().unwrap();
    write_dataset(tmp.path(), WriterOptions::new());
    let err = DatasetWriter::create(tmp.path(), meta(), WriterOptions::new())
        .err()
        .unwrap();
    assert!(
        err.to_string().contains("a dataset already exists"),
        "{err}"
    );
}

/// Annotations for every episode of `write_dataset`'s dataset, the gripper moving along x;
/// `corrupt` may edit an episode's traces before they are written.
fn write_annotations(dir: &Path, corrupt: impl Fn(&mut EpisodeTraces)) {
    let r = DatasetReader::open(dir).unwrap();
    let k = 5;
    let meta = AnnotationMeta::new("projection", k, "third_view", 32, 24);
    let mut w = AnnotationsWriter::create(&dir.join("annotations"), meta).unwrap();
    for e in r.episodes() {
        let n = e.length as usize;
        let px: Vec<[f32; 2]> = (0..n).map(|i| [i as f32 * 0.5, 10.0]).collect();
        let points = EpisodePoints {
            episode_index: e.episode_index,
            point_px: px.iter().map(|p| Some(*p)).collect(),
            confidence: vec![1.0; n],
            filled: vec![false; n],
        };
        let mut traces = EpisodeTraces {
            episode_index: e.episode_index,
            k,
            ..Default::default()
        };
        for t in 0..n {
            for j in 0..k {
                let f = t + j * (n - 1 - t) / (k - 1);
                traces.frames.push(f as i32);
                traces.valid.push(true);
                traces.px.extend(px[f]);
                traces.norm.extend([px[f][0] / 32.0, px[f][1] / 24.0]);
            }
        }
        corrupt(&mut traces);
        let quality = EpisodeQuality {
            episode_index: e.episode_index,
            frames: n as i64,
            valid: n as i64,
            ..Default::default()
        };
        w.write_episode(&points, &traces, quality).unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn validate_checks_annotations_and_finds_a_trace_past_the_episode_end() {
    let tmp = tempfile::tempdir().unwrap();
    write_dataset(tmp.path(), WriterOptions::new());
    write_annotations(tmp.path(), |_| {});
    let p = problems(tmp.path());
    assert!(p.is_empty(), "consistent annotations are clean: {p:#?}");

    let tmp = tempfile::tempdir().unwrap();
    write_dataset(tmp.path(), WriterOptions::new());
    // Episode 1 (17 steps): step 10's last point refers to frame 17, past the end.
    write_annotations(tmp.path(), |t| {
        if t.episode_index == 1 {
            t.frames[10 * 5 + 4] = 17;
        }
    });
    let p = problems(tmp.path());
    assert!(
        p.iter().any(|p| p.contains("episode 1")
            && p.contains("frame 10")
            && p.contains("trace_frames")),
        "{p:#?}"
    );
}
