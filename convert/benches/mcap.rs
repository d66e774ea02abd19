//! Throughput of MCAP conversion (frames/s, input MB/s, peak RSS) beside the Python reference
//! (`scripts/reference_convert_mcap.py`: mcap + rosbags + numpy + pyarrow) on the same files.
//!
//! `cargo bench -p tracekit-convert --bench mcap` writes synthetic-layout recordings (two
//! 320x240 JPEG cameras at 30 Hz, pose at 100 Hz, gripper at 50 Hz) into a temporary folder,
//! converts them in a child process (so each run's peak RSS is its own) and runs the reference
//! on the same files. Sets of short, long and very long recordings (300, 1200 and 4800 frames
//! by default) show that memory does not depend on recording length.
//! Environment: `TRACEKIT_BENCH_FRAMES` (frames per set, default 2400).

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use tracekit_convert::messages::{
    CameraInfo, CompressedImage, Header, JointState, PoseStamped, RawPose, StdString, TfMessage,
    TransformStamped,
};
use tracekit_convert::{ConvertOptions, convert};
use tracekit_convert::{McapRecorder, RecorderOptions};

const FRAME_NS: i64 = 33_333_333;
const POSE_NS: i64 = 10_000_000;
const GRIPPER_NS: i64 = 20_000_000;

fn jpegs(seed: u32, n: usize) -> Vec<Vec<u8>> {
    (0..n)
        .map(|k| {
            let img = image::RgbImage::from_fn(320, 240, |x, y| {
                let v = (x * 7 + y * 13 + k as u32 * 31 + seed).wrapping_mul(2_654_435_761) >> 24;
                image::Rgb([(x / 2) as u8, (y + k as u32) as u8, v as u8])
            });
            let mut out = std::io::Cursor::new(Vec::new());
            img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
            out.into_inner()
        })
        .collect()
}

fn header(t: i64, frame: &str) -> Header {
    Header {
        stamp_ns: t,
        frame_id: frame.into(),
    }
}

fn write_recording(path: &Path, frames: usize, third: &[Vec<u8>], wrist: &[Vec<u8>]) {
    let mut rec = McapRecorder::new(File::create(path).unwrap(), &RecorderOptions::new()).unwrap();
    let t0: i64 = 1_700_000_000_000_000_000;
    let end = t0 + (frames as i64 - 1) * FRAME_NS;
    rec.write(
        "/task",
        t0 as u64,
        &StdString {
            data: "put the tomato in the red box".into(),
        },
    )
    .unwrap();
    rec.write(
        "/tf_static",
        t0 as u64,
        &TfMessage {
            transforms: vec![TransformStamped {
                header: header(t0, "base"),
                child_frame_id: "third_view_optical".into(),
                transform: RawPose {
                    position: [0.5, -0.6, 0.6],
                    orientation: [0.9, 0.0, 0.0, 0.436],
                },
            }],
        },
    )
    .unwrap();
    // Merge the three clocks in time order.
    let (mut tf, mut tp, mut tg) = (t0, t0, t0);
    let mut k = 0usize;
    while tf <= end || tp <= end || tg <= end {
        let next = tf.min(tp).min(tg);
        if next == tp && tp <= end {
            let s = (tp - t0) as f64 * 1e-9;
            let (half_sin, half_cos) = ((0.2 * s).sin() * 0.1, 1.0);
            let n = (half_sin * half_sin + half_cos * half_cos).sqrt();
            rec.write(
                "/ee_pose",
                tp as u64,
                &PoseStamped {
                    header: header(tp, "base"),
                    pose: RawPose {
                        position: [0.4 + 0.1 * (0.5 * s).sin(), 0.1 * (0.3 * s).cos(), 0.2],
                        orientation: [half_sin / n, 0.0, 0.0, half_cos / n],
                    },
                },
            )
            .unwrap();
            tp += POSE_NS;
        } else if next == tg && tg <= end {
            let s = (tg - t0) as f64 * 1e-9;
            rec.write(
                "/gripper/joint_states",
                tg as u64,
                &JointState {
                    header: header(tg, ""),
                    name: vec!["gripper_finger_joint".into()],
                    position: vec![0.02 + 0.02 * (0.4 * s).sin()],
                    velocity: vec![],
                    effort: vec![],
                },
            )
            .unwrap();
            tg += GRIPPER_NS;
        } else if tf <= end {
            for (cam, imgs) in [("third_view", third), ("wrist", wrist)] {
                rec.write(
                    &format!("/camera/{cam}/image/compressed"),
                    tf as u64,
                    &CompressedImage {
                        header: header(tf, &format!("{cam}_optical")),
                        format: "jpeg".into(),
                        data: imgs[k % imgs.len()].clone().into(),
                    },
                )
                .unwrap();
                rec.write(
                    &format!("/camera/{cam}/camera_info"),
                    tf as u64,
                    &CameraInfo {
                        header: header(tf, &format!("{cam}_optical")),
                        width: 320,
                        height: 240,
                        distortion_model: "plumb_bob".into(),
                        d: vec![0.0; 5],
                        k: [300.0, 0.0, 160.0, 0.0, 300.0, 120.0, 0.0, 0.0, 1.0],
                        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                        p: [
                            300.0, 0.0, 160.0, 0.0, 0.0, 300.0, 120.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                        ],
                    },
                )
                .unwrap();
            }
            tf += FRAME_NS;
            k += 1;
        } else {
            break;
        }
    }
    rec.write(
        "/episode/outcome",
        end as u64,
        &StdString {
            data: "success".into(),
        },
    )
    .unwrap();
    rec.finish().unwrap();
}

fn peak_rss_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

/// Child mode: convert and print `seconds frames steps peak_kb`.
fn child(out: &Path, inputs: &[PathBuf]) {
    let start = Instant::now();
    let s = convert(inputs, out, &ConvertOptions::new().keep_noops(true)).unwrap();
    println!(
        "{} {} {} {}",
        start.elapsed().as_secs_f64(),
        s.frames_read,
        s.steps_written,
        peak_rss_kb()
    );
}

struct Run {
    seconds: f64,
    frames: u64,
    peak_kb: u64,
}

fn rust_run(dir: &Path, inputs: &[PathBuf]) -> Run {
    let out = dir.join(format!("ds-{}", inputs.len()));
    let output = Command::new(std::env::current_exe().unwrap())
        .env("TRACEKIT_BENCH_CHILD", out.display().to_string())
        .args(inputs)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let text = String::from_utf8_lossy(&output.stdout);
    let v: Vec<f64> = text
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .collect();
    Run {
        seconds: v[0],
        frames: v[1] as u64,
        peak_kb: v[3] as u64,
    }
}

fn python_run(dir: &Path, inputs: &[PathBuf]) -> Option<Run> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let py = root.join(".venv/bin/python");
    let script = root.join("scripts/reference_convert_mcap.py");
    let out = dir.join(format!("ref-{}", inputs.len()));
    let output = Command::new(py)
        .arg(script)
        .arg(&out)
        .args(inputs)
        .output()
        .ok()?;
    if !output.status.success() {
        println!(
            "python reference failed: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        return None;
    }
    let v: serde_json::Value = serde_json::from_slice(&output.stdout).ok()?;
    Some(Run {
        seconds: v["seconds"].as_f64()?,
        frames: v["frames"].as_u64()?,
        peak_kb: v["peak_rss_kb"].as_u64()?,
    })
}

fn main() {
    if let Ok(out) = std::env::var("TRACEKIT_BENCH_CHILD") {
        let inputs: Vec<PathBuf> = std::env::args().skip(1).map(PathBuf::from).collect();
        child(Path::new(&out), &inputs);
        return;
    }
    let total: usize = std::env::var("TRACEKIT_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2400);
    let tmp = tempfile::tempdir().unwrap();
    let third = jpegs(1, 16);
    let wrist = jpegs(2, 16);
    println!(
        "MCAP conversion, {total} third-view frames per set, 320x240 JPEG ({} KB) x 2 cameras, threads: {}",
        third[0].len() / 1024,
        rayon::current_num_threads()
    );
    println!(
        "{:<32} {:>9} {:>10} {:>9} {:>10} | {:>9} {:>9} {:>10} | {:>6}",
        "set", "MB in", "rust s", "frames/s", "peak MB", "py s", "frames/s", "peak MB", "ratio"
    );
    for (files, frames, label) in [
        (8usize, total / 8, "8 short recordings"),
        (2, total / 2, "2 long recordings"),
        (1, 2 * total, "1 very long recording"),
    ] {
        let set = tmp.path().join(format!("set-{files}"));
        std::fs::create_dir_all(&set).unwrap();
        let inputs: Vec<PathBuf> = (0..files)
            .map(|i| {
                let p = set.join(format!("episode_{i:04}.mcap"));
                write_recording(&p, frames, &third, &wrist);
                p
            })
            .collect();
        let bytes: u64 = inputs
            .iter()
            .map(|p| std::fs::metadata(p).unwrap().len())
            .sum();
        let mb = bytes as f64 / 1e6;
        let r = rust_run(tmp.path(), &inputs);
        let p = python_run(tmp.path(), &inputs);
        let label = format!("{label} ({frames} fr)");
        match p {
            Some(p) => println!(
                "{:<32} {:>9.1} {:>10.2} {:>9.0} {:>10.1} | {:>9.2} {:>9.0} {:>10.1} | {:>5.1}x",
                label,
                mb,
                r.seconds,
                r.frames as f64 / r.seconds,
                r.peak_kb as f64 / 1024.0,
                p.seconds,
                p.frames as f64 / p.seconds,
                p.peak_kb as f64 / 1024.0,
                p.seconds / r.seconds
            ),
            None => println!(
                "{:<32} {:>9.1} {:>10.2} {:>9.0} {:>10.1} | (no python reference)",
                label,
                mb,
                r.seconds,
                r.frames as f64 / r.seconds,
                r.peak_kb as f64 / 1024.0
            ),
        }
        println!("{:<32} rust {:.1} MB/s in", "", mb / r.seconds);
    }
}
