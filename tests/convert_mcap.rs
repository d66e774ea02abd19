//! `tracekit inspect` / `tracekit convert` on MCAP: the official conformance files, real
//! third-party recordings, synthetic recordings with ground truth, and bad input.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use tracekit_convert::McapRecording;
use tracekit_convert::messages::{
    CameraInfo, CompressedImage, Header, JointState, Message, PoseStamped, RawPose, Recording,
    StdString, TfMessage, TransformStamped,
};
use tracekit_convert::{McapRecorder, RecorderOptions};

use crate::common;

fn mcap_data(name: &str) -> PathBuf {
    common::shared_data().join("mcap").join(name)
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Every file under `dir` with the extension `ext`, sorted.
fn files_with(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            files_with(&p, ext, out);
        } else if p.extension().is_some_and(|e| e == ext) {
            out.push(p);
        }
    }
    out.sort();
}

#[test]
fn conformance_files_all_read_with_the_expected_message_counts() {
    let mut files = Vec::new();
    files_with(&mcap_data("conformance"), "mcap", &mut files);
    assert!(files.len() >= 170, "{} conformance files", files.len());
    for mcap in &files {
        let expected: serde_json::Value =
            serde_json::from_reader(File::open(mcap.with_extension("json")).unwrap()).unwrap();
        let records = expected["records"].as_array().unwrap();
        let want = records.iter().filter(|r| r["type"] == "Message").count();
        let mut want_logs: Vec<u64> = records
            .iter()
            .filter(|r| r["type"] == "Message")
            .map(|r| {
                let fields = r["fields"].as_array().unwrap();
                let lt = fields.iter().find(|f| f[0] == "log_time").unwrap();
                lt[1].as_str().unwrap().parse().unwrap()
            })
            .collect();
        let rec = McapRecording::open(mcap).unwrap();
        let mut got_logs = Vec::new();
        for m in rec.raw_messages().unwrap() {
            let m = m.unwrap_or_else(|e| panic!("{}: {e}", mcap.display()));
            assert_eq!(m.data, vec![1, 2, 3], "{}", mcap.display());
            got_logs.push(m.log_time_ns);
        }
        want_logs.sort();
        got_logs.sort();
        assert_eq!(got_logs.len(), want, "{}", mcap.display());
        assert_eq!(got_logs, want_logs, "{}", mcap.display());
    }
    // And through the CLI: inspect counts the messages of one chunked+indexed variant.
    let one = mcap_data("conformance/TenMessages/TenMessages-ch-chx-mx-st-sum.mcap");
    let out = common::run(&["inspect", "--json", one.to_str().unwrap()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["message_count"], 10);
    assert_eq!(v["topics"][0]["topic"], "example");
    assert_eq!(v["topics"][0]["decodable"], false);
}

const PY_DECODE_RERUN: &str = include_str!("py/decode_rerun_mcap.py");

fn sha256_hex(data: &[u8]) -> String {
    let out = common::python(
        "import sys, hashlib; print(hashlib.sha256(open(sys.argv[1], 'rb').read()).hexdigest())",
        &[&write_tmp(data)],
    );
    out.trim().to_string()
}

fn write_tmp(data: &[u8]) -> PathBuf {
    let dir = tempfile::tempdir().unwrap().keep();
    let p = dir.join("blob");
    std::fs::write(&p, data).unwrap();
    p
}

#[test]
fn the_first_message_of_a_topic_read_without_read_ahead_is_the_first_of_the_stream() {
    // zstd-compressed chunks (read ahead in parallel by `messages`) and uncompressed ones
    for name in [
        "mcap_rs_ros1_compressed.mcap",
        "rerun_supported_ros2_messages.mcap",
    ] {
        let mut rec = McapRecording::open(mcap_data(name)).unwrap();
        let topics = rec.listed_topics().unwrap();
        let mut decodable = 0;
        for t in topics.iter().filter(|t| t.message_count > 0) {
            let streamed = rec.messages(std::slice::from_ref(&t.topic)).unwrap().next();
            let first = rec.first_message(&t.topic);
            match (streamed, first) {
                (Some(Ok(a)), Some(Ok(b))) => {
                    assert_eq!(a, b, "{name} {}", t.topic);
                    decodable += 1;
                }
                (Some(Err(_)), Some(Err(_))) => {} // a type the decoder does not read
                (a, b) => panic!("{name} {}: {a:?} against {b:?}", t.topic),
            }
        }
        assert!(decodable > 0, "{name}");
    }
    let mut rec = McapRecording::open(mcap_data("rerun_supported_ros2_messages.mcap")).unwrap();
    assert!(rec.first_message("/no/such/topic").is_none());
}

#[test]
fn rerun_ros2_messages_decode_to_the_values_python_reads() {
    let path = mcap_data("rerun_supported_ros2_messages.mcap");
    let py: serde_json::Value =
        serde_json::from_str(&common::python(PY_DECODE_RERUN, &[&path])).unwrap();
    let mut rec = McapRecording::open(&path).unwrap();
    let topics: Vec<String> = [
        "/image",
        "/compressed_image",
        "/camera_info",
        "/joint_state",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut joints = Vec::new();
    for m in rec.messages(&topics).unwrap() {
        let m = m.unwrap();
        match m.message {
            Message::Image(i) => {
                let want = &py["/image"];
                assert_eq!(i.width, want["w"].as_u64().unwrap() as u32);
                assert_eq!(i.height, want["h"].as_u64().unwrap() as u32);
                assert_eq!(i.encoding, want["enc"].as_str().unwrap());
                assert_eq!(i.step, want["step"].as_u64().unwrap() as u32);
                assert_eq!(i.header.stamp_ns, want["stamp"].as_i64().unwrap());
                assert_eq!(sha256_hex(&i.data), want["sha"].as_str().unwrap());
            }
            Message::CompressedImage(c) => {
                let want = &py["/compressed_image"];
                assert_eq!(c.format, want["fmt"].as_str().unwrap());
                assert_eq!(c.data.len(), want["n"].as_u64().unwrap() as usize);
                assert_eq!(sha256_hex(&c.data), want["sha"].as_str().unwrap());
            }
            Message::CameraInfo(ci) => {
                let want = &py["/camera_info"];
                assert_eq!(ci.width, want["w"].as_u64().unwrap() as u32);
                assert_eq!(ci.distortion_model, want["model"].as_str().unwrap());
                let k: Vec<f64> = serde_json::from_value(want["k"].clone()).unwrap();
                let d: Vec<f64> = serde_json::from_value(want["d"].clone()).unwrap();
                let p: Vec<f64> = serde_json::from_value(want["p"].clone()).unwrap();
                assert_eq!(ci.k.to_vec(), k);
                assert_eq!(ci.d, d);
                assert_eq!(ci.p.to_vec(), p);
            }
            Message::JointState(j) => joints.push(j),
            other => panic!("unexpected {other:?}"),
        }
    }
    let want_joints = py["/joint_state"].as_array().unwrap();
    assert_eq!(joints.len(), want_joints.len());
    assert_eq!(joints.len(), 15);
    for (j, w) in joints.iter().zip(want_joints) {
        let names: Vec<String> = serde_json::from_value(w["names"].clone()).unwrap();
        let pos: Vec<f64> = serde_json::from_value(w["pos"].clone()).unwrap();
        assert_eq!(j.name, names);
        assert_eq!(j.position, pos);
        assert_eq!(j.header.stamp_ns, w["stamp"].as_i64().unwrap());
    }
    assert_eq!(
        joints[0].name,
        [
            "shoulder_joint",
            "elbow_joint",
            "wrist_joint",
            "gripper_joint"
        ]
    );
}

#[test]
fn ros1_profile_files_decode_the_same_compressed_or_not() {
    let read = |name: &str| {
        let mut rec = McapRecording::open(mcap_data(name)).unwrap();
        rec.messages(&["/tf".to_string()])
            .unwrap()
            .map(|m| m.unwrap())
            .collect::<Vec<_>>()
    };
    let a = read("mcap_rs_ros1_compressed.mcap");
    let b = read("mcap_rs_ros1_uncompressed.mcap");
    assert_eq!(a.len(), 774);
    assert_eq!(a, b);
    let Message::TfMessage(tf) = &a[0].message else {
        panic!()
    };
    assert_eq!(tf.transforms[0].header.frame_id, "base_link");
    assert_eq!(tf.transforms[0].child_frame_id, "radar");
    assert_eq!(tf.transforms[0].transform.position, [3.835, 0.0, 0.0]);
    // inspect lists both topics with their counts, and the undecodable one as such
    let out = common::run(&[
        "inspect",
        "--json",
        mcap_data("mcap_rs_ros1_compressed.mcap").to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let counts: BTreeMap<String, u64> = v["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["topic"].as_str().unwrap().to_string(),
                t["message_count"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(counts["/tf"], 774);
    assert_eq!(counts["/diagnostics"], 52);
    assert!(
        v["suggestion_problem"]
            .as_str()
            .unwrap()
            .contains("no image topic")
    );
}

#[test]
fn inspect_into_a_closed_pipe_exits_quietly() {
    // `tracekit inspect FILE | head -1`: the reader of stdout is gone before anything is
    // written (closed right after the start), so every line meets a broken pipe.
    let rec = mcap_data("mcap_rs_ros1_compressed.mcap");
    for extra in [None, Some("--json")] {
        let mut child = common::tracekit()
            .arg("inspect")
            .arg(&rec)
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success() && out.stderr.is_empty(),
            "{:?}: {}",
            out.status,
            stderr(&out)
        );
    }
}

#[test]
fn a_missing_input_is_named_once_with_its_reason_once() {
    // The message of a missing input already says why; the command line does not repeat the
    // source error's text after it.
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("missing.mcap");
    let out = common::run(&[
        "convert",
        missing.to_str().unwrap(),
        "--out",
        tmp.path().join("ds").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert_eq!(err.matches("missing.mcap").count(), 1, "{err}");
    assert_eq!(err.matches("no such file or folder").count(), 1, "{err}");
    assert!(!tmp.path().join("ds").exists());
}

#[test]
fn inspect_reads_a_folder_without_metadata_yaml_only_when_it_holds_one_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let folder = tmp.path().join("bag_without_metadata");
    std::fs::create_dir(&folder).unwrap();
    let o = common::run(&["inspect", folder.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("bag_without_metadata")
            && e.contains("without metadata.yaml")
            && e.contains("no recording"),
        "{e}"
    );
    // One MCAP file: self-describing, read as that file.
    std::fs::copy(
        mcap_data("mcap_rs_ros1_compressed.mcap"),
        folder.join("a.mcap"),
    )
    .unwrap();
    let o = common::run(&["inspect", "--json", folder.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["path"].as_str().unwrap().ends_with("a.mcap"), "{v}");
    // Two: which one is meant (or in which order) is unknown, so the folder is named.
    std::fs::copy(
        mcap_data("mcap_rs_ros1_compressed.mcap"),
        folder.join("b.mcap"),
    )
    .unwrap();
    let o = common::run(&["inspect", folder.to_str().unwrap()]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("bag_without_metadata") && e.contains("2 recordings (a.mcap, b.mcap)"),
        "{e}"
    );
    assert!(!e.contains("panicked"), "{e}");
}

#[test]
fn corrupt_and_unsupported_files_fail_with_a_clear_message_and_no_output() {
    let tmp = tempfile::tempdir().unwrap();
    let out_dir = tmp.path().join("ds");
    let bad = mcap_data("mcap_rs_chunk_not_closed_MALFORMED.mcap");
    let out = common::run(&[
        "convert",
        bad.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("mcap_rs_chunk_not_closed_MALFORMED.mcap"),
        "{err}"
    );
    assert!(err.contains("corrupt or truncated MCAP"), "{err}");
    assert!(!out_dir.exists(), "no dataset files for a failed run");

    let proto = mcap_data("rerun_simple_protobuf_jsonschema.mcap");
    let out = common::run(&[
        "convert",
        proto.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("rerun_simple_protobuf_jsonschema.mcap"),
        "{err}"
    );
    assert!(
        err.contains("unsupported message encodings json, protobuf"),
        "{err}"
    );
    assert!(!out_dir.exists());

    // A ROS file without the profile's topics lists what it has.
    let ros1 = mcap_data("mcap_rs_ros1_uncompressed.mcap");
    let out = common::run(&[
        "convert",
        ros1.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("/tf (tf2_msgs/TFMessage)"), "{err}");
    assert!(err.contains("no image topic"), "{err}");
}

// ---------- hand-made recordings: exact values and the bad-input cases ----------

const ONE_CAMERA_PROFILE: &str = r#"
name = "one-camera"
[[cameras]]
name = "third_view"
role = "third_view"
topic = "/cam/image/compressed"
info_topic = "/cam/camera_info"
[ee_pose]
topic = "/ee_pose"
[gripper]
topic = "/joints"
joint = "finger"
open = 0.04
closed = 0.0
[task]
topic = "/task"
[outcome]
topic = "/outcome"
"#;

/// What to break in a hand-made recording.
#[derive(Clone, Copy, Default)]
struct Fault {
    nan_pose_at: Option<usize>,
    backwards_pose_at: Option<usize>,
    frames: Option<usize>,
    failed: bool,
}

fn tiny_jpeg() -> Vec<u8> {
    let img = image::RgbImage::from_fn(8, 6, |x, y| image::Rgb([x as u8 * 30, y as u8 * 40, 7]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

const T0: i64 = 1_700_000_000_000_000_000;
const FRAME_NS: i64 = 100_000_000; // 10 Hz camera
const POSE_NS: i64 = 20_000_000; // 50 Hz pose

fn header(t: i64, frame: &str) -> Header {
    Header {
        stamp_ns: t,
        frame_id: frame.into(),
    }
}

/// A recording of one camera at 10 Hz, a pose at 50 Hz moving 1 cm/s in x (pausing between
/// frames 4 and 8), the gripper closing halfway through, and the task/outcome strings.
fn write_recording(path: &Path, fault: Fault) {
    let mut rec = McapRecorder::new(File::create(path).unwrap(), &RecorderOptions::new()).unwrap();
    let frames = fault.frames.unwrap_or(12);
    let end = T0 + (frames as i64 - 1) * FRAME_NS;
    rec.write(
        "/task",
        T0 as u64,
        &StdString {
            data: "poke the lion".into(),
        },
    )
    .unwrap();
    rec.write(
        "/tf_static",
        T0 as u64,
        &TfMessage {
            transforms: vec![TransformStamped {
                header: header(T0, "base"),
                child_frame_id: "cam_optical".into(),
                transform: RawPose {
                    position: [0.5, 0.0, 1.0],
                    orientation: [1.0, 0.0, 0.0, 0.0],
                },
            }],
        },
    )
    .unwrap();
    let x_at = |t: i64| {
        // 1 cm/s, holding still from 0.4 s to 0.8 s
        let s = (t - T0) as f64 * 1e-9;
        0.01 * s.min(0.4) + 0.01 * (s - 0.8).max(0.0)
    };
    let jpeg = tiny_jpeg();
    let mut t = T0;
    let mut k = 0usize;
    while t <= end {
        let mut stamp = t;
        if fault.backwards_pose_at == Some(k) {
            stamp = t - 3 * POSE_NS;
        }
        let mut pose = RawPose {
            position: [x_at(t), 0.0, 0.3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        };
        if fault.nan_pose_at == Some(k) {
            pose.position[1] = f64::NAN;
        }
        rec.write(
            "/ee_pose",
            t as u64,
            &PoseStamped {
                header: header(stamp, "base"),
                pose,
            },
        )
        .unwrap();
        if (t - T0) % FRAME_NS == 0 {
            let frame = ((t - T0) / FRAME_NS) as usize;
            rec.write(
                "/cam/image/compressed",
                t as u64,
                &CompressedImage {
                    header: header(t, "cam_optical"),
                    format: "jpeg".into(),
                    data: jpeg.clone().into(),
                },
            )
            .unwrap();
            rec.write(
                "/cam/camera_info",
                t as u64,
                &CameraInfo {
                    header: header(t, "cam_optical"),
                    width: 8,
                    height: 6,
                    distortion_model: "plumb_bob".into(),
                    d: vec![0.0; 5],
                    k: [10.0, 0.0, 4.0, 0.0, 11.0, 3.0, 0.0, 0.0, 1.0],
                    r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    p: [0.0; 12],
                },
            )
            .unwrap();
            let finger = if frame >= frames / 2 { 0.0 } else { 0.04 };
            rec.write(
                "/joints",
                t as u64,
                &JointState {
                    header: header(t, ""),
                    name: vec!["other".into(), "finger".into()],
                    position: vec![1.0, finger],
                    velocity: vec![],
                    effort: vec![],
                },
            )
            .unwrap();
        }
        t += POSE_NS;
        k += 1;
    }
    let outcome = if fault.failed { "failure" } else { "success" };
    rec.write(
        "/outcome",
        end as u64,
        &StdString {
            data: outcome.into(),
        },
    )
    .unwrap();
    rec.finish().unwrap();
}

fn convert(inputs: &[&Path], out: &Path, extra: &[&str]) -> std::process::Output {
    let tmp = out.with_extension("toml");
    std::fs::write(&tmp, ONE_CAMERA_PROFILE).unwrap();
    let mut args: Vec<String> = vec!["convert".into()];
    args.extend(inputs.iter().map(|p| p.display().to_string()));
    args.extend(["--out".into(), out.display().to_string()]);
    args.extend(["--profile".into(), tmp.display().to_string()]);
    args.extend(extra.iter().map(|s| s.to_string()));
    common::tracekit().args(&args).output().unwrap()
}

const PY_STEPS: &str = include_str!("py/read_steps.py");

fn read_dataset(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&common::python(PY_STEPS, &[dir])).unwrap()
}

#[test]
fn a_hand_made_recording_converts_to_the_expected_steps() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("ep.mcap");
    write_recording(&rec, Fault::default());
    let out_dir = tmp.path().join("ds");
    let out = convert(&[&rec], &out_dir, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // frames 4..8 hold still; the gripper command changes at step 5 (it closes at frame 6), so
    // steps 4, 6 and 7 are the no-ops
    assert_eq!(summary["summary"]["noops_removed"], 3, "{summary}");
    assert_eq!(summary["summary"]["episodes_written"], 1);
    let ds = read_dataset(&out_dir);
    let steps = ds["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 12 - 3);
    let times: Vec<i64> = steps.iter().map(|s| s["t"].as_i64().unwrap()).collect();
    let frames_kept: Vec<i64> = times.iter().map(|t| (t - T0) / FRAME_NS).collect();
    assert_eq!(frames_kept, vec![0, 1, 2, 3, 5, 8, 9, 10, 11]);
    for (i, s) in steps.iter().enumerate() {
        assert_eq!(s["f"], i as i64);
        let state: Vec<f64> = serde_json::from_value(s["s"].clone()).unwrap();
        let secs = (times[i] - T0) as f64 * 1e-9;
        let x = 0.01 * secs.min(0.4) + 0.01 * (secs - 0.8).max(0.0);
        assert!((state[0] - x).abs() < 1e-6, "step {i}: {state:?} vs {x}");
        assert_eq!(&state[3..7], &[0.0, 0.0, 0.0, 1.0]);
        let gripper = if frames_kept[i] >= 6 { 1.0 } else { 0.0 };
        assert_eq!(state[7], gripper, "step {i}");
        let action: Vec<f64> = serde_json::from_value(s["a"].clone()).unwrap();
        if i + 1 < steps.len() {
            let next: Vec<f64> = serde_json::from_value(steps[i + 1]["s"].clone()).unwrap();
            assert!((action[0] - (next[0] - state[0])).abs() < 1e-6);
            assert_eq!(action[6], next[7]);
        } else {
            assert_eq!(&action[..6], &[0.0; 6]);
            assert_eq!(action[6], state[7]);
        }
        assert_eq!(s["img"].as_u64().unwrap() as usize, tiny_jpeg().len());
    }
    assert_eq!(ds["tasks"][0]["task"], "poke the lion");
    assert_eq!(ds["episodes"][0]["success"], true);
    assert_eq!(ds["episodes"][0]["start_time_ns"], T0);
    let cam = &ds["meta"]["cameras"][0];
    assert_eq!(cam["name"], "third_view");
    assert_eq!(cam["encoding"], "jpeg");
    assert_eq!(cam["width"], 8);
    let cal = &cam["calibration"];
    assert_eq!(cal["intrinsics"]["fx"], 10.0);
    assert_eq!(cal["intrinsics"]["cy"], 3.0);
    assert!(cal["base_from_camera"].is_object(), "{cal}");
    assert_eq!(ds["meta"]["fps"], 10.0);

    // validate accepts it
    let v = common::run(&["validate", out_dir.to_str().unwrap()]);
    assert!(
        v.status.success(),
        "{}{}",
        String::from_utf8_lossy(&v.stdout),
        stderr(&v)
    );

    // --keep-noops keeps every frame
    let all_dir = tmp.path().join("all");
    let out = convert(&[&rec], &all_dir, &["--keep-noops", "--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        read_dataset(&all_dir)["steps"].as_array().unwrap().len(),
        12
    );
}

#[test]
fn several_inputs_skip_the_bad_ones_resume_and_give_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let good_a = tmp.path().join("a.mcap");
    let nan = tmp.path().join("b_nan.mcap");
    let back = tmp.path().join("c_backwards.mcap");
    let short = tmp.path().join("d_short.mcap");
    let failed = tmp.path().join("e_failed.mcap");
    let good_f = tmp.path().join("f.mcap");
    write_recording(&good_a, Fault::default());
    write_recording(
        &nan,
        Fault {
            nan_pose_at: Some(7),
            ..Fault::default()
        },
    );
    write_recording(
        &back,
        Fault {
            backwards_pose_at: Some(9),
            ..Fault::default()
        },
    );
    write_recording(
        &short,
        Fault {
            frames: Some(1),
            ..Fault::default()
        },
    );
    write_recording(
        &failed,
        Fault {
            failed: true,
            ..Fault::default()
        },
    );
    write_recording(&good_f, Fault::default());
    let inputs = [
        good_a.as_path(),
        &nan,
        &back,
        &short,
        &failed,
        good_f.as_path(),
    ];
    let out_dir = tmp.path().join("ds");
    let out = convert(&inputs, &out_dir, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let s = &s["summary"];
    assert_eq!(s["episodes_written"], 2, "{s}");
    assert_eq!(s["failed_demos_dropped"], 1);
    let failures = s["failures"].as_array().unwrap();
    assert_eq!(failures.len(), 3);
    let t_nan = T0 + 7 * POSE_NS;
    let t_back = T0 + 9 * POSE_NS - 3 * POSE_NS;
    let e0 = failures[0]["error"].as_str().unwrap();
    assert!(e0.contains("b_nan.mcap") && e0.contains("/ee_pose"), "{e0}");
    assert!(
        e0.contains(&format!("{t_nan} ns")) && e0.contains("not finite"),
        "{e0}"
    );
    let e1 = failures[1]["error"].as_str().unwrap();
    assert!(
        e1.contains("c_backwards.mcap") && e1.contains("/ee_pose"),
        "{e1}"
    );
    assert!(
        e1.contains(&format!("not monotonic at {t_back} ns")),
        "{e1}"
    );
    let e2 = failures[2]["error"].as_str().unwrap();
    assert!(
        e2.contains("d_short.mcap") && e2.contains("too short"),
        "{e2}"
    );

    let ds = read_dataset(&out_dir);
    let sources: Vec<String> = ds["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["source"].as_str().unwrap().to_string())
        .collect();
    assert!(
        sources[0].ends_with("a.mcap") && sources[1].ends_with("f.mcap"),
        "{sources:?}"
    );

    // Re-running skips what is there and rewrites nothing.
    let snapshot = |dir: &Path| {
        let mut files = Vec::new();
        files_with(&dir.join("steps"), "parquet", &mut files);
        files.push(dir.join("episodes.parquet"));
        files.push(dir.join("tasks.parquet"));
        files.push(dir.join("dataset.json"));
        files
            .iter()
            .map(|f| (f.clone(), std::fs::read(f).unwrap()))
            .collect::<Vec<_>>()
    };
    let before = snapshot(&out_dir);
    let out = convert(&inputs, &out_dir, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["summary"]["episodes_written"], 0);
    assert_eq!(s["summary"]["skipped_existing"], 2);
    assert_eq!(snapshot(&out_dir), before);

    // A second output from the same inputs has the same step bytes.
    let again = tmp.path().join("again");
    let out = convert(&inputs, &again, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let a: Vec<Vec<u8>> = snapshot(&out_dir).into_iter().map(|(_, b)| b).collect();
    let b: Vec<Vec<u8>> = snapshot(&again).into_iter().map(|(_, b)| b).collect();
    assert_eq!(
        a[..a.len() - 1],
        b[..b.len() - 1],
        "steps/episodes/tasks identical"
    );

    // --keep-failed keeps the failed demo, flagged.
    let kept = tmp.path().join("kept");
    let out = convert(&[&failed], &kept, &["--keep-failed"]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(read_dataset(&kept)["episodes"][0]["success"], false);

    // --fail-fast stops at the first bad one, and only bad inputs exit non-zero.
    let ff = tmp.path().join("ff");
    let out = convert(&[&nan, &good_a], &ff, &["--fail-fast"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("b_nan.mcap"), "{}", stderr(&out));
    assert!(!ff.join("dataset.json").exists());
}

/// Parts are not synced unless `--sync`: a power cut can leave a renamed part shorter than the
/// tables say. The next run finds it, warns, and converts its episodes again, to the bytes an
/// uninterrupted run writes.
#[test]
fn a_part_a_power_cut_left_short_is_converted_again() {
    let tmp = tempfile::tempdir().unwrap();
    let inputs: Vec<PathBuf> = ["a", "b", "c"]
        .iter()
        .map(|n| tmp.path().join(format!("{n}.mcap")))
        .collect();
    for input in &inputs {
        write_recording(input, Fault::default());
    }
    let inputs: Vec<&Path> = inputs.iter().map(PathBuf::as_path).collect();
    let tables = |dir: &Path| {
        let mut files = Vec::new();
        files_with(&dir.join("steps"), "parquet", &mut files);
        files.sort();
        files.push(dir.join("episodes.parquet"));
        files.push(dir.join("tasks.parquet"));
        files
            .iter()
            .map(|f| {
                (
                    f.strip_prefix(dir).unwrap().to_owned(),
                    std::fs::read(f).unwrap(),
                )
            })
            .collect::<Vec<_>>()
    };
    let synced = tmp.path().join("synced");
    let out = convert(&inputs, &synced, &["--sync"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let cut = tmp.path().join("cut");
    let out = convert(&inputs, &cut, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        tables(&cut),
        tables(&synced),
        "--sync writes the same bytes"
    );

    let part = cut.join("steps/part-00000.parquet");
    common::cut_short(&part, 3);
    // A run without one of the recordings to convert again refuses, and changes nothing.
    let before = tables(&cut);
    let out = convert(&inputs[..2], &cut, &[]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("steps/part-00000.parquet is not whole")
            && err.contains("1 of their recordings are not among this run's inputs")
            && err.contains("c.mcap"),
        "{err}"
    );
    assert_eq!(tables(&cut), before);
    let out = convert(&inputs, &cut, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("steps/part-00000.parquet is not whole") && err.contains("converted again"),
        "{err}"
    );
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(s["summary"]["episodes_written"], 3, "{s}");
    assert_eq!(s["summary"]["skipped_existing"], 0, "{s}");
    assert_eq!(tables(&cut), tables(&synced));
    assert_eq!(read_dataset(&cut)["steps"], read_dataset(&synced)["steps"]);
}

// ---------- synthetic recordings with ground truth ----------

const PY_TRUTH: &str = include_str!("py/steps_against_synth_truth.py");

#[test]
fn synthetic_recordings_convert_to_their_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    let out = common::run(&[
        "synth",
        "--out",
        rec.to_str().unwrap(),
        "--episodes",
        "2",
        "--size",
        "160x120",
        "--seed",
        "7",
        "--fail-rate",
        "0.0",
    ]);
    assert!(out.status.success(), "synth: {}", stderr(&out));
    let ds = tmp.path().join("ds");
    let out = common::run(&[
        "convert",
        rec.to_str().unwrap(),
        "--out",
        ds.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let s = &s["summary"];
    assert_eq!(s["episodes_written"], 2, "{s}");
    assert_eq!(s["failures"].as_array().unwrap().len(), 0, "{s}");
    let truth: serde_json::Value =
        serde_json::from_str(&common::python(PY_TRUTH, &[&rec, &ds])).unwrap();
    assert_eq!(
        truth["matched"], truth["rows"],
        "every step joins the ground truth on time_ns"
    );
    // Interpolating a 100 Hz pose at the frame time: well under a millimetre.
    assert!(truth["worst_pos"].as_f64().unwrap() < 1e-3, "{truth}");
    assert!(truth["worst_grip"].as_f64().unwrap() < 0.05, "{truth}");
    // No-op filter removes the inserted pauses: kept + removed = frames, removed ~ paused frames.
    let total_frames: u64 = truth["frames"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    let paused: u64 = truth["paused"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    let removed = s["noops_removed"].as_u64().unwrap();
    let written = s["steps_written"].as_u64().unwrap();
    assert_eq!(
        written + removed + s["frames_dropped"].as_u64().unwrap(),
        total_frames
    );
    assert_eq!(
        removed, paused,
        "no-op steps removed vs frames the generator paused"
    );
    let v = common::run(&["validate", ds.to_str().unwrap()]);
    assert!(
        v.status.success(),
        "{}{}",
        String::from_utf8_lossy(&v.stdout),
        stderr(&v)
    );
    // dataset.json has both cameras, the third view calibrated with its extrinsic
    let meta: serde_json::Value =
        serde_json::from_reader(File::open(ds.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(meta["cameras"][0]["name"], "third_view");
    assert_eq!(meta["cameras"][1]["name"], "wrist");
    assert!(meta["cameras"][0]["calibration"]["base_from_camera"].is_object());
}

const TWO_CAMERA_PROFILE: &str = r#"
name = "two-cameras"
[[cameras]]
name = "third_view"
role = "third_view"
topic = "/cam/image/compressed"
[[cameras]]
name = "wrist"
role = "wrist"
topic = "/wrist/image_raw"
[ee_pose]
topic = "/ee_pose"
[task]
text = "poke the lion"
"#;

/// A JPEG that differs per frame.
fn frame_jpeg(k: usize) -> Vec<u8> {
    let img = image::RgbImage::from_fn(8, 6, |x, y| image::Rgb([k as u8, x as u8 * 9, y as u8]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

#[test]
fn images_stream_in_whatever_order_the_file_holds_them() {
    // The episode is planned from the small streams and its images are read in a second pass
    // (docs/convert.md, "Memory"): here the raw wrist frames sit after everything else in the
    // file, and come at 2x the third-view rate, so steps wait for images written much later.
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("ep.mcap");
    let mut w = McapRecorder::new(File::create(&rec).unwrap(), &RecorderOptions::new()).unwrap();
    let frames = 300usize;
    let mut wrist = Vec::new();
    for k in 0..frames {
        let t = T0 + k as i64 * FRAME_NS;
        let pose = |t: i64| PoseStamped {
            header: header(t, "base"),
            pose: RawPose {
                position: [(t - T0) as f64 * 1e-10, 0.0, 0.3],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
        };
        w.write("/ee_pose", t as u64, &pose(t)).unwrap();
        w.write(
            "/ee_pose",
            (t + FRAME_NS / 2) as u64,
            &pose(t + FRAME_NS / 2),
        )
        .unwrap();
        let jpeg = CompressedImage {
            header: header(t, "cam"),
            format: "jpeg".into(),
            data: frame_jpeg(k).into(),
        };
        w.write("/cam/image/compressed", t as u64, &jpeg).unwrap();
        for half in 0..2 {
            let tw = t + half * FRAME_NS / 2 + 1_000;
            wrist.push((tw, 2 * k as u32 + half as u32));
        }
    }
    for (tw, n) in &wrist {
        // 4x2 rgb8 rows padded to 16 bytes; the red channel carries the frame number (mod 256)
        // and the green one its high byte.
        let mut data = vec![0u8; 16 * 2];
        for y in 0..2 {
            for x in 0..4 {
                let i = y * 16 + x * 3;
                data[i] = (*n % 256) as u8;
                data[i + 1] = (*n / 256) as u8;
            }
        }
        let img = tracekit_convert::messages::Image {
            header: header(*tw, "wrist"),
            width: 4,
            height: 2,
            encoding: "rgb8".into(),
            is_bigendian: false,
            step: 16,
            data,
        };
        w.write("/wrist/image_raw", *tw as u64, &img).unwrap();
    }
    w.finish().unwrap();

    let profile = tracekit_convert::Profile::from_toml(TWO_CAMERA_PROFILE, &rec).unwrap();
    let out = tmp.path().join("ds");
    let options = tracekit_convert::ConvertOptions::new()
        .profile(profile)
        .keep_noops(true);
    let summary = tracekit_convert::convert(&[rec], &out, &options).unwrap();
    assert_eq!(summary.steps_written, frames as u64, "{summary:?}");
    let r = tracekit_schema::DatasetReader::open(&out).unwrap();
    let steps = r
        .read_steps(0, &tracekit_schema::StepProjection::all())
        .unwrap();
    assert_eq!(steps.len(), frames);
    for (k, s) in steps.iter().enumerate() {
        assert_eq!(s.time_ns, T0 + k as i64 * FRAME_NS);
        assert_eq!(s.images[0].bytes, frame_jpeg(k), "third view of step {k}");
        let png = image::load_from_memory(&s.images[1].bytes)
            .unwrap()
            .to_rgb8();
        assert_eq!((png.width(), png.height()), (4, 2));
        let n = 2 * k as u32; // the wrist frame 1 us after the third-view frame is nearest
        assert_eq!(
            png.get_pixel(3, 1).0,
            [(n % 256) as u8, (n / 256) as u8, 0],
            "wrist of step {k}"
        );
    }
}

#[test]
fn frames_kept_from_the_first_read_give_the_bytes_of_a_second_read() {
    // Two compressed cameras, the wrist's frames stored after everything else and at 2x the
    // third-view rate (so most are not used): the first pass's copy of the frames (the
    // default) and a second read of the recording must write the same dataset.
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("ep.mcap");
    let mut w = McapRecorder::new(File::create(&rec).unwrap(), &RecorderOptions::new()).unwrap();
    let frames = 200usize;
    for k in 0..frames {
        let t = T0 + k as i64 * FRAME_NS;
        let pose = PoseStamped {
            header: header(t, "base"),
            pose: RawPose {
                position: [k as f64 * 1e-3, 0.0, 0.3],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
        };
        w.write("/ee_pose", t as u64, &pose).unwrap();
        let jpeg = CompressedImage {
            header: header(t, "cam"),
            format: "jpeg".into(),
            data: frame_jpeg(k).into(),
        };
        w.write("/cam/image/compressed", t as u64, &jpeg).unwrap();
    }
    for n in 0..2 * frames {
        let tw = T0 + n as i64 * FRAME_NS / 2 + 1_000;
        let jpeg = CompressedImage {
            header: header(tw, "wrist"),
            format: "jpeg".into(),
            data: frame_jpeg(1000 + n).into(),
        };
        w.write("/wrist/image/compressed", tw as u64, &jpeg)
            .unwrap();
    }
    w.finish().unwrap();
    let toml = TWO_CAMERA_PROFILE.replace("/wrist/image_raw", "/wrist/image/compressed");
    let profile = tracekit_convert::Profile::from_toml(&toml, &rec).unwrap();
    let part = |spill: bool| {
        let out = tmp.path().join(format!("ds-{spill}"));
        let options = tracekit_convert::ConvertOptions::new()
            .profile(profile.clone())
            .spill(spill);
        let summary =
            tracekit_convert::convert(std::slice::from_ref(&rec), &out, &options).unwrap();
        assert_eq!(summary.steps_written, frames as u64, "{summary:?}");
        let r = tracekit_schema::DatasetReader::open(&out).unwrap();
        let steps = r
            .read_steps(0, &tracekit_schema::StepProjection::all())
            .unwrap();
        for (k, s) in steps.iter().enumerate() {
            assert_eq!(s.images[0].bytes, frame_jpeg(k), "third view of step {k}");
            assert_eq!(
                s.images[1].bytes,
                frame_jpeg(1000 + 2 * k),
                "wrist of step {k}"
            );
        }
        std::fs::read(out.join("steps/part-00000.parquet")).unwrap()
    };
    assert!(part(true) == part(false), "the steps differ");
}

/// A recording whose second read (the images, see docs/convert.md "Memory") stops after
/// `keep` messages, as if the file had changed between the two reads.
struct Shrinking {
    inner: McapRecording,
    reads: usize,
    keep: usize,
}

impl Recording for Shrinking {
    fn path(&self) -> &Path {
        self.inner.path()
    }
    fn topics(&mut self) -> tracekit_convert::Result<Vec<tracekit_convert::messages::TopicInfo>> {
        self.inner.topics()
    }
    fn messages<'a>(
        &'a mut self,
        topics: &[String],
    ) -> tracekit_convert::Result<tracekit_convert::messages::MessageIter<'a>> {
        self.reads += 1;
        let all = self.inner.messages(topics)?;
        Ok(if self.reads == 1 {
            all
        } else {
            Box::new(all.take(self.keep))
        })
    }
}

/// Opens `*.shrinking.mcap` files as [`Shrinking`] recordings.
struct ShrinkingReader {
    keep: usize,
}

impl tracekit_convert::Reader for ShrinkingReader {
    fn name(&self) -> &'static str {
        "shrinking"
    }
    fn accepts(&self, path: &Path) -> bool {
        path.to_string_lossy().ends_with(".shrinking.mcap")
    }
    fn open(
        &self,
        path: &Path,
        _profile: Option<&tracekit_convert::Profile>,
    ) -> tracekit_convert::Result<tracekit_convert::Source> {
        Ok(tracekit_convert::Source::Recording(Box::new(Shrinking {
            inner: McapRecording::open(path)?,
            reads: 0,
            keep: self.keep,
        })))
    }
}

#[test]
fn a_recording_that_changes_between_its_two_reads_fails_cleanly() {
    use tracekit_convert::{ConvertOptions, convert};
    let tmp = tempfile::tempdir().unwrap();
    let good = tmp.path().join("a.mcap");
    write_recording(&good, Fault::default());
    let profile = tracekit_convert::Profile::from_toml(ONE_CAMERA_PROFILE, &good).unwrap();
    let options = |keep| {
        ConvertOptions::new()
            .profile(profile.clone())
            .part_size_bytes(1) // one part per episode
            .reader(std::sync::Arc::new(ShrinkingReader { keep }))
            // the second pass reads the recording again (not the first pass's copy of its frames)
            .spill(false)
    };

    // Short: nothing of it was written yet, so it is one failed input among good ones.
    let short = tmp.path().join("b.shrinking.mcap");
    write_recording(&short, Fault::default());
    let later = tmp.path().join("c.mcap");
    write_recording(&later, Fault::default());
    let out = tmp.path().join("ds");
    let summary = convert(&[good.clone(), short, later], &out, &options(3)).unwrap();
    assert_eq!(summary.episodes_written, 2, "{summary:?}");
    assert_eq!(summary.failures.len(), 1);
    assert!(
        summary.failures[0]
            .error
            .contains("the recording changed while it was converted"),
        "{:?}",
        summary.failures
    );
    assert!(validate_clean(&out));

    // Long: 4096 of its steps were already a row group in the open part when it failed, so
    // the part goes and the run stops; the dataset keeps the closed parts.
    let long = tmp.path().join("d.shrinking.mcap");
    write_recording(
        &long,
        Fault {
            frames: Some(4200),
            ..Fault::default()
        },
    );
    let out = tmp.path().join("ds2");
    let err = convert(&[good.clone(), long.clone()], &out, &options(4150)).unwrap_err();
    let message = err.to_string();
    assert!(
        message.contains("d.shrinking.mcap")
            && message.contains("the recording changed")
            && message.contains("run the same command again to resume"),
        "{message}"
    );
    let r = tracekit_schema::DatasetReader::open(&out).unwrap();
    let sources: Vec<&str> = r.episodes().iter().map(|e| e.source.as_str()).collect();
    assert_eq!(sources.len(), 1);
    assert!(sources[0].ends_with("a.mcap"), "{sources:?}");
    assert!(validate_clean(&out));
    let leftovers: Vec<_> = std::fs::read_dir(out.join("steps"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Resuming with the recording as it now reads converts it.
    let fixed = ConvertOptions::new().profile(profile).part_size_bytes(1);
    let renamed = tmp.path().join("d.mcap");
    std::fs::rename(&long, &renamed).unwrap();
    let summary = convert(&[good, renamed], &out, &fixed).unwrap();
    assert_eq!((summary.skipped_existing, summary.episodes_written), (1, 1));
    assert!(validate_clean(&out));
}

fn validate_clean(dir: &Path) -> bool {
    use tracekit_schema::validate::{ValidateOptions, validate};
    let report = validate(dir, &ValidateOptions::new());
    report.is_clean()
}
