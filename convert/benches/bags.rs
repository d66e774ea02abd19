//! Bag conversion throughput beside a plain-Python reference, and the bridge's messages/s.
//!
//! `cargo bench -p tracekit-convert --bench bags` writes a synthetic ROS 1 teleop bag (two
//! JPEG cameras at 30 Hz, end-effector pose and gripper at 100 Hz, TF, task, outcome), then:
//! 1. converts it with the conversion core (`tracekit convert`'s code path) in a child process,
//!    and with `scripts/reference_convert_bag.py` (rosbags + pyarrow), reporting frames/s,
//!    input MB/s and peak RSS of each, and the ratio;
//! 2. reads every message of the bag and of `pr2_joint_states_indexed.bag` through the pyo3
//!    bridge and with rosbags in plain Python, reporting messages/s of each.
//!
//! `BENCH_SECONDS` sets the bag's length (default 60 s of recording).
#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use tracekit_convert::BagRecording;
use tracekit_convert::messages::*;
use tracekit_convert::{ConvertOptions, convert};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn venv_python() -> PathBuf {
    repo().join(".venv/bin/python")
}

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map(|kb| kb / 1024.0)
        .unwrap_or(f64::NAN)
}

fn jpeg(seed: u32) -> Vec<u8> {
    let img = image::RgbImage::from_fn(320, 240, |x, y| {
        let v = (x * 7 + y * 13 + seed * 31) % 251;
        image::Rgb([
            v as u8,
            ((x + seed) % 256) as u8,
            ((y * 3 + seed) % 256) as u8,
        ])
    });
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 85)
        .encode_image(&img)
        .unwrap();
    out
}

fn header(t: i64, frame: &str) -> Header {
    Header {
        stamp_ns: t,
        frame_id: frame.into(),
    }
}

fn camera_info(t: i64, frame: &str) -> Message {
    Message::CameraInfo(CameraInfo {
        header: header(t, frame),
        width: 320,
        height: 240,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [250.0, 0.0, 159.5, 0.0, 250.0, 119.5, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            250.0, 0.0, 159.5, 0.0, 0.0, 250.0, 119.5, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    })
}

/// A teleop recording in the synthetic layout (see the contracts of the synthetic recorder).
fn synthetic_messages(seconds: f64) -> Vec<TimedMessage> {
    let t0 = 1_700_000_000_000_000_000i64;
    let images: Vec<Vec<u8>> = (0..30).map(jpeg).collect();
    let mut out = Vec::new();
    let mut push = |topic: &str, t: i64, message: Message| {
        out.push(TimedMessage {
            topic: topic.into(),
            log_time_ns: t,
            message,
        })
    };
    push(
        "/task",
        t0,
        Message::String(StdString {
            data: "put the hippo in the red box".into(),
        }),
    );
    push(
        "/tf_static",
        t0,
        Message::TfMessage(TfMessage {
            transforms: vec![TransformStamped {
                header: header(t0, "base"),
                child_frame_id: "third_view_optical".into(),
                transform: RawPose {
                    position: [0.9, 0.0, 0.7],
                    orientation: [0.6532815, -0.6532815, 0.2705981, -0.2705981],
                },
            }],
        }),
    );
    let frames = (seconds * 30.0) as i64;
    let poses = (seconds * 100.0) as i64;
    for i in 0..poses {
        let t = t0 + 5_000_000 + i * 10_000_000;
        let s = i as f64 / 100.0;
        let yaw = 0.3 * (0.5 * s).sin();
        push(
            "/ee_pose",
            t,
            Message::PoseStamped(PoseStamped {
                header: header(t, "base"),
                pose: RawPose {
                    position: [
                        0.4 + 0.1 * (0.7 * s).sin(),
                        0.1 * (0.3 * s).cos(),
                        0.2 + 0.05 * s.sin(),
                    ],
                    orientation: [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()],
                },
            }),
        );
        push(
            "/gripper/joint_states",
            t + 1,
            Message::JointState(JointState {
                header: header(t + 1, "base"),
                name: vec!["gripper_finger_joint".into()],
                position: vec![0.02 + 0.02 * (0.4 * s).sin()],
                velocity: vec![0.0],
                effort: vec![0.0],
            }),
        );
    }
    for i in 0..frames {
        let t = t0 + 20_000_000 + i * 33_333_333;
        for (cam, frame) in [
            ("third_view", "third_view_optical"),
            ("wrist", "wrist_optical"),
        ] {
            push(
                &format!("/camera/{cam}/image/compressed"),
                t,
                Message::CompressedImage(CompressedImage {
                    header: header(t, frame),
                    format: "jpeg".into(),
                    data: images[(i % 30) as usize].clone().into(),
                }),
            );
            if i % 30 == 0 {
                push(
                    &format!("/camera/{cam}/camera_info"),
                    t,
                    camera_info(t, frame),
                );
            }
        }
    }
    let end = t0 + (seconds * 1e9) as i64;
    push(
        "/episode/outcome",
        end,
        Message::String(StdString {
            data: "success".into(),
        }),
    );
    out.sort_by_key(|m| m.log_time_ns);
    out
}

/// The same recording as a ROS 2 MCAP file (the native reader's twin).
fn write_mcap(path: &Path, messages: &[TimedMessage]) {
    use tracekit_convert::{McapRecorder, RecorderOptions};
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut rec = McapRecorder::new(file, &RecorderOptions::new().compression(None)).unwrap();
    for m in messages {
        let t = m.log_time_ns as u64;
        match &m.message {
            Message::CompressedImage(x) => rec.write(&m.topic, t, x),
            Message::CameraInfo(x) => rec.write(&m.topic, t, x),
            Message::PoseStamped(x) => rec.write(&m.topic, t, x),
            Message::JointState(x) => rec.write(&m.topic, t, x),
            Message::TfMessage(x) => rec.write(&m.topic, t, x),
            Message::String(x) => rec.write(&m.topic, t, x),
            other => panic!("not in the synthetic layout: {other:?}"),
        }
        .unwrap();
    }
    rec.finish().unwrap();
}

/// Child mode: convert `bag` into `out` twice and print frames, seconds (the second run, with
/// the embedded interpreter up and rosbags imported), seconds_cold (the first), peak RSS.
fn child_convert(bag: &Path, out: &Path) {
    let options = ConvertOptions::new();
    let start = Instant::now();
    convert(&[bag.to_path_buf()], &out.join("cold"), &options).unwrap();
    let cold = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let summary = convert(&[bag.to_path_buf()], &out.join("warm"), &options).unwrap();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{{\"frames\": {}, \"steps\": {}, \"seconds\": {secs}, \"seconds_cold\": {cold}, \"peak_rss_mib\": {}}}",
        summary.frames_read,
        summary.steps_written,
        peak_rss_mib()
    );
}

/// Runs `command`, which must succeed, and returns what it printed.
fn stdout_of(command: &mut Command) -> String {
    let out = command.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn json_field(line: &str, key: &str) -> f64 {
    let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
    v[key].as_f64().unwrap()
}

fn python_read_rate(bag: &Path) -> (f64, f64) {
    let code = r#"
import sys, time
from pathlib import Path
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Reader
from rosbags.typesys import Stores, get_typestore
ts = get_typestore(Stores.ROS1_NOETIC)
start = time.perf_counter()
n = 0
try:
    with AnyReader([Path(sys.argv[1])]) as r:
        for c, t, raw in r.messages():
            r.deserialize(raw, c.msgtype)
            n += 1
except Exception:
    # Old-style definitions (roslib/Header): the low-level reader with the noetic store.
    n = 0
    start = time.perf_counter()
    with Reader(sys.argv[1]) as r:
        for c, t, raw in r.messages():
            ts.deserialize_ros1(raw, c.msgtype)
            n += 1
print(n, time.perf_counter() - start)
"#;
    let out = Command::new(venv_python())
        .arg("-c")
        .arg(code)
        .arg(bag)
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    let mut it = s.split_whitespace();
    let n: f64 = it.next().unwrap().parse().unwrap();
    let secs: f64 = it.next().unwrap().parse().unwrap();
    (n, secs)
}

fn bridge_read_rate(bag: &Path) -> (f64, f64) {
    let start = Instant::now();
    let mut rec = BagRecording::open(bag).unwrap();
    let topics: Vec<String> = rec
        .topics()
        .unwrap()
        .into_iter()
        .filter(|t| t.kind().is_some())
        .map(|t| t.topic)
        .collect();
    let n = rec.messages(&topics).unwrap().filter(|m| m.is_ok()).count();
    (n as f64, start.elapsed().as_secs_f64())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--child-convert") {
        child_convert(Path::new(&args[i + 1]), Path::new(&args[i + 2]));
        return;
    }
    let seconds: f64 = std::env::var("BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(60.0);
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("teleop.bag");
    let messages = synthetic_messages(seconds);
    tracekit_convert::write_ros1_bag(&bag, &messages).unwrap();
    let mcap = dir.path().join("teleop.mcap");
    write_mcap(&mcap, &messages);
    let bag_mb = std::fs::metadata(&bag).unwrap().len() as f64 / 1e6;
    println!(
        "bags bench: synthetic ROS 1 bag, {seconds} s, {} messages, {bag_mb:.1} MB",
        messages.len()
    );
    drop(messages);

    // 1. Conversion, each in its own process for a clean peak RSS.
    let exe = std::env::current_exe().unwrap();
    let rust = stdout_of(
        Command::new(&exe)
            .arg("--child-convert")
            .arg(&bag)
            .arg(dir.path().join("ds")),
    );
    let native = stdout_of(
        Command::new(&exe)
            .arg("--child-convert")
            .arg(&mcap)
            .arg(dir.path().join("ds-mcap")),
    );
    let py = stdout_of(
        Command::new(venv_python())
            .arg(repo().join("scripts/reference_convert_bag.py"))
            .arg(&bag)
            .arg(dir.path().join("reference.parquet")),
    );
    let (rf, rs, rc, rm) = (
        json_field(&rust, "frames"),
        json_field(&rust, "seconds"),
        json_field(&rust, "seconds_cold"),
        json_field(&rust, "peak_rss_mib"),
    );
    let (pf, ps, pc, pm) = (
        json_field(&py, "frames"),
        json_field(&py, "seconds"),
        json_field(&py, "seconds_cold"),
        json_field(&py, "peak_rss_mib"),
    );
    println!(
        "convert  tracekit (bridge + core): {rf:.0} frames in {rs:.2} s = {:.0} frames/s, {:.1} MB/s, peak RSS {rm:.0} MiB; cold (interpreter start, imports): {rc:.2} s",
        rf / rs,
        bag_mb / rs
    );
    println!(
        "convert  python rosbags + pyarrow:  {pf:.0} frames in {ps:.2} s = {:.0} frames/s, {:.1} MB/s, peak RSS {pm:.0} MiB; cold (imports): {pc:.2} s",
        pf / ps,
        bag_mb / ps
    );
    let (mf, ms, mm) = (
        json_field(&native, "frames"),
        json_field(&native, "seconds"),
        json_field(&native, "peak_rss_mib"),
    );
    println!(
        "convert  (same recording as MCAP, native reader): {mf:.0} frames in {ms:.2} s = {:.0} frames/s, peak RSS {mm:.0} MiB",
        mf / ms
    );
    println!(
        "convert  ratio tracekit/python: {:.2}x frames/s ({:.2}x cold), {:.2}x peak RSS",
        (rf / rs) / (pf / ps),
        pc / rc,
        rm / pm
    );

    // 2. The bridge alone: every decodable message, vs rosbags in plain Python.
    let pr2 = repo().join("../shared/data/ros1/pr2_joint_states_indexed.bag");
    for (name, path) in [("synthetic", bag.clone()), ("pr2 joint_states", pr2)] {
        if !path.exists() {
            continue;
        }
        let (bn, bs) = bridge_read_rate(&path);
        let (pn, ps) = python_read_rate(&path);
        println!(
            "bridge   {name}: pyo3 {bn:.0} msgs in {bs:.3} s = {:.0} msg/s; plain python {pn:.0} msgs in {ps:.3} s = {:.0} msg/s; ratio {:.2}",
            bn / bs,
            pn / ps,
            (bn / bs) / (pn / ps)
        );
    }
}
