//! Tests: viewer. A small dataset with annotations is written with the schema crate's writer,
//! `tracekit view` logs it to an .rrd, and the file is read back with the Python Rerun SDK of
//! the same version (an independent decoder).

use std::path::Path;

use tracekit_schema::annotations::{
    AnnotationMeta, AnnotationsWriter, EpisodePoints, EpisodeQuality, EpisodeTraces,
};
use tracekit_schema::{
    Camera, CameraMeta, CameraRole, DatasetMeta, DatasetWriter, EncodedImage, Episode, Pose, Step,
    WriterOptions,
};

use crate::common;

const K: usize = 5;
const TASK_A: &str = "pick the cube";
const TASK_B: &str = "put the tomato in the grey bowl";
/// (task, frames) per episode.
const EPISODES: [(&str, usize); 4] = [(TASK_A, 12), (TASK_B, 15), (TASK_A, 9), (TASK_B, 20)];
/// Episodes annotation.json flags.
const FLAGGED: [i64; 2] = [1, 2];

fn jpeg(width: u32, height: u32, shade: u8) -> Vec<u8> {
    let img = image::RgbImage::from_fn(width, height, |x, y| {
        image::Rgb([shade, (x * 4) as u8, (y * 4) as u8])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

/// The annotated gripper pixel of a frame; `None` on every frame f with f % 7 == 3.
fn gripper_px(episode: i64, frame: i64) -> Option<[f32; 2]> {
    (frame % 7 != 3).then_some([
        10.0 + 2.0 * frame as f32 + episode as f32,
        20.0 + 0.5 * frame as f32,
    ])
}

/// The trace frames of step t of an episode of length T (docs/format.md).
fn trace_frames(t: i64, len: i64) -> Vec<i64> {
    (0..K as i64)
        .map(|k| t + k * (len - 1 - t) / (K as i64 - 1))
        .collect()
}

fn dataset(dir: &Path, annotate: bool) {
    let third = Camera::pinhole(64, 48, 60.0, 60.0, 31.5, 23.5).with_base_from_camera(
        Pose::from_xyz_xyzw([0.5, -0.6, 0.4], [0.0, 0.0, 0.0, 1.0]).unwrap(),
    );
    let cameras = vec![
        CameraMeta {
            name: "third_view".into(),
            role: CameraRole::ThirdView,
            width: 64,
            height: 48,
            encoding: "jpeg".into(),
            calibration: Some(third),
        },
        CameraMeta {
            name: "wrist".into(),
            role: CameraRole::Wrist,
            width: 32,
            height: 24,
            encoding: "jpeg".into(),
            calibration: None,
        },
    ];
    let meta = DatasetMeta::new(30.0, cameras);
    let mut writer = DatasetWriter::create(dir, meta, WriterOptions::new()).unwrap();
    for (e, (task, len)) in EPISODES.iter().enumerate() {
        let steps = (0..*len)
            .map(|f| Step {
                timestamp: f as f64 / 30.0,
                time_ns: 1_700_000_000_000_000_000
                    + (e as i64) * 10_000_000_000
                    + f as i64 * 33_333_333,
                images: vec![
                    EncodedImage {
                        bytes: jpeg(64, 48, (10 * f) as u8),
                        path: None,
                    },
                    EncodedImage {
                        bytes: jpeg(32, 24, (5 * f) as u8),
                        path: None,
                    },
                ],
                state: [
                    0.4 + 0.01 * f as f32,
                    0.0,
                    0.2,
                    0.0,
                    0.0,
                    0.0,
                    1.0,
                    (f % 2) as f32,
                ],
                action: [0.01, 0.0, 0.0, 0.0, 0.0, 0.0, ((f + 1) % 2) as f32],
                joints: None,
            })
            .collect();
        writer
            .write_episode(&Episode {
                task: task.to_string(),
                group: "kitchen".into(),
                success: e != 2,
                source: format!("episode_{e:04}"),
                start_time_ns: 0,
                steps,
            })
            .unwrap();
    }
    writer.finish().unwrap();
    if annotate {
        write_annotations(dir);
    }
}

fn write_annotations(dir: &Path) {
    let meta = AnnotationMeta::new("projection", K, "third_view", 64, 48);
    let mut writer = AnnotationsWriter::create(&dir.join("annotations"), meta).unwrap();
    for (e, (_, len)) in EPISODES.iter().enumerate() {
        let (e, len) = (e as i64, *len as i64);
        let point_px: Vec<Option<[f32; 2]>> = (0..len).map(|f| gripper_px(e, f)).collect();
        let points = EpisodePoints {
            episode_index: e,
            confidence: point_px
                .iter()
                .map(|p| if p.is_some() { 0.9 } else { 0.0 })
                .collect(),
            filled: (0..len).map(|f| f == 5).collect(),
            point_px,
        };
        let mut traces = EpisodeTraces {
            episode_index: e,
            k: K,
            ..EpisodeTraces::default()
        };
        for f in 0..len {
            for src in trace_frames(f, len) {
                let q = gripper_px(e, src);
                let p = q.unwrap_or([f32::NAN, f32::NAN]);
                traces.px.extend(p);
                traces.norm.extend([p[0] / 64.0, p[1] / 48.0]);
                traces.frames.push(src as i32);
                traces.valid.push(q.is_some());
            }
        }
        let mut quality = EpisodeQuality {
            episode_index: e,
            frames: len,
            valid: points.point_px.iter().filter(|p| p.is_some()).count() as i64,
            filled_frames: vec![5],
            ..EpisodeQuality::default()
        };
        if FLAGGED.contains(&e) {
            quality.jump_frames = vec![2, 8];
        }
        quality.set_flags(0.5);
        writer.write_episode(&points, &traces, quality).unwrap();
    }
    writer.finish().unwrap();
}

/// Per recording (sorted by name, i.e. by episode): entity -> temporal rows, and the trace / gripper points per frame.
const READ_RRD: &str = include_str!("py/read_rrd.py");

fn read_rrd(path: &Path) -> serde_json::Value {
    let out = common::python(READ_RRD, &[path]);
    serde_json::from_str(&out).unwrap()
}

fn view(args: &[&str]) -> std::process::Output {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn summary(out: &std::process::Output) -> serde_json::Value {
    serde_json::from_slice(&out.stdout).unwrap()
}

fn recording_names(rrd: &serde_json::Value) -> Vec<String> {
    rrd["recordings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap_or("").to_string())
        .collect()
}

#[test]
fn rrd_holds_episodes_images_and_traces() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds, true);
    let rrd = tmp.path().join("audit.rrd");
    let out = view(&[
        "view",
        ds.to_str().unwrap(),
        "--episodes",
        "0..4",
        "--save",
        rrd.to_str().unwrap(),
        "--json",
    ]);
    let s = summary(&out);
    assert_eq!(s["episodes"], serde_json::json!([0, 1, 2, 3]));
    let total: usize = EPISODES.iter().map(|(_, n)| n).sum();
    assert_eq!(s["frames"], total);
    assert_eq!(s["images"], 2 * total);
    assert_eq!(s["traces"], total);
    let rrd_bytes = s["rrd_bytes"].as_u64().unwrap();
    assert_eq!(rrd_bytes, std::fs::metadata(&rrd).unwrap().len());
    // No temporary file is left beside the output.
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");

    let read = read_rrd(&rrd);
    assert!(
        read["blueprints"].as_u64().unwrap() >= 1,
        "no blueprint in the file"
    );
    // The layout opens paused (PlayState 1) on frame_index, the time and selection panels
    // collapsed (PanelState 2), and places the 3-D eye above the scene it looks at.
    let layout = &read["layout"];
    assert_eq!(
        layout["time_panel.timeline"],
        serde_json::json!(["frame_index"]),
        "{layout}"
    );
    assert_eq!(
        layout["time_panel.play_state"],
        serde_json::json!([1]),
        "{layout}"
    );
    assert_eq!(
        layout["time_panel.state"],
        serde_json::json!([2]),
        "{layout}"
    );
    assert_eq!(
        layout["selection_panel.state"],
        serde_json::json!([2]),
        "{layout}"
    );
    let eye = &layout["EyeControls3D.position"][0];
    let target = &layout["EyeControls3D.look_target"][0];
    assert!(
        eye[2].as_f64().unwrap() > target[2].as_f64().unwrap(),
        "{layout}"
    );
    let recordings = read["recordings"].as_array().unwrap();
    assert_eq!(recordings.len(), EPISODES.len());
    for (e, rec) in recordings.iter().enumerate() {
        let (task, len) = EPISODES[e];
        let name = rec["name"].as_str().unwrap();
        assert!(
            name == format!("{e:04} {} · {task}", if e == 2 { "failed" } else { "ok" }),
            "{name}"
        );
        let rows = &rec["rows"];
        assert_eq!(
            rows["/world/third_view/image/rgb"], len,
            "episode {e}: {rows}"
        );
        assert_eq!(rows["/cameras/wrist/image"], len, "episode {e}");
        assert_eq!(rows["/world/third_view/image/trace"], len, "episode {e}");
        assert_eq!(rows["/state/position/ee_x"], len, "episode {e}");
        assert_eq!(rows["/action/d_x"], len, "episode {e}");
        assert_eq!(rows["/gripper/state"], len, "episode {e}");
        assert_eq!(rows["/gripper/command"], len, "episode {e}");
        assert_eq!(rows["/world/ee"], len, "episode {e}");
        let statics = &rec["static"];
        for entity in [
            "/episode",
            "/world/third_view",
            "/world/third_view/image",
            "/world/ee_path",
        ] {
            assert!(
                statics[entity].as_u64().is_some_and(|n| n >= 1),
                "episode {e}: no static {entity}: {statics}"
            );
        }
        for f in 0..len as i64 {
            // The trace: the valid points, shifted to Rerun's pixel space (+0.5), split at invalid ones.
            let mut strips: Vec<Vec<[f64; 2]>> = vec![];
            let mut current = vec![];
            let mut points = vec![];
            for src in trace_frames(f, len as i64) {
                match gripper_px(e as i64, src) {
                    Some(p) => {
                        let p = [p[0] as f64 + 0.5, p[1] as f64 + 0.5];
                        current.push(p);
                        points.push(p);
                    }
                    None if !current.is_empty() => strips.push(std::mem::take(&mut current)),
                    None => {}
                }
            }
            if !current.is_empty() {
                strips.push(current);
            }
            let logged: Vec<Vec<[f64; 2]>> =
                serde_json::from_value(rec["trace"][f.to_string()].clone()).unwrap();
            assert_eq!(logged, strips, "episode {e} frame {f}: trace strips");
            let logged_points: Vec<[f64; 2]> =
                serde_json::from_value(rec["trace_points"][f.to_string()].clone()).unwrap();
            assert_eq!(logged_points, points, "episode {e} frame {f}: trace points");
            let total: usize = logged.iter().map(Vec::len).sum();
            let expected_valid = trace_frames(f, len as i64)
                .iter()
                .filter(|&&src| gripper_px(e as i64, src).is_some())
                .count();
            assert_eq!(total, expected_valid);
            let gripper: Vec<[f64; 2]> =
                serde_json::from_value(rec["gripper"][f.to_string()].clone()).unwrap();
            let expected: Vec<[f64; 2]> = gripper_px(e as i64, f)
                .map(|p| vec![[p[0] as f64 + 0.5, p[1] as f64 + 0.5]])
                .unwrap_or_default();
            assert_eq!(gripper, expected, "episode {e} frame {f}: gripper point");
        }
        // Every step of an episode without invalid points has all K points in one strip.
        let full = (0..len as i64)
            .filter(|f| {
                rec["trace"][f.to_string()]
                    .as_array()
                    .is_some_and(|s| s.len() == 1 && s[0].as_array().unwrap().len() == K)
            })
            .count();
        assert!(full > 0, "episode {e}: no trace with K points in one strip");
    }
}

#[test]
fn selects_by_task_and_by_flag() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    dataset(&ds, true);
    let ds = ds.to_str().unwrap();
    let rrd = tmp.path().join("task.rrd");
    let out = view(&[
        "view",
        ds,
        "--task",
        TASK_B,
        "--save",
        rrd.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(summary(&out)["episodes"], serde_json::json!([1, 3]));
    let names = recording_names(&read_rrd(&rrd));
    assert_eq!(names.len(), 2);
    assert!(
        names[0].starts_with("0001 ok") && names[1].starts_with("0003 ok"),
        "{names:?}"
    );

    let flagged = tmp.path().join("flagged.rrd");
    let out = view(&[
        "view",
        ds,
        "--flagged",
        "--save",
        flagged.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(summary(&out)["episodes"], serde_json::json!(FLAGGED));
    assert_eq!(recording_names(&read_rrd(&flagged)).len(), FLAGGED.len());

    let both = tmp.path().join("both.rrd");
    let out = view(&[
        "view",
        ds,
        "--flagged",
        "--task",
        TASK_A,
        "--save",
        both.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(summary(&out)["episodes"], serde_json::json!([2]));

    // Unknown task: an error listing the tasks, and no file.
    let none = tmp.path().join("none.rrd");
    let out = common::run(&[
        "view",
        ds,
        "--task",
        "stack the cups",
        "--save",
        none.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("stack the cups") && err.contains(TASK_A),
        "{err}"
    );
    assert!(!none.exists());
}

#[test]
fn bad_input_is_an_error_without_output() {
    let tmp = tempfile::tempdir().unwrap();
    let plain = tmp.path().join("plain");
    dataset(&plain, false);
    let rrd = tmp.path().join("out.rrd");
    // --flagged needs annotations.
    let out = common::run(&[
        "view",
        plain.to_str().unwrap(),
        "--flagged",
        "--save",
        rrd.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    // The library says what is missing; the command adds what to do about it.
    assert!(
        err.contains("no annotations")
            && err.contains("run `tracekit annotate` first, or drop --flagged"),
        "{err}"
    );
    // Without annotations the episodes still show (images, plots), without traces.
    let out = view(&[
        "view",
        plain.to_str().unwrap(),
        "--episodes",
        "1",
        "--save",
        rrd.to_str().unwrap(),
        "--json",
    ]);
    let s = summary(&out);
    assert_eq!(s["traces"], 0);
    assert_eq!(s["images"], 2 * EPISODES[1].1);
    std::fs::remove_file(&rrd).unwrap();

    // A truncated annotation file: the error names it and nothing is written.
    let ds = tmp.path().join("ds");
    dataset(&ds, true);
    let traces = ds.join("annotations/traces.parquet");
    let bytes = std::fs::read(&traces).unwrap();
    std::fs::write(&traces, &bytes[..bytes.len() / 2]).unwrap();
    let out = common::run(&[
        "view",
        ds.to_str().unwrap(),
        "--save",
        rrd.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("traces.parquet"));
    assert!(!rrd.exists());
    let names: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert!(
        names.iter().all(|n| !n.to_string_lossy().ends_with(".tmp")),
        "{names:?}"
    );

    // An episode that does not exist.
    let out = common::run(&[
        "view",
        plain.to_str().unwrap(),
        "--episodes",
        "9",
        "--save",
        rrd.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no episode 9"));
}

// ---------------------------------------------------------------------------------------
// The audit in the real viewer: scripts/viewer_check.py opens an .rrd in Rerun's native
// viewer (Xvfb + Mesa's software Vulkan), takes the viewer's screenshot and checks it.

/// Third view of the screenshot fixture: a gradient (red grows with u, green with v, blue
/// per episode), shifted in green per frame, so the screenshot shows which episode and
/// frame the viewer opened on.
const SHOT_W: u32 = 160;
const SHOT_H: u32 = 120;
const SHOT_FRAMES: i64 = 6;
const SHOT_BLUE: [u8; 2] = [150, 60];

fn gradient(frame: i64, blue: u8) -> image::RgbImage {
    image::RgbImage::from_fn(SHOT_W, SHOT_H, |u, v| {
        image::Rgb([40 + u as u8, (30 + 20 * frame as u32 + v) as u8, blue])
    })
}

/// The gripper pixel of the fixture (dataset coordinates: pixel centres at integers).
fn shot_gripper_px(frame: i64) -> [f32; 2] {
    [30.0 + 20.0 * frame as f32, 30.0 + 12.0 * frame as f32]
}

fn shot_dataset(dir: &Path) {
    // The camera in front of the robot, looking back at it (optical frame: x right, y down,
    // z forward = -x of the base).
    let third = Camera::pinhole(SHOT_W, SHOT_H, 150.0, 150.0, 79.5, 59.5).with_base_from_camera(
        Pose::from_xyz_xyzw([1.3, 0.0, 0.35], [-0.5, -0.5, 0.5, 0.5]).unwrap(),
    );
    let cameras = vec![
        CameraMeta {
            name: "third_view".into(),
            role: CameraRole::ThirdView,
            width: SHOT_W,
            height: SHOT_H,
            encoding: "jpeg".into(),
            calibration: Some(third),
        },
        CameraMeta {
            name: "wrist".into(),
            role: CameraRole::Wrist,
            width: 80,
            height: 60,
            encoding: "jpeg".into(),
            calibration: None,
        },
    ];
    let mut writer =
        DatasetWriter::create(dir, DatasetMeta::new(30.0, cameras), WriterOptions::new()).unwrap();
    for (e, blue) in SHOT_BLUE.iter().enumerate() {
        let steps = (0..SHOT_FRAMES)
            .map(|f| {
                let a = f as f32 / (SHOT_FRAMES - 1) as f32;
                Step {
                    timestamp: f as f64 / 30.0,
                    time_ns: f * 33_333_333,
                    images: vec![
                        EncodedImage {
                            bytes: common::encode_jpeg(&gradient(f, *blue), 95),
                            path: None,
                        },
                        EncodedImage {
                            bytes: common::encode_jpeg(
                                &image::RgbImage::from_pixel(80, 60, image::Rgb([200, 120, 40])),
                                95,
                            ),
                            path: None,
                        },
                    ],
                    // A path that reaches down to the table and up again.
                    state: [
                        0.35 + 0.3 * a,
                        -0.2 + 0.4 * a,
                        0.4 - 0.35 * (std::f32::consts::PI * a).sin(),
                        0.0,
                        0.0,
                        0.0,
                        1.0,
                        (f % 2) as f32,
                    ],
                    action: [0.06, 0.08, 0.0, 0.0, 0.0, 0.0, ((f + 1) % 2) as f32],
                    joints: None,
                }
            })
            .collect();
        writer
            .write_episode(&Episode {
                task: TASK_A.to_string(),
                group: "kitchen".into(),
                success: true,
                source: format!("episode_{e:04}"),
                start_time_ns: 0,
                steps,
            })
            .unwrap();
    }
    writer.finish().unwrap();

    let meta = AnnotationMeta::new("projection", K, "third_view", SHOT_W, SHOT_H);
    let mut writer = AnnotationsWriter::create(&dir.join("annotations"), meta).unwrap();
    for e in 0..SHOT_BLUE.len() as i64 {
        let points = EpisodePoints {
            episode_index: e,
            point_px: (0..SHOT_FRAMES).map(|f| Some(shot_gripper_px(f))).collect(),
            confidence: vec![0.9; SHOT_FRAMES as usize],
            filled: vec![false; SHOT_FRAMES as usize],
        };
        let mut traces = EpisodeTraces {
            episode_index: e,
            k: K,
            ..EpisodeTraces::default()
        };
        for f in 0..SHOT_FRAMES {
            for src in trace_frames(f, SHOT_FRAMES) {
                let p = shot_gripper_px(src);
                traces.px.extend(p);
                traces
                    .norm
                    .extend([p[0] / SHOT_W as f32, p[1] / SHOT_H as f32]);
                traces.frames.push(src as i32);
                traces.valid.push(true);
            }
        }
        let mut quality = EpisodeQuality {
            episode_index: e,
            frames: SHOT_FRAMES,
            valid: SHOT_FRAMES,
            ..EpisodeQuality::default()
        };
        quality.set_flags(0.5);
        writer.write_episode(&points, &traces, quality).unwrap();
    }
    writer.finish().unwrap();
}

#[test]
fn real_viewer_opens_on_the_first_episode_with_its_trace() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("ds");
    shot_dataset(&ds);
    let rrd = tmp.path().join("shot.rrd");
    view(&[
        "view",
        ds.to_str().unwrap(),
        "--save",
        rrd.to_str().unwrap(),
    ]);

    // What the viewer must show on opening: episode 0 at frame 0, in Rerun's pixel space
    // (dataset coordinates + 0.5).
    let trace: Vec<[f32; 2]> = trace_frames(0, SHOT_FRAMES)
        .into_iter()
        .map(|f| {
            let p = shot_gripper_px(f);
            [p[0] + 0.5, p[1] + 0.5]
        })
        .collect();
    let expect = serde_json::json!({
        "image": {"width": SHOT_W, "height": SHOT_H, "r": [40, 1], "g": [30, 1], "b": SHOT_BLUE[0]},
        "trace": trace,
        "trace_color": [0, 200, 255],
        "trace_end_color": [255, 30, 20],
        "path_color": [230, 40, 210],
    });
    let expect_path = tmp.path().join("expect.json");
    std::fs::write(&expect_path, expect.to_string()).unwrap();
    let shot = tmp.path().join("shot.png");
    let report = tmp.path().join("report.json");
    let script = common::repo().join("scripts/viewer_check.py");
    let out = std::process::Command::new(common::venv_python())
        .arg(&script)
        .arg(&rrd)
        .arg("--expect")
        .arg(&expect_path)
        .arg("--screenshot")
        .arg(&shot)
        .arg("--report")
        .arg(&report)
        .output()
        .expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    if out.status.code() == Some(2) {
        // Xvfb, Mesa's software Vulkan driver or the viewer is not installed
        // (scripts/setup.sh installs them): say so, the way cargo shows a test's output. CI
        // installs them, so there a missing one is a failure, not a skip.
        assert!(
            std::env::var_os("CI").is_none(),
            "the viewer check cannot run under CI: {}",
            stdout.trim()
        );
        #[allow(clippy::print_stderr)]
        {
            eprintln!("{}", stdout.trim());
        }
        return;
    }
    if let Some(keep) = std::env::var_os("TRACEKIT_KEEP_SCREENSHOT") {
        let _ = std::fs::copy(&shot, keep);
    }
    assert!(
        out.status.success(),
        "the viewer check failed:\n{stdout}\n{stderr}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    let checks = report["checks"].as_array().unwrap();
    assert!(checks.len() >= 7, "{report}");
    assert!(checks.iter().all(|c| c["ok"] == true), "{report}");
    assert_eq!(report["size"], serde_json::json!([3200, 2000]), "{report}");
}
