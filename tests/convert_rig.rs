//! Recordings of a rig tracekit has never seen, written by the plain Python libraries
//! (`scripts/write_rig_recording.py`: `rosbags` for bag folders and ROS 1 bags, `mcap` for bare
//! files), converted with no profile and no flags: cameras at different rates, streams that
//! start late or stop, ROS 2 bag folders with MCAP storage read natively.

use std::path::{Path, PathBuf};

use crate::common;

const T0: i64 = 1_712_000_000_000_000_000;

/// The EE position of the script's `pose_at`.
fn position_at(t_s: f64) -> [f64; 3] {
    [
        0.4 + 0.1 * (0.5 * t_s).sin(),
        0.05 * t_s,
        0.3 + 0.02 * t_s.cos(),
    ]
}

/// Write a rig recording with `scripts/write_rig_recording.py` into `dir/name`.
fn rig(dir: &Path, name: &str, format: &str, extra: &[&str]) -> PathBuf {
    let third = dir.join("third.jpg");
    let wrist = dir.join("wrist.jpg");
    if !third.exists() {
        std::fs::write(&third, common::jpeg(1, 64, 48)).unwrap();
        std::fs::write(&wrist, common::jpeg(2, 64, 48)).unwrap();
    }
    let out = dir.join(name);
    let status = std::process::Command::new(common::venv_python())
        .arg(common::repo().join("scripts/write_rig_recording.py"))
        .args(["--format", format, "--out"])
        .arg(&out)
        .arg("--jpeg")
        .arg(&third)
        .arg("--wrist-jpeg")
        .arg(&wrist)
        .args(["--width", "64", "--height", "48"])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    out
}

/// `tracekit convert INPUT --out OUT --json EXTRA...`: exit status, the JSON summary, stderr.
fn convert(input: &Path, out: &Path, extra: &[&str]) -> (bool, serde_json::Value, String) {
    let o = common::tracekit()
        .arg("convert")
        .arg(input)
        .arg("--out")
        .arg(out)
        .arg("--json")
        .args(extra)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let summary = serde_json::from_slice(&o.stdout).unwrap_or(serde_json::Value::Null);
    (o.status.success(), summary, stderr)
}

const PY_STEPS: &str = include_str!("py/read_rig_steps.py");

fn read_dataset(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&common::python(PY_STEPS, &[dir])).unwrap()
}

/// The camera entry `name` of a summary's or dataset.json's camera timing list.
fn timing<'a>(list: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    list.as_array()
        .unwrap()
        .iter()
        .find(|c| c["camera"] == name)
        .unwrap_or_else(|| panic!("no camera {name} in {list}"))
}

#[test]
fn cameras_at_other_rates_convert_by_default_and_every_step_is_right() {
    let tmp = tempfile::tempdir().unwrap();
    for (third_hz, wrist_hz) in [(30, 15), (30, 10), (60, 30)] {
        let name = format!("rig_{third_hz}_{wrist_hz}.mcap");
        let rec = rig(
            tmp.path(),
            &name,
            "mcap",
            &[
                "--seconds",
                "4",
                "--third-hz",
                &third_hz.to_string(),
                "--wrist-hz",
                &wrist_hz.to_string(),
            ],
        );
        let out = tmp.path().join(format!("ds_{third_hz}_{wrist_hz}"));
        let (ok, summary, stderr) = convert(&rec, &out, &[]);
        assert!(ok, "{third_hz}/{wrist_hz} Hz: {stderr}");
        let s = &summary["summary"];
        let frames = 4 * third_hz + 1;
        assert_eq!(s["frames_read"], frames, "{s}");
        assert_eq!(s["frames_dropped"], 0, "{s}");
        assert_eq!(s["noops_removed"], 0, "{s}");
        assert_eq!(s["steps_written"], frames, "{s}");
        let wrist = timing(&s["cameras"], "wrist");
        let rate = wrist["rate_hz_min"].as_f64().unwrap();
        assert!((rate / wrist_hz as f64 - 1.0).abs() < 0.02, "{wrist}");
        // the nearest wrist frame, as the nominal clocks put it, give or take the 2 ms jitter
        // of both (half a wrist period for 30/15 and 60/30, a third view period for 30/10)
        let nominal = (0..frames)
            .map(|i| {
                let t = i as f64 / third_hz as f64;
                (t - (t * wrist_hz as f64).round() / wrist_hz as f64).abs() * 1e3
            })
            .fold(0.0, f64::max);
        let offset = wrist["max_offset_ms"].as_f64().unwrap();
        assert!(
            (offset - nominal).abs() < 4.5,
            "{wrist}: nominal {nominal} ms"
        );
        let third = timing(&s["cameras"], "third_view");
        let rate = third["rate_hz_max"].as_f64().unwrap();
        // the mean interval (without gaps) of stamps jittered by 2 ms
        assert!((rate / third_hz as f64 - 1.0).abs() < 0.02, "{third}");
        assert_eq!(third["max_offset_ms"], 0.0);

        let ds = read_dataset(&out);
        assert_eq!(timing(&ds["meta"]["camera_timing"], "wrist"), wrist);
        let steps = ds["steps"].as_array().unwrap();
        assert_eq!(steps.len() as i64, frames);
        for st in steps {
            let t = (st["t"].as_i64().unwrap() - T0) as f64 * 1e-9;
            let state: Vec<f64> = serde_json::from_value(st["s"].clone()).unwrap();
            let p = position_at(t);
            for i in 0..3 {
                assert!((state[i] - p[i]).abs() < 1e-4, "t {t}: {state:?} vs {p:?}");
            }
            let finger = 0.04 * (1.0 - ((t - 2.0) / 0.5).clamp(0.0, 1.0));
            assert!(
                (state[7] - (1.0 - finger / 0.04)).abs() < 0.05,
                "t {t}: {state:?}"
            );
        }
    }
}

#[test]
fn a_wrist_that_starts_late_or_stops_drops_those_steps_and_says_so() {
    let tmp = tempfile::tempdir().unwrap();
    // 0.5 s late: the first ~14 of 181 steps have no wrist frame within one wrist period
    let late = rig(tmp.path(), "late.mcap", "mcap", &["--wrist-start", "0.5"]);
    let (ok, summary, stderr) = convert(&late, &tmp.path().join("late"), &[]);
    assert!(ok, "{stderr}");
    let s = &summary["summary"];
    let dropped = s["frames_dropped"].as_u64().unwrap();
    assert!((13..=15).contains(&dropped), "{s}");
    assert_eq!(s["steps_written"].as_u64().unwrap(), 181 - dropped);
    let ds = read_dataset(&tmp.path().join("late"));
    let first = (ds["steps"][0]["t"].as_i64().unwrap() - T0) as f64 * 1e-9;
    assert!((0.42..0.47).contains(&first), "{first}");

    // a 2 s dropout in 6 s: a third of the steps, more than the 10% a profile allows
    let gap = rig(tmp.path(), "gap.mcap", "mcap", &["--wrist-gap", "3,5"]);
    let (ok, _, stderr) = convert(&gap, &tmp.path().join("gap"), &[]);
    assert!(!ok);
    assert!(
        stderr.contains("could not be matched")
            && stderr.contains("camera wrist has no frame within 66.")
            && stderr.contains("--allow-gaps"),
        "{stderr}"
    );
    assert!(!tmp.path().join("gap/dataset.json").exists());
    let (ok, summary, stderr) = convert(&gap, &tmp.path().join("gap"), &["--allow-gaps"]);
    assert!(ok, "{stderr}");
    let s = &summary["summary"];
    // no wrist frame within 1/15 s of the steps from 3.0 s to 4.93 s
    let dropped = s["frames_dropped"].as_u64().unwrap();
    assert!((56..=60).contains(&dropped), "{s}");
    let ds = read_dataset(&tmp.path().join("gap"));
    for st in ds["steps"].as_array().unwrap() {
        let t = (st["t"].as_i64().unwrap() - T0) as f64 * 1e-9;
        assert!(
            !(3.01..4.92).contains(&t),
            "a step at {t} s has a wrist frame"
        );
    }
    let wrist = timing(&ds["meta"]["camera_timing"], "wrist");
    assert!(
        wrist["max_offset_ms"].as_f64().unwrap() <= 67.0 + 4.0,
        "{wrist}"
    );
}

/// The steps of a converted dataset, with what depends on the container left out (nothing).
fn steps_of(dir: &Path) -> serde_json::Value {
    read_dataset(dir)["steps"].clone()
}

#[test]
fn a_ros2_bag_folder_with_mcap_storage_reads_natively_like_the_bare_file() {
    let tmp = tempfile::tempdir().unwrap();
    let args = ["--seconds", "3"];
    let folder = rig(tmp.path(), "bag_mcap", "ros2-mcap", &args);
    let (ok, summary, stderr) = convert(&folder, &tmp.path().join("from_folder"), &[]);
    assert!(ok, "{stderr}");
    assert_eq!(summary["summary"]["frames_dropped"], 0);
    let reference = steps_of(&tmp.path().join("from_folder"));
    assert_eq!(reference.as_array().unwrap().len(), 91);

    // the storage file on its own
    let bare = tmp.path().join("bare.mcap");
    std::fs::copy(folder.join("bag_mcap.mcap"), &bare).unwrap();
    let (ok, _, stderr) = convert(&bare, &tmp.path().join("from_bare"), &[]);
    assert!(ok, "{stderr}");
    assert_eq!(steps_of(&tmp.path().join("from_bare")), reference);

    // split over three files, payloads zstd-compressed per message
    let split = rig(
        tmp.path(),
        "bag_split",
        "ros2-mcap",
        &["--seconds", "3", "--split", "3", "--compression", "message"],
    );
    assert_eq!(
        std::fs::read_dir(&split)
            .unwrap()
            .filter(|e| e
                .as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "mcap"))
            .count(),
        3
    );
    let (ok, _, stderr) = convert(&split, &tmp.path().join("from_split"), &[]);
    assert!(ok, "{stderr}");
    assert_eq!(steps_of(&tmp.path().join("from_split")), reference);

    // split, each file zstd-compressed as a whole (NAME.mcap.zstd)
    let files = rig(
        tmp.path(),
        "bag_files",
        "ros2-mcap",
        &["--seconds", "3", "--split", "2", "--compression", "file"],
    );
    assert!(files.join("bag_files_1.mcap.zstd").is_file());
    let (ok, _, stderr) = convert(&files, &tmp.path().join("from_files"), &[]);
    assert!(ok, "{stderr}");
    assert_eq!(steps_of(&tmp.path().join("from_files")), reference);

    // the same messages through the other containers: the mcap library's bare file, a
    // sqlite3 bag folder and a ROS 1 bag (both read by rosbags)
    for (name, format) in [
        ("py.mcap", "mcap"),
        ("bag_sqlite3", "ros2-sqlite3"),
        ("rig.bag", "ros1"),
    ] {
        let rec = rig(tmp.path(), name, format, &args);
        let out = tmp.path().join(format!("from_{format}"));
        let (ok, _, stderr) = convert(&rec, &out, &[]);
        assert!(ok, "{format}: {stderr}");
        assert_eq!(steps_of(&out), reference, "{format}");
    }

    // inspect reads the folder natively too
    let o = common::run(&["inspect", folder.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let inspect: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let wrist = inspect["topics"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "/cam_wrist/color/image_raw/compressed")
        .unwrap();
    assert_eq!(wrist["message_count"], 46, "{wrist}");
}

#[test]
fn the_shared_rosbag2_mcap_folders_read_natively_with_the_counts_rosbags_gives() {
    use tracekit_convert::BagRecording;
    use tracekit_convert::McapRecording;
    use tracekit_convert::messages::Recording;
    let ros2 = common::shared_data().join("ros2");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&ros2)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir() && p.to_string_lossy().ends_with("_mcap"))
        .collect();
    names.sort();
    assert_eq!(names.len(), 4);
    let counts = |topics: Vec<tracekit_convert::messages::TopicInfo>| {
        let mut c: Vec<(String, u64)> = topics
            .into_iter()
            .filter(|t| t.message_count > 0)
            .map(|t| (t.topic, t.message_count))
            .collect();
        c.sort();
        c
    };
    for folder in &names {
        let mut native = McapRecording::open_bag(folder).unwrap();
        let mut bag = BagRecording::open(folder).unwrap();
        assert_eq!(
            counts(native.topics().unwrap()),
            counts(bag.topics().unwrap()),
            "{}",
            folder.display()
        );
    }
    // the talker's strings, natively and through rosbags
    let folder = ros2.join("rosbag2_talker_mcap");
    let topic = vec!["/topic".to_string()];
    let mut native = McapRecording::open_bag(&folder).unwrap();
    let a: Vec<_> = native
        .messages(&topic)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let mut bag = BagRecording::open(&folder).unwrap();
    let b: Vec<_> = bag.messages(&topic).unwrap().map(|m| m.unwrap()).collect();
    assert_eq!(a.len(), 10);
    assert_eq!(a, b);
}

/// `data` cut at `len` bytes, written to `dir/name`.
fn cut(dir: &Path, name: &str, data: &[u8], len: usize) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, &data[..len]).unwrap();
    p
}

/// Raw messages (file order) of a salvaged read: (topic, log time, payload length), and where
/// the read found the file to end.
fn salvaged(
    path: &Path,
) -> tracekit_convert::Result<(
    Vec<(String, u64, usize)>,
    Option<tracekit_convert::messages::Truncation>,
)> {
    use tracekit_convert::messages::Recording;
    let mut rec = tracekit_convert::McapRecording::open(path)?;
    rec.set_salvage(true);
    let mut out = Vec::new();
    for m in rec.raw_messages()? {
        let m = m?;
        out.push((m.channel.topic.clone(), m.log_time_ns, m.data.len()));
    }
    Ok((out, rec.truncation()))
}

#[test]
fn mcap_files_cut_anywhere_yield_the_whole_messages_before_the_cut() {
    let tmp = tempfile::tempdir().unwrap();
    let python = rig(
        tmp.path(),
        "py.mcap",
        "mcap",
        &["--seconds", "2", "--chunk-kb", "64"],
    );
    let bag = rig(tmp.path(), "bag", "ros2-mcap", &["--seconds", "2"]);
    let shared = common::shared_data().join("mcap");
    for file in [
        python,
        bag.join("bag.mcap"),
        shared.join("mcap_rs_ros1_compressed.mcap"),
        shared.join("mcap_rs_ros1_uncompressed.mcap"),
    ] {
        let data = std::fs::read(&file).unwrap();
        let (whole, none) = salvaged(&file).unwrap();
        assert!(none.is_none(), "{}", file.display());
        assert!(whole.len() > 100);
        let mut last = 0;
        let step = (data.len() / 150).max(1);
        for len in (8..data.len()).step_by(step).chain([data.len() - 1]) {
            let p = cut(tmp.path(), "cut.mcap", &data, len);
            match salvaged(&p) {
                Ok((got, truncation)) => {
                    assert!(!got.is_empty(), "cut at {len}");
                    assert_eq!(got[..], whole[..got.len()], "cut at {len}");
                    assert!(
                        got.len() >= last,
                        "cut at {len}: fewer messages than a shorter cut"
                    );
                    last = got.len();
                    let t = truncation.expect("a cut file is reported truncated");
                    let newest = got.iter().map(|m| m.1).max().unwrap();
                    assert_eq!(t.last_message_ns as u64, newest);
                }
                // nothing whole before the cut: the container error, naming the file
                Err(e) => {
                    assert_eq!(last, 0, "cut at {len}: {e}");
                    assert!(e.to_string().contains("cut.mcap"), "{e}");
                }
            }
        }
        assert!(
            last > whole.len() / 2,
            "{}: {last} of {}",
            file.display(),
            whole.len()
        );
    }
}

/// Convert `rec` cut at each of `fractions` of its bytes (as `cut_N.EXT`): every cut either
/// converts to the first steps of the whole recording, with the truncation in the summary and
/// the episode's source, or (too little left) fails naming the file with nothing written; a
/// re-run resumes, and `--no-salvage` refuses the cut file with `refusal` in its error.
/// Returns how many cuts converted.
fn check_salvaged_conversions(rec: &Path, fractions: &[f64], refusal: &str) -> usize {
    let tmp = tempfile::tempdir().unwrap();
    let ext = rec.extension().unwrap().to_str().unwrap();
    let (ok, _, stderr) = convert(rec, &tmp.path().join("whole"), &[]);
    assert!(ok, "{stderr}");
    let reference = steps_of(&tmp.path().join("whole"));
    let reference = reference.as_array().unwrap();
    let data = std::fs::read(rec).unwrap();
    let mut converted = 0;
    for (n, &fraction) in fractions.iter().enumerate() {
        let len = (data.len() as f64 * fraction) as usize;
        let name = format!("cut_{n}.{ext}");
        let p = cut(tmp.path(), &name, &data, len);
        let out = tmp.path().join(format!("ds_{n}"));
        let (ok, summary, stderr) = convert(&p, &out, &[]);
        assert!(!stderr.contains("panicked"), "{stderr}");
        if !ok {
            // too little left for an episode: a clear error and nothing written
            assert!(fraction < 0.3, "cut at {fraction}: {stderr}");
            assert!(stderr.contains(&name), "{stderr}");
            assert!(!out.join("dataset.json").exists());
            continue;
        }
        converted += 1;
        let t = &summary["summary"]["truncated"][0];
        assert!(t["path"].as_str().unwrap().ends_with(&name), "{summary}");
        let steps = steps_of(&out);
        let steps = steps.as_array().unwrap();
        assert_eq!(t["steps"], steps.len());
        assert!(steps.len() >= 2 && steps.len() < reference.len());
        // frames left out at the cut are counted as read
        let s = &summary["summary"];
        assert_eq!(
            s["frames_read"].as_u64().unwrap(),
            steps.len() as u64
                + s["frames_dropped"].as_u64().unwrap()
                + s["noops_removed"].as_u64().unwrap()
                + t["frames_trimmed"].as_u64().unwrap(),
            "{summary}"
        );
        for (i, (a, b)) in steps.iter().zip(reference).enumerate() {
            assert_eq!(a["t"], b["t"], "cut at {fraction}, step {i}");
            assert_eq!(a["s"], b["s"], "cut at {fraction}, step {i}");
            assert_eq!(a["img"], b["img"], "cut at {fraction}, step {i}");
            // the last step of an episode has no next pose: zero motion by definition
            if i + 1 < steps.len() {
                assert_eq!(a["a"], b["a"], "cut at {fraction}, step {i}");
            }
        }
        let source = common::python(
            "import sys, pyarrow.parquet as pq; print(pq.read_table(sys.argv[1] + '/episodes.parquet').to_pylist()[0]['source'])",
            &[&out],
        );
        assert!(source.contains("(truncated at "), "{source}");
        // resume recognises the salvaged episode
        let (ok, again, stderr) = convert(&p, &out, &[]);
        assert!(ok, "{stderr}");
        assert_eq!(again["summary"]["skipped_existing"], 1, "{again}");
        // --no-salvage refuses the file and writes nothing
        let refused = tmp.path().join(format!("refused_{n}"));
        let (ok, _, stderr) = convert(&p, &refused, &["--no-salvage"]);
        assert!(!ok);
        assert!(stderr.contains(refusal), "{stderr}");
        assert!(!refused.join("dataset.json").exists());
    }
    converted
}

const CUTS: [f64; 10] = [0.02, 0.1, 0.25, 0.4, 0.5, 0.63, 0.77, 0.9, 0.97, 0.999];

#[test]
fn a_truncated_recording_converts_to_the_first_steps_of_the_whole_one() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = rig(
        tmp.path(),
        "whole.mcap",
        "mcap",
        &["--seconds", "4", "--chunk-kb", "32"],
    );
    let converted = check_salvaged_conversions(&rec, &CUTS, "corrupt or truncated MCAP");
    assert!(converted >= 7, "{converted}");
}

#[test]
fn a_truncated_ros1_bag_converts_to_the_first_steps_of_the_whole_one() {
    let tmp = tempfile::tempdir().unwrap();
    for compression in ["", "lz4", "bz2"] {
        let mut args = vec!["--seconds", "4", "--chunk-kb", "24"];
        if !compression.is_empty() {
            args.extend(["--bag-compression", compression]);
        }
        let rec = rig(
            tmp.path(),
            &format!("whole{compression}.bag"),
            "ros1",
            &args,
        );
        // every cut of the uncompressed bag; fewer of the compressed ones (the same code path
        // but for the decompression of the cut chunk)
        let cuts: &[f64] = if compression.is_empty() {
            &CUTS
        } else {
            &[0.02, 0.4, 0.77, 0.999]
        };
        let converted = check_salvaged_conversions(&rec, cuts, "truncated ROS 1 bag: ");
        assert!(converted + 3 >= cuts.len(), "{compression}: {converted}");
    }
}

/// Per topic, the messages of a salvaged read of a bag (in the reader's order, every topic it
/// decodes) and the topics' counts; where the read found the bag to end.
type BagRead = (
    Vec<tracekit_convert::messages::TimedMessage>,
    Vec<(String, u64)>,
    Option<tracekit_convert::messages::Truncation>,
);

fn read_bag(path: &Path, salvage: bool) -> tracekit_convert::Result<BagRead> {
    use tracekit_convert::messages::Recording;
    let mut bag = tracekit_convert::BagRecording::open_with(path, salvage)?;
    let topics = bag.topics()?;
    let decodable: Vec<String> = topics
        .iter()
        .filter(|t| t.kind().is_some())
        .map(|t| t.topic.clone())
        .collect();
    let skipped: Vec<String> = bag.skipped().into_iter().map(|s| s.topic).collect();
    let wanted: Vec<String> = decodable
        .into_iter()
        .filter(|t| !skipped.contains(t))
        .collect();
    let messages = bag.messages(&wanted)?.collect::<Result<Vec<_>, _>>()?;
    let counts = topics
        .iter()
        .map(|t| (t.topic.clone(), t.message_count))
        .collect();
    Ok((messages, counts, bag.truncation()))
}

#[test]
fn ros1_bags_cut_anywhere_yield_the_whole_messages_before_the_cut() {
    let tmp = tempfile::tempdir().unwrap();
    let mut files = vec![
        rig(
            tmp.path(),
            "plain.bag",
            "ros1",
            &["--seconds", "2", "--chunk-kb", "16"],
        ),
        rig(
            tmp.path(),
            "lz4.bag",
            "ros1",
            &[
                "--seconds",
                "2",
                "--chunk-kb",
                "16",
                "--bag-compression",
                "lz4",
            ],
        ),
    ];
    let shared = common::shared_data().join("ros1");
    for name in [
        "rosbagjs_turtlesim_example.bag",
        "rosbagjs_turtlesim_example-bz2.bag",
        "rosbagjs_turtlesim_example-lz4.bag",
        "pr2_joint_states_indexed.bag",
        "lerobot_realsense_test_rs.bag",
        "embag_test_2.bag",
    ] {
        files.push(shared.join(name));
    }
    for file in files {
        let data = std::fs::read(&file).unwrap();
        let (whole, whole_counts, none) = read_bag(&file, true).unwrap();
        assert!(none.is_none(), "{}", file.display());
        let total: u64 = whole_counts.iter().map(|c| c.1).sum();
        let mut last = 0;
        let step = (data.len() / 40).max(1);
        for len in (13..data.len()).step_by(step).chain([data.len() - 1]) {
            let p = cut(tmp.path(), "cut.bag", &data, len);
            // without salvaging, an error naming the file
            let refused = tracekit_convert::BagRecording::open(&p)
                .err()
                .unwrap()
                .to_string();
            assert!(
                refused.contains("cut.bag") && refused.contains("truncated"),
                "{refused}"
            );
            match read_bag(&p, true) {
                Ok((got, counts, truncation)) => {
                    let t = truncation.expect("a cut bag is reported truncated");
                    // only whole messages of the file, as it has them
                    for m in &got {
                        assert!(
                            whole.contains(m),
                            "cut at {len}: {} at {}",
                            m.topic,
                            m.log_time_ns
                        );
                    }
                    let n: u64 = counts.iter().map(|c| c.1).sum();
                    assert!(n > 0 && n <= total, "cut at {len}");
                    for (topic, c) in &counts {
                        let w = whole_counts.iter().find(|w| &w.0 == topic).unwrap().1;
                        assert!(*c <= w, "cut at {len}: {topic}");
                    }
                    assert!(n >= last, "cut at {len}: fewer messages than a shorter cut");
                    last = n;
                    if let Some(newest) = got.iter().map(|m| m.log_time_ns).max() {
                        assert!(t.last_message_ns >= newest);
                    }
                }
                // nothing whole before the cut: an error naming the file
                Err(e) => {
                    assert_eq!(last, 0, "cut at {len}: {e}");
                    assert!(e.to_string().contains("cut.bag"), "{e}");
                }
            }
        }
        assert!(last > total / 2, "{}: {last} of {total}", file.display());
    }
}

#[test]
fn a_sqlite3_bag_with_an_unread_write_ahead_log_converts_every_message() {
    let tmp = tempfile::tempdir().unwrap();
    let args = ["--seconds", "4"];
    let whole = rig(tmp.path(), "whole", "ros2-sqlite3", &args);
    let killed = rig(
        tmp.path(),
        "killed",
        "ros2-sqlite3",
        &["--seconds", "4", "--killed-at", "0.5"],
    );
    let wal = killed.join("killed.db3-wal");
    assert!(std::fs::metadata(&wal).unwrap().len() > 0);
    let before = std::fs::read(killed.join("killed.db3")).unwrap();
    // the reader sees every message, the log's too
    let (all, _, none) = read_bag(&whole, false).unwrap();
    assert!(none.is_none());
    let (got, _, t) = read_bag(&killed, true).unwrap();
    assert_eq!(got.len(), all.len());
    assert_eq!(got, all);
    let t = t.expect("a bag with a write-ahead log is reported");
    assert_eq!(
        t.last_message_ns,
        all.iter().map(|m| m.log_time_ns).max().unwrap()
    );
    assert!(t.reason.contains("killed.db3-wal"), "{}", t.reason);
    // converted: the whole bag's first steps, reported as truncated at its last message
    let (ok, _, stderr) = convert(&whole, &tmp.path().join("ds_whole"), &[]);
    assert!(ok, "{stderr}");
    let reference = steps_of(&tmp.path().join("ds_whole"));
    let out = tmp.path().join("ds");
    let (ok, summary, stderr) = convert(&killed, &out, &[]);
    assert!(ok, "{stderr}");
    let truncated = &summary["summary"]["truncated"][0];
    assert!(
        truncated["reason"]
            .as_str()
            .unwrap()
            .contains("write-ahead log"),
        "{summary}"
    );
    let steps = steps_of(&out);
    let (steps, reference) = (steps.as_array().unwrap(), reference.as_array().unwrap());
    assert!(
        steps.len() + 4 >= reference.len() && steps.len() < reference.len(),
        "{}",
        steps.len()
    );
    for (i, (a, b)) in steps.iter().zip(reference).enumerate() {
        assert_eq!(
            (&a["t"], &a["s"], &a["img"]),
            (&b["t"], &b["s"], &b["img"]),
            "step {i}"
        );
    }
    // the user's files are not touched
    assert_eq!(std::fs::read(killed.join("killed.db3")).unwrap(), before);
    assert!(std::fs::metadata(&wal).unwrap().len() > 0);
    // --no-salvage refuses it
    let (ok, _, stderr) = convert(&killed, &tmp.path().join("refused"), &["--no-salvage"]);
    assert!(!ok);
    assert!(
        stderr.contains("un-checkpointed write-ahead log killed.db3-wal"),
        "{stderr}"
    );
    assert!(!tmp.path().join("refused").join("dataset.json").exists());
}

#[test]
fn inspect_reads_a_truncated_recording_up_to_its_cut() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, format) in [("rig.mcap", "mcap"), ("rig.bag", "ros1")] {
        let rec = rig(
            tmp.path(),
            name,
            format,
            &["--seconds", "2", "--chunk-kb", "16"],
        );
        let data = std::fs::read(&rec).unwrap();
        let p = cut(
            tmp.path(),
            &format!("cut_{name}"),
            &data,
            data.len() * 2 / 3,
        );
        let o = common::tracekit()
            .arg("inspect")
            .arg(&p)
            .arg("--json")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!(
            summary["truncated"]
                .as_str()
                .unwrap()
                .starts_with("truncated at "),
            "{summary}"
        );
        assert!(summary["suggested_profile"].is_string(), "{summary}");
    }
}
