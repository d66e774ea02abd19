//! Tests: `tracekit split` (seen/unseen tasks, seeds, stratification, small tasks) and
//! `tracekit export` (shards, manifest row ranges, traces, stats against pyarrow, resize,
//! LeRobot v3.0 against a real sample, MolmoAct traces, atomic output).

// Test helpers outside #[test] functions unwrap too: a failure is a test failure.
#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow::array::{
    Array, AsArray, BinaryArray, FixedSizeListArray, Float32Array, Int32Array, RecordBatch,
    StructArray,
};
use arrow::datatypes::{Float32Type, Int64Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use tracekit_schema::annotations::{
    AnnotationMeta, Annotations, AnnotationsWriter, EpisodePoints, EpisodeQuality, EpisodeTraces,
};
use tracekit_schema::shards::{Manifest, SplitName, Splits, Stats};
use tracekit_schema::{
    CameraMeta, CameraRole, DatasetMeta, DatasetReader, DatasetWriter, EncodedImage, Episode, Step,
    WriterOptions,
};

use crate::common;

const W: u32 = 40;
const H: u32 = 30;
const K: usize = 5;

fn meta() -> DatasetMeta {
    let camera = |name: &str, role, w, h| CameraMeta {
        name: name.into(),
        role,
        width: w,
        height: h,
        encoding: "jpeg".into(),
        calibration: None,
    };
    DatasetMeta::new(
        30.0,
        vec![
            camera("third_view", CameraRole::ThirdView, W, H),
            camera("wrist", CameraRole::Wrist, 16, 12),
        ],
    )
}

/// Tasks: six with four episodes each (the first failed) in two groups, and one task with a
/// single episode.
fn tasks() -> Vec<(&'static str, &'static str, usize)> {
    vec![
        ("open the drawer", "kitchen", 4),
        ("poke the lion", "kitchen", 4),
        ("put the bowl on the plate", "kitchen", 4),
        ("turn on the stove", "kitchen", 4),
        ("pick up the book", "study", 4),
        ("close the laptop", "study", 4),
        ("water the plant", "study", 1),
    ]
}

fn episode(seed: u32, task: &str, group: &str, success: bool) -> Episode {
    let n = 6 + (seed % 7) as usize;
    let steps = (0..n)
        .map(|i| {
            let a = i as f32 * 0.01 + seed as f32 * 0.1;
            Step {
                timestamp: i as f64 / 30.0,
                time_ns: 1_000_000_000 + i as i64 * 33_333_333,
                images: vec![
                    EncodedImage {
                        bytes: common::jpeg(seed * 3 + i as u32, W, H),
                        path: None,
                    },
                    EncodedImage {
                        bytes: common::jpeg(seed + i as u32, 16, 12),
                        path: None,
                    },
                ],
                state: [
                    a,
                    -a,
                    0.3 + a * a,
                    0.0,
                    0.0,
                    (0.5 * a).sin(),
                    (0.5 * a).cos(),
                    (i % 2) as f32,
                ],
                action: [
                    0.01 * seed as f32,
                    -0.01,
                    a,
                    0.0,
                    0.0,
                    0.005,
                    (i % 2) as f32,
                ],
                joints: None,
            }
        })
        .collect();
    Episode {
        task: task.into(),
        group: group.into(),
        success,
        source: format!("rec_{seed}.mcap"),
        start_time_ns: 1_000_000_000,
        steps,
    }
}

/// The gripper pixel of a frame: none every fifth frame, and near the left edge in frame 1
/// (so a centre crop cuts it off).
fn point(episode: i64, frame: usize) -> Option<[f32; 2]> {
    if frame % 5 == 4 {
        return None;
    }
    if frame == 1 {
        return Some([1.0, 10.0]);
    }
    Some([
        8.0 + frame as f32 * 1.5 + (episode % 3) as f32,
        4.0 + frame as f32 * 1.25,
    ])
}

fn write_annotations(dir: &Path) {
    let reader = DatasetReader::open(dir).unwrap();
    let mut w = AnnotationsWriter::create(
        &dir.join("annotations"),
        AnnotationMeta::new("projection", K, "third_view", W, H),
    )
    .unwrap();
    for e in reader.episodes() {
        let n = e.length as usize;
        let points = EpisodePoints {
            episode_index: e.episode_index,
            point_px: (0..n).map(|f| point(e.episode_index, f)).collect(),
            confidence: vec![1.0; n],
            filled: vec![false; n],
        };
        let mut t = EpisodeTraces {
            episode_index: e.episode_index,
            k: K,
            ..Default::default()
        };
        for s in 0..n {
            for i in 0..K {
                let f = s + i * (n - 1 - s) / (K - 1);
                t.frames.push(f as i32);
                match points.point_px[f] {
                    Some([x, y]) => {
                        t.px.extend([x, y]);
                        t.norm.extend([x / W as f32, y / H as f32]);
                        t.valid.push(true);
                    }
                    None => {
                        t.px.extend([f32::NAN; 2]);
                        t.norm.extend([f32::NAN; 2]);
                        t.valid.push(false);
                    }
                }
            }
        }
        let quality = EpisodeQuality {
            episode_index: e.episode_index,
            frames: n as i64,
            ..Default::default()
        };
        w.write_episode(&points, &t, quality).unwrap();
    }
    w.finish().unwrap();
}

/// A dataset of 25 episodes (6 failed) in 7 tasks; annotated unless `annotate` is false.
fn dataset(root: &Path, annotate: bool) -> PathBuf {
    dataset_with(root, annotate, |_, _| {})
}

/// [`dataset`] with `tweak(seed, episode)` applied to each episode before it is written.
fn dataset_with(root: &Path, annotate: bool, tweak: impl Fn(u32, &mut Episode)) -> PathBuf {
    let dir = root.join("dataset");
    let mut w =
        DatasetWriter::create(&dir, meta(), WriterOptions::new().part_size_bytes(40_000)).unwrap();
    let mut seed = 0;
    for (task, group, n) in tasks() {
        for j in 0..n {
            let mut e = episode(seed, task, group, n == 1 || j != 0);
            tweak(seed, &mut e);
            w.write_episode(&e).unwrap();
            seed += 1;
        }
    }
    w.finish().unwrap();
    if annotate {
        write_annotations(&dir);
    }
    dir
}

fn ok(args: &[&str]) -> String {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let out = common::run(args);
    assert!(!out.status.success(), "tracekit {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn read(path: &Path) -> Vec<RecordBatch> {
    ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap())
        .unwrap()
        .build()
        .unwrap()
        .map(|b| b.unwrap())
        .collect()
}

fn concat(path: &Path) -> RecordBatch {
    let batches = read(path);
    arrow::compute::concat_batches(&batches[0].schema(), &batches).unwrap()
}

fn i64s(b: &RecordBatch, name: &str) -> Vec<i64> {
    b.column_by_name(name)
        .unwrap()
        .as_primitive::<Int64Type>()
        .values()
        .to_vec()
}

fn f32_rows(b: &RecordBatch, name: &str) -> (Vec<f32>, usize) {
    let l = b
        .column_by_name(name)
        .unwrap()
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    let w = l.value_length() as usize;
    let v = l.values().as_primitive::<Float32Type>();
    (
        v.values()[l.offset() * w..(l.offset() + l.len()) * w].to_vec(),
        w,
    )
}

fn bool_rows(b: &RecordBatch, name: &str) -> Vec<bool> {
    let l = b
        .column_by_name(name)
        .unwrap()
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    let v = l.values().as_boolean();
    (0..l.len() * l.value_length() as usize)
        .map(|i| v.value(i))
        .collect()
}

fn same_f32(a: f32, b: f32) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

#[test]
fn split_keeps_tasks_apart_is_seeded_and_reports_small_tasks() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), false);
    let d = s(&dir);
    ok(&[
        "split",
        d,
        "--unseen",
        "2",
        "--seed",
        "3",
        "--val-episodes",
        "1",
    ]);
    let first = std::fs::read(dir.join("splits.json")).unwrap();
    let splits = Splits::load(&dir).unwrap();
    let seen: BTreeSet<i64> = splits.seen_tasks.iter().map(|t| t.task_index).collect();
    let unseen: BTreeSet<i64> = splits.unseen_tasks.iter().map(|t| t.task_index).collect();
    assert_eq!((seen.len(), unseen.len()), (4, 2));
    assert!(seen.is_disjoint(&unseen));
    // Only successful episodes, one validation episode per seen task (3 successful each).
    for t in &splits.seen_tasks {
        assert_eq!((t.episodes.len(), t.val_episodes.len()), (2, 1), "{t:?}");
    }
    let reader = DatasetReader::open(&dir).unwrap();
    for e in splits
        .train_episodes
        .iter()
        .chain(&splits.val_episodes)
        .chain(&splits.unseen_episodes)
    {
        assert!(reader.episode(*e).unwrap().success);
    }
    assert_eq!(splits.failed_episodes.len(), 6);
    // The single-demo task is reported and in no split.
    assert_eq!(splits.too_few_demos.len(), 1);
    assert_eq!(splits.too_few_demos[0].task, "water the plant");
    assert_eq!(splits.split_of(splits.too_few_demos[0].episodes[0]), None);
    // Same seed, same bytes; the table names every task and its split.
    ok(&[
        "split",
        d,
        "--unseen",
        "2",
        "--seed",
        "3",
        "--val-episodes",
        "1",
    ]);
    assert_eq!(std::fs::read(dir.join("splits.json")).unwrap(), first);
    let table = ok(&["split", d, "--show"]);
    for (task, _, _) in tasks() {
        assert!(table.contains(task), "{table}");
    }
    assert!(
        table.contains("too-few") && table.contains("unseen"),
        "{table}"
    );
    // Another seed changes which tasks are unseen for at least one of a few seeds.
    let mut differs = false;
    for seed in ["4", "5", "6", "7"] {
        ok(&["split", d, "--unseen", "2", "--seed", seed]);
        let other: BTreeSet<i64> = Splits::load(&dir)
            .unwrap()
            .unseen_tasks
            .iter()
            .map(|t| t.task_index)
            .collect();
        differs |= other != unseen;
    }
    assert!(differs);
    // Stratified: 2 of the 6 eligible tasks, apportioned 1 kitchen (of 4) and 1 study (of 2).
    for seed in 0..6 {
        ok(&[
            "split",
            d,
            "--unseen-fraction",
            "0.34",
            "--by-group",
            "--seed",
            &seed.to_string(),
        ]);
        let sp = Splits::load(&dir).unwrap();
        let count = |g: &str| sp.unseen_tasks.iter().filter(|t| t.group == g).count();
        assert_eq!((count("kitchen"), count("study")), (1, 1), "seed {seed}");
    }
    // Named tasks; unknown names and too-small tasks are refused.
    ok(&[
        "split",
        d,
        "--unseen-tasks",
        "poke the lion, close the laptop",
    ]);
    let sp = Splits::load(&dir).unwrap();
    let names: BTreeSet<&str> = sp.unseen_tasks.iter().map(|t| t.task.as_str()).collect();
    assert_eq!(names, BTreeSet::from(["poke the lion", "close the laptop"]));
    assert!(fails(&["split", d, "--unseen-tasks", "fly to the moon"]).contains("fly to the moon"));
    let err = fails(&["split", d, "--unseen-tasks", "water the plant"]);
    assert!(
        err.contains("fewer than the minimum of") && err.contains("--min-demos is"),
        "{err}"
    );
    assert!(fails(&["split", d, "--unseen", "6"]).contains("at least one must stay seen"));
}

/// Rows of every shard of the manifest, with their shard record.
fn shard_rows(
    out: &Path,
    manifest: &Manifest,
) -> Vec<(tracekit_schema::shards::ShardRecord, RecordBatch)> {
    manifest
        .shards
        .iter()
        .map(|sh| (sh.clone(), concat(&out.join(&sh.file))))
        .collect()
}

#[test]
fn export_writes_whole_episodes_with_their_traces_and_training_stats() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), true);
    let d = s(&dir);
    ok(&[
        "split",
        d,
        "--unseen",
        "2",
        "--seed",
        "1",
        "--val-episodes",
        "1",
    ]);
    let out = tmp.path().join("shards");
    ok(&["export", d, "--out", s(&out), "--shard-size", "60KB"]);
    let splits = Splits::load(&dir).unwrap();
    let manifest = Manifest::load(&out).unwrap();
    assert_eq!(manifest.k, K);
    assert_eq!(manifest.cameras[0].width, W);
    assert!(
        manifest.shards_of(SplitName::Train).count() > 1,
        "the size bound rolls shards"
    );
    let reader = DatasetReader::open(&dir).unwrap();
    let ann = Annotations::open(&dir).unwrap();
    let mut placed: BTreeMap<i64, usize> = BTreeMap::new();
    for (shard, batch) in shard_rows(&out, &manifest) {
        assert_eq!(batch.num_rows() as u64, shard.rows);
        assert!(
            out.join(&shard.file)
                .starts_with(out.join(shard.split.as_str()))
        );
        let ep = i64s(&batch, "episode_index");
        let frame = i64s(&batch, "frame_index");
        let task = i64s(&batch, "task_index");
        let (px, w) = f32_rows(&batch, "trace_px");
        let (norm, _) = f32_rows(&batch, "trace_norm");
        let valid = bool_rows(&batch, "trace_valid");
        assert_eq!(w, 2 * K);
        for e in &shard.episodes {
            *placed.entry(e.episode_index).or_default() += 1;
            assert_eq!(splits.split_of(e.episode_index), Some(shard.split));
            let record = reader.episode(e.episode_index).unwrap();
            assert_eq!(e.row_count as i64, record.length, "whole episodes");
            let truth = ann.traces(e.episode_index).unwrap();
            for r in 0..e.row_count as usize {
                let row = e.row_start as usize + r;
                assert_eq!(
                    (ep[row], frame[row], task[row]),
                    (e.episode_index, r as i64, record.task_index)
                );
                let expect = truth.step_px(r);
                for c in 0..2 * K {
                    assert!(
                        same_f32(px[row * 2 * K + c], expect[c]),
                        "episode {} step {r}",
                        e.episode_index
                    );
                    assert!(same_f32(norm[row * 2 * K + c], truth.step_norm(r)[c]));
                }
                assert_eq!(&valid[row * K..(row + 1) * K], truth.step_valid(r));
            }
            // The steps' state comes along unchanged.
            let steps = reader
                .read_steps(
                    e.episode_index,
                    &tracekit_schema::StepProjection::without_images(),
                )
                .unwrap();
            let (state, _) = f32_rows(&batch, "observation.state");
            assert_eq!(
                &state[e.row_start as usize * 8..(e.row_start + e.row_count) as usize * 8],
                steps
                    .iter()
                    .flat_map(|s| s.state)
                    .collect::<Vec<_>>()
                    .as_slice()
            );
        }
    }
    // Every exported episode exactly once; train = the split's train episodes; no unseen
    // task in a training shard.
    let expected: BTreeSet<i64> = SplitName::ALL
        .iter()
        .flat_map(|s| splits.episodes(*s).to_vec())
        .collect();
    assert_eq!(placed.keys().copied().collect::<BTreeSet<_>>(), expected);
    assert!(placed.values().all(|n| *n == 1));
    let train: BTreeSet<i64> = manifest
        .shards_of(SplitName::Train)
        .flat_map(|s| s.episodes.iter().map(|e| e.episode_index))
        .collect();
    assert_eq!(train, splits.train_episodes.iter().copied().collect());
    for sh in manifest
        .shards_of(SplitName::Train)
        .chain(manifest.shards_of(SplitName::Val))
    {
        assert!(sh.episodes.iter().all(|e| !splits.is_unseen(e.task_index)));
    }
    for t in manifest.tasks_in(SplitName::Unseen) {
        assert!(t.unseen && splits.is_unseen(t.task_index));
        assert!(
            manifest
                .episodes_of_task(t.task_index, SplitName::Train)
                .is_empty()
        );
    }

    // stats.json equals numpy over the training shards (valid trace points only).
    let stats = Stats::load(&out).unwrap();
    let files: Vec<PathBuf> = manifest
        .shards_of(SplitName::Train)
        .map(|s| out.join(&s.file))
        .collect();
    let args: Vec<&Path> = files.iter().map(|p| p.as_path()).collect();
    let py = common::python(include_str!("py/read_shards_with_pyarrow.py"), &args);
    let numpy: BTreeMap<String, Vec<Vec<f64>>> = serde_json::from_str(py.trim()).unwrap();
    assert_eq!(stats.features.len(), 4);
    for (name, cols) in &numpy {
        let f = stats.get(name).unwrap();
        assert_eq!(f.len(), cols.len(), "{name}");
        for (c, v) in cols.iter().enumerate() {
            let ours = [
                f.count[c] as f64,
                f.mean[c],
                f.std[c],
                f.min[c],
                f.max[c],
                f.q01[c],
                f.q99[c],
            ];
            for (a, b) in ours.iter().zip(v) {
                assert!(
                    (a - b).abs() <= 1e-6 * b.abs().max(1.0),
                    "{name}[{c}]: {ours:?} vs {v:?}"
                );
            }
        }
    }
    let total_train: u64 = manifest.rows(SplitName::Train);
    assert_eq!(
        stats.get("observation.state").unwrap().count[0],
        total_train
    );

    // An existing output is kept unless --overwrite.
    assert!(fails(&["export", d, "--out", s(&out)]).contains("already exists"));
    ok(&[
        "export",
        d,
        "--out",
        s(&out),
        "--overwrite",
        "--splits",
        "train",
    ]);
    assert_eq!(
        Manifest::load(&out)
            .unwrap()
            .shards_of(SplitName::Unseen)
            .count(),
        0
    );
}

#[test]
fn export_without_annotations_fails_cleanly_unless_no_traces() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), false);
    let d = s(&dir);
    let out = tmp.path().join("shards");
    assert!(fails(&["export", d, "--out", s(&out)]).contains("tracekit split"));
    ok(&["split", d, "--unseen", "1"]);
    let err = fails(&["export", d, "--out", s(&out)]);
    assert!(
        err.contains("no annotations") && err.contains("--no-traces"),
        "{err}"
    );
    // Nothing left behind: no output, no hidden staging folder.
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, vec![std::ffi::OsString::from("dataset")]);
    ok(&["export", d, "--out", s(&out), "--no-traces"]);
    let manifest = Manifest::load(&out).unwrap();
    assert_eq!(manifest.k, 0);
    let batch = concat(&out.join(&manifest.shards[0].file));
    assert!(batch.column_by_name("trace_px").is_none());
    assert!(Stats::load(&out).unwrap().get("trace_px").is_none());
    // A corrupt step part: a clear error naming the file, no output.
    let out2 = tmp.path().join("shards2");
    let part = dir.join("steps/part-00000.parquet");
    let bytes = std::fs::read(&part).unwrap();
    std::fs::write(&part, &bytes[..bytes.len() / 2]).unwrap();
    let err = fails(&["export", d, "--out", s(&out2), "--no-traces"]);
    assert!(err.contains("part-00000.parquet"), "{err}");
    assert!(!out2.exists());
    assert!(
        !std::fs::read_dir(tmp.path()).unwrap().any(|e| e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .ends_with(".tmp"))
    );
}

fn image_of(batch: &RecordBatch, column: &str, row: usize) -> image::DynamicImage {
    let st = batch
        .column_by_name(column)
        .unwrap()
        .as_any()
        .downcast_ref::<StructArray>()
        .unwrap();
    let bytes = st
        .column_by_name("bytes")
        .unwrap()
        .as_any()
        .downcast_ref::<BinaryArray>()
        .unwrap();
    image::load_from_memory(bytes.value(row)).unwrap()
}

#[test]
fn resize_crops_images_once_and_moves_the_traces_with_them() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), true);
    let d = s(&dir);
    ok(&["split", d, "--unseen", "1"]);
    let out = tmp.path().join("shards");
    ok(&["export", d, "--out", s(&out), "--resize", "24"]);
    let manifest = Manifest::load(&out).unwrap();
    let cam = manifest.trace_camera().unwrap();
    // 40x30 -> centre square 30x30 at x0 = 5 -> 24x24.
    assert_eq!(
        (cam.width, cam.height, cam.crop),
        (24, 24, Some([5, 0, 30, 30]))
    );
    assert_eq!((cam.source_width, cam.source_height), (W, H));
    let ann = Annotations::open(&dir).unwrap();
    let (shard, batch) = shard_rows(&out, &manifest).remove(0);
    let img = image_of(&batch, "observation.images.third_view", 0);
    assert_eq!((img.width(), img.height()), (24, 24));
    assert_eq!(image_of(&batch, "observation.images.wrist", 0).width(), 24);
    let (px, _) = f32_rows(&batch, "trace_px");
    let (norm, _) = f32_rows(&batch, "trace_norm");
    let valid = bool_rows(&batch, "trace_valid");
    let e = shard.episodes[0];
    let truth = ann.traces(e.episode_index).unwrap();
    let scale = 24.0 / 30.0;
    let mut cut = 0;
    for r in 0..e.row_count as usize {
        for i in 0..K {
            let (x, y) = (truth.step_px(r)[2 * i], truth.step_px(r)[2 * i + 1]);
            let at = r * K + i;
            if !truth.step_valid(r)[i] {
                assert!(!valid[at]);
                continue;
            }
            let (ex, ey) = ((x + 0.5 - 5.0) * scale - 0.5, (y + 0.5) * scale - 0.5);
            if ex < -0.5 {
                // Frame 1's point (x = 1) lies left of the crop.
                assert!(!valid[at] && px[2 * at].is_nan());
                cut += 1;
                continue;
            }
            assert!(valid[at]);
            assert!((px[2 * at] - ex).abs() < 1e-4 && (px[2 * at + 1] - ey).abs() < 1e-4);
            assert!((norm[2 * at] - ex / 24.0).abs() < 1e-5);
        }
    }
    assert!(cut > 0);
}

#[test]
fn molmoact_traces_are_integers_on_the_resized_image() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), true);
    let d = s(&dir);
    ok(&["split", d]);
    let out = tmp.path().join("molmo");
    ok(&["export", d, "--out", s(&out), "--format", "molmoact"]);
    let manifest = Manifest::load(&out).unwrap();
    assert_eq!(manifest.cameras[0].width, 256);
    let (_, batch) = shard_rows(&out, &manifest).remove(0);
    let (norm, _) = f32_rows(&batch, "trace_norm");
    let valid = bool_rows(&batch, "trace_valid");
    let l = batch
        .column_by_name("trace_molmoact")
        .unwrap()
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    let ints = l.values().as_any().downcast_ref::<Int32Array>().unwrap();
    let mut checked = 0;
    for (i, v) in ints.values().iter().enumerate() {
        if valid[i / 2] {
            assert!((0..256).contains(v));
            assert_eq!(*v, (norm[i] * 256.0).floor() as i32);
            checked += 1;
        } else {
            assert_eq!(*v, -1);
        }
    }
    assert!(checked > 0);
}

#[test]
fn lerobot_export_matches_the_real_v30_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), true);
    let d = s(&dir);
    ok(&["split", d, "--unseen", "1", "--val-episodes", "1"]);
    let out = tmp.path().join("lerobot");
    ok(&[
        "export",
        d,
        "--out",
        s(&out),
        "--format",
        "lerobot",
        "--robot-type",
        "synthetic_arm",
    ]);
    let sample = common::shared_data().join("lerobot/so101_v30_example");
    let report = common::python(
        include_str!("py/lerobot_layout_against_reference.py"),
        &[&out, &sample, &dir],
    );
    let v: serde_json::Value = serde_json::from_str(report.trim()).unwrap();
    assert_eq!(v["problems"], serde_json::json!([]), "{report}");
    let splits = Splits::load(&dir).unwrap();
    let n_train = splits.train_episodes.len();
    assert_eq!(v["splits"]["train"], format!("0:{n_train}"));
    assert_eq!(
        v["episodes"].as_u64().unwrap() as usize,
        n_train + splits.val_episodes.len() + splits.unseen_episodes.len()
    );
    // The trace in the LeRobot rows equals the annotation of the mapped episode.
    let mapping: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/tracekit.json")).unwrap())
            .unwrap();
    let first = mapping["episodes"][0]["dataset_episode_index"]
        .as_i64()
        .unwrap();
    let truth = Annotations::open(&dir).unwrap().traces(first).unwrap();
    let batch = concat(&out.join("data/chunk-000/file-000.parquet"));
    let outer = batch
        .column_by_name("observation.visual_trace")
        .unwrap()
        .as_list::<i32>();
    let inner = outer.values().as_list::<i32>();
    let values = inner
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap();
    for c in 0..2 * K {
        assert!(same_f32(values.value(c), truth.step_px(0)[c]));
    }
}

/// No file of the export, nor its staging folder, is left in `root`.
fn nothing_written(root: &Path, out: &Path) {
    assert!(!out.exists(), "{} was written", out.display());
    let leftovers: Vec<_> = std::fs::read_dir(root)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".export-"))
        .collect();
    assert!(leftovers.is_empty(), "staging left behind: {leftovers:?}");
}

#[test]
fn lerobot_export_refuses_a_camera_that_changes_size_within_an_episode() {
    let tmp = tempfile::tempdir().unwrap();
    // Seed 1 is the second episode of the first task: frame 3 of its third view is wider.
    let dir = dataset_with(tmp.path(), true, |seed, e| {
        if seed == 1 {
            e.steps[3].images[0].bytes = common::jpeg(7, W + 8, H);
        }
    });
    let d = s(&dir);
    ok(&["split", d]);
    let source = DatasetReader::open(&dir)
        .unwrap()
        .episodes()
        .iter()
        .find(|e| e.source == "rec_1.mcap")
        .map(|e| e.episode_index)
        .unwrap();
    for video in [false, true] {
        let out = tmp.path().join("lerobot");
        let mut args = vec!["export", d, "--out", s(&out), "--format", "lerobot"];
        if video {
            args.extend(["--video", "--video-codec", "h264"]);
        }
        let res = common::run(&args);
        let err = String::from_utf8_lossy(&res.stderr).into_owned();
        assert!(!res.status.success(), "{err}");
        assert!(
            err.contains(&format!("episode {source} frame 3: camera third_view"))
                && err.contains(&format!("{}x{H}", W + 8))
                && err.contains("changed within the episode"),
            "{:?}: {err}",
            res.status
        );
        nothing_written(tmp.path(), &out);
    }
}

#[test]
fn lerobot_video_without_pyav_names_what_to_install_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), true);
    let d = s(&dir);
    ok(&["split", d]);
    // A venv without PyAV.
    let venv = tmp.path().join("venv");
    std::fs::create_dir_all(venv.join("lib/python3.11/site-packages")).unwrap();
    let out = tmp.path().join("lerobot");
    let res = common::tracekit()
        .args([
            "export",
            d,
            "--out",
            s(&out),
            "--format",
            "lerobot",
            "--video",
        ])
        .env("TRACEKIT_VENV", &venv)
        .output()
        .unwrap();
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(
        err.contains("PyAV") && err.contains("scripts/requirements.txt"),
        "{err}"
    );
    nothing_written(tmp.path(), &out);
    // SVT-AV1 (yuv420p) cannot encode the 16-pixel-wide wrist camera: refused before anything
    // is written.
    let err = fails(&[
        "export",
        d,
        "--out",
        s(&out),
        "--format",
        "lerobot",
        "--video",
        "--pix-fmt",
        "yuv420p",
    ]);
    assert!(
        err.contains("camera wrist") && err.contains("too narrow"),
        "{err}"
    );
    nothing_written(tmp.path(), &out);
    // --video belongs to --format lerobot.
    let err = fails(&["export", d, "--out", s(&out), "--video"]);
    assert!(err.contains("--format lerobot"), "{err}");
}

#[test]
fn lerobot_video_export_writes_the_v30_video_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), true);
    let d = s(&dir);
    ok(&["split", d, "--unseen", "1", "--val-episodes", "1"]);
    let images = tmp.path().join("images");
    let out = tmp.path().join("video");
    ok(&["export", d, "--out", s(&images), "--format", "lerobot"]);
    ok(&[
        "export",
        d,
        "--out",
        s(&out),
        "--format",
        "lerobot",
        "--video",
        "--video-codec",
        "h264",
        "--crf",
        "20",
    ]);
    let report = common::python(include_str!("py/lerobot_video_layout.py"), &[&out, &images]);
    let v: serde_json::Value = serde_json::from_str(report.trim()).unwrap();
    assert_eq!(v["problems"], serde_json::json!([]), "{report}");
}

/// A stale dataset: the library says what is wrong, `validate` and `split` add what to run;
/// an operating-system error is printed once.
#[test]
fn stale_annotations_and_splits_get_the_commands_advice() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = dataset(tmp.path(), true);
    let d = s(&dir);
    // An interrupted annotate: points.parquet is no longer the size annotation.json records.
    let points = dir.join("annotations").join("points.parquet");
    let mut bytes = std::fs::read(&points).unwrap();
    bytes.truncate(bytes.len() - 10);
    std::fs::write(&points, bytes).unwrap();
    for args in [vec!["validate", d], vec!["validate", d, "--json"]] {
        let out = common::run(&args);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            stdout.contains("(an interrupted run?); re-run `tracekit annotate`"),
            "{args:?}: {stdout}"
        );
    }

    // A hand-edited splits.json.
    ok(&["split", d, "--unseen", "2"]);
    let path = dir.join("splits.json");
    let mut splits: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    splits["train_episodes"].as_array_mut().unwrap().reverse();
    std::fs::write(&path, serde_json::to_vec(&splits).unwrap()).unwrap();
    let err = fails(&["split", d, "--show"]);
    assert!(
        err.contains("train_episodes is not sorted and unique; re-run `tracekit split`"),
        "{err}"
    );

    std::fs::remove_file(&path).unwrap();
    let err = fails(&["split", d, "--show"]);
    assert!(err.contains("splits.json: reading: "), "{err}");
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}
