//! Tests: `--format lerobot` exports (images; AV1 and H.264 video in yuv444p, AV1 in yuv420p)
//! loaded by the real `lerobot` 0.7.1 through scripts/check_lerobot.py, in `.venv-lerobot`
//! (`bash scripts/setup.sh --lerobot`); skipped, saying so, when that venv is missing.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common;

fn lerobot_python() -> Option<PathBuf> {
    let py = common::repo().join(".venv-lerobot/bin/python");
    py.exists().then_some(py)
}

fn ok(args: &[&str]) {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A small synthetic, annotated and split dataset (two cameras).
fn dataset(root: &Path) -> PathBuf {
    let rec = root.join("rec");
    let data = root.join("dataset");
    ok(&[
        "synth",
        "--out",
        s(&rec),
        "--episodes",
        "4",
        "--tasks",
        "2",
        "--seed",
        "3",
        "--size",
        "320x240",
    ]);
    ok(&["convert", s(&rec), "--out", s(&data)]);
    ok(&["annotate", s(&data), "--method", "projection"]);
    ok(&["split", s(&data), "--unseen", "1", "--val-episodes", "0"]);
    data
}

/// LeRobot-typical quality (scripts/check_lerobot.py's default floor), which these 320x240
/// cameras reach in yuv444p (`--pix-fmt auto` below 640x480); a frame fetched one step off
/// scores far lower.
const MIN_PSNR: f64 = 35.0;

fn check(py: &Path, export: &Path, data: &Path, min_psnr: f64) -> serde_json::Value {
    let out = Command::new(py)
        .arg(common::repo().join("scripts/check_lerobot.py"))
        .args([export, data])
        .args(["--json", "--min-psnr", &min_psnr.to_string()])
        .env("HF_HUB_OFFLINE", "1")
        .output()
        .expect("check_lerobot.py runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| {
        panic!(
            "check_lerobot.py printed no summary ({e}):\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert!(out.status.success(), "{v:#}");
    v
}

#[test]
// Saying that it skipped is the point of the message.
#[allow(clippy::print_stderr)]
fn the_real_lerobot_loads_image_and_video_exports() {
    let Some(py) = lerobot_python() else {
        eprintln!(
            "SKIPPED lerobot::the_real_lerobot_loads_image_and_video_exports: .venv-lerobot is missing (run `bash scripts/setup.sh --lerobot`)"
        );
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let data = dataset(tmp.path());
    // The default settings: AV1 (libaom, since SVT-AV1 has no 4:4:4) and H.264 in yuv444p
    // for these cameras smaller than 640x480; and LeRobot's own yuv420p through SVT-AV1.
    for (name, extra, pix_fmt) in [
        ("images", &[][..], ""),
        ("av1", &["--video"][..], "yuv444p"),
        (
            "h264",
            &["--video", "--video-codec", "h264", "--crf", "20"][..],
            "yuv444p",
        ),
        (
            "av1-420",
            &["--video", "--pix-fmt", "yuv420p", "--crf", "20"][..],
            "yuv420p",
        ),
    ] {
        let out = tmp.path().join(name);
        let mut args = vec!["export", s(&data), "--out", s(&out), "--format", "lerobot"];
        args.extend_from_slice(extra);
        ok(&args);
        // yuv420p halves the chroma: at 320x240 its wrist view averages 34.5 dB even at
        // crf 20 (docs/export.md), so it is held to a lower floor.
        let floor = if pix_fmt == "yuv420p" { 32.0 } else { MIN_PSNR };
        let v = check(&py, &out, &data, floor);
        let frames = v["frames"].as_u64().unwrap();
        assert!(frames > 100, "{v:#}");
        assert_eq!(v["timestamps_exact"].as_u64(), Some(frames), "{v:#}");
        assert_eq!(v["problems"], serde_json::json!([]), "{v:#}");
        assert!(v["action_chunks"].as_u64().unwrap() >= 4, "{v:#}");
        if name == "images" {
            assert_eq!(v["images_equal"].as_u64(), Some(2 * frames), "{v:#}");
        } else {
            let codec = if name == "h264" { "h264" } else { "av1" };
            for cam in ["observation.images.third_view", "observation.images.wrist"] {
                assert_eq!(v["cameras"][cam], "video", "{v:#}");
                assert_eq!(v["video_codec"][cam], codec, "{v:#}");
                assert_eq!(v["video_pix_fmt"][cam], pix_fmt, "{v:#}");
                assert_eq!(v["stream_pix_fmt"][cam], pix_fmt, "{v:#}");
                assert!(v["psnr_db"][cam]["mean"].as_f64().unwrap() > floor, "{v:#}");
            }
        }
    }
}

#[test]
#[allow(clippy::print_stderr)]
fn hugging_face_datasets_decodes_the_native_steps_as_images() {
    let Some(py) = lerobot_python() else {
        eprintln!(
            "SKIPPED lerobot::hugging_face_datasets_decodes_the_native_steps_as_images: .venv-lerobot (which has `datasets`) is missing (run `bash scripts/setup.sh --lerobot`)"
        );
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    let data = tmp.path().join("dataset");
    ok(&[
        "synth",
        "--out",
        s(&rec),
        "--episodes",
        "2",
        "--tasks",
        "1",
        "--size",
        "64x48",
    ]);
    ok(&["convert", s(&rec), "--out", s(&data)]);
    let out = Command::new(py)
        .arg("-c")
        .arg(include_str!("py/hf_datasets_images.py"))
        .arg(&data)
        .arg(tmp.path().join("hf-cache"))
        .env("HF_DATASETS_OFFLINE", "1")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
