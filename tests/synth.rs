//! Tests: synth. Synthetic recordings read back by independent readers (the Python `mcap`,
//! `mcap-ros2-support` and `rosbags` packages, pyarrow, h5py), ground truth checked against
//! the rendered images, determinism.

use std::collections::BTreeMap;
use std::path::Path;

use crate::common;

/// Synthesises into `dir` with extra arguments; panics with stderr on failure.
fn synth(dir: &Path, args: &[&str]) {
    let mut all = vec!["synth", "--out", dir.to_str().expect("UTF-8 path")];
    all.extend_from_slice(args);
    let out = common::run(&all);
    assert!(
        out.status.success(),
        "tracekit {all:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn scenes(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("scenes.json")).expect("scenes.json");
    serde_json::from_str(&text).expect("scenes.json is JSON")
}

/// Reads every MCAP of `dir` with `mcap` + `mcap-ros2-support`: per file, topic -> (type,
/// count), the task and outcome strings; dumps the third-view JPEGs to `dir/frames/`.
const READ_MCAP: &str = include_str!("py/read_synth_mcap.py");

/// Ground truth rows via pyarrow: episode -> list of rows.
const READ_TRUTH: &str = include_str!("py/read_synth_truth.py");

fn is_gripper_colour(p: &image::Rgb<u8>) -> bool {
    let [r, g, b] = p.0.map(i32::from);
    r > 140 && b > 120 && g < 110 && r - g > 80 && b - g > 60
}

#[test]
fn mcap_recordings_decode_and_ground_truth_agrees_with_the_images() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    synth(
        &rec,
        &[
            "--episodes",
            "3",
            "--seed",
            "5",
            "--fail-rate",
            "0.34",
            "--tasks",
            "3",
        ],
    );
    let scenes = scenes(&rec);
    let mcap: serde_json::Value =
        serde_json::from_str(&common::python(READ_MCAP, &[&rec])).unwrap();
    let truth: serde_json::Value = serde_json::from_str(&common::python(
        READ_TRUTH,
        &[&rec.join("ground_truth.parquet")],
    ))
    .unwrap();
    let schema: Vec<&str> = truth["schema"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    for col in [
        "episode:string",
        "frame:int64",
        "time_ns:int64",
        "ee_pose:fixed_size_list<item: double not null>[7]",
        "gripper:float",
        "point_px:fixed_size_list<item: float not null>[2]",
        "visible:bool",
        "paused:bool",
    ] {
        assert!(schema.contains(&col), "{col} not in {schema:?}");
    }
    let mut rows: BTreeMap<String, Vec<serde_json::Value>> = BTreeMap::new();
    for r in truth["rows"].as_array().unwrap() {
        rows.entry(r["episode"].as_str().unwrap().to_string())
            .or_default()
            .push(r.clone());
    }
    assert_eq!(mcap.as_object().unwrap().len(), 3);
    let mut failures = 0;
    let episodes = scenes["episodes"].as_object().unwrap();
    for (stem, info) in mcap.as_object().unwrap() {
        let ep = &episodes[stem];
        let frames = ep["frames"].as_u64().unwrap();
        let topics = &info["topics"];
        let expect = [
            (
                "/camera/third_view/image/compressed",
                "sensor_msgs/msg/CompressedImage",
            ),
            (
                "/camera/third_view/camera_info",
                "sensor_msgs/msg/CameraInfo",
            ),
            (
                "/camera/wrist/image/compressed",
                "sensor_msgs/msg/CompressedImage",
            ),
            ("/camera/wrist/camera_info", "sensor_msgs/msg/CameraInfo"),
        ];
        for (topic, ty) in expect {
            assert_eq!(topics[topic][0], ty, "{stem} {topic}");
            assert_eq!(topics[topic][1].as_u64().unwrap(), frames, "{stem} {topic}");
        }
        assert_eq!(topics["/ee_pose"][0], "geometry_msgs/msg/PoseStamped");
        assert_eq!(
            topics["/gripper/joint_states"][0],
            "sensor_msgs/msg/JointState"
        );
        assert_eq!(
            topics["/tf_static"],
            serde_json::json!(["tf2_msgs/msg/TFMessage", 1])
        );
        assert_eq!(
            topics["/task"],
            serde_json::json!(["std_msgs/msg/String", 1])
        );
        assert_eq!(
            topics["/episode/outcome"],
            serde_json::json!(["std_msgs/msg/String", 1])
        );
        // 100 Hz poses over the episode: about 100/30 per frame.
        let poses = topics["/ee_pose"][1].as_f64().unwrap();
        let secs = ep["duration_secs"].as_f64().unwrap();
        assert!(
            (poses - 100.0 * secs).abs() <= 3.0,
            "{poses} poses in {secs} s"
        );
        assert_eq!(info["/task"], ep["task"]);
        let success = ep["success"].as_bool().unwrap();
        failures += usize::from(!success);
        assert_eq!(
            info["/episode/outcome"],
            if success { "success" } else { "failure" }
        );
        assert_eq!(
            info["tf"],
            serde_json::json!(["base", "third_view_optical"])
        );
        assert_eq!(info["joint"], serde_json::json!(["gripper_finger_joint"]));
        assert_eq!(info["ee_frame"], "base");
        assert_eq!(info["format"], "jpeg");

        // Ground truth: one row per frame, joined on the image header stamp.
        let gt = &rows[stem];
        assert_eq!(gt.len() as u64, frames);
        let stamps: Vec<i64> = info["stamps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect();
        let gt_stamps: Vec<i64> = gt.iter().map(|r| r["time_ns"].as_i64().unwrap()).collect();
        assert_eq!(stamps, gt_stamps, "{stem}");
        let paused = gt.iter().filter(|r| r["paused"].as_bool().unwrap()).count() as u64;
        assert_eq!(paused, ep["pause_frames"].as_u64().unwrap());
        assert!(paused > 0, "{stem} has no pause");

        // At the ground-truth pixel the image shows the gripper; the pixel moves with the pose.
        let mut checked = 0;
        let (mut min_x, mut max_x) = (f64::MAX, f64::MIN);
        for (k, r) in gt.iter().enumerate() {
            if !r["visible"].as_bool().unwrap() {
                continue;
            }
            let px = r["point_px"].as_array().unwrap();
            let (x, y) = (px[0].as_f64().unwrap(), px[1].as_f64().unwrap());
            min_x = min_x.min(x);
            max_x = max_x.max(x);
            if k % 9 != 0 {
                continue;
            }
            let path = rec.join("frames").join(format!("{stem}_{}.jpg", stamps[k]));
            let img = image::open(&path).unwrap().to_rgb8();
            let at = img.get_pixel(x.round() as u32, y.round() as u32);
            assert!(
                is_gripper_colour(at),
                "{stem} frame {k}: {at:?} at ({x:.1}, {y:.1})"
            );
            // Far from the gripper (20 px to the side of a small palm) it is not magenta
            // everywhere: the colour marks the gripper, not the image.
            let magenta = img.pixels().filter(|p| is_gripper_colour(p)).count();
            assert!(magenta > 10 && magenta < (img.width() * img.height()) as usize / 8);
            checked += 1;
        }
        assert!(checked >= 5, "{stem}: only {checked} frames checked");
        assert!(
            max_x - min_x > 15.0,
            "{stem}: the gripper barely moves ({min_x}..{max_x})"
        );
        // Paused frames keep the pose and the pixel exactly; moving frames change the pose.
        for w in gt.windows(2) {
            let same_pose = w[0]["ee_pose"] == w[1]["ee_pose"];
            if w[0]["paused"].as_bool().unwrap() {
                assert!(same_pose && w[0]["point_px"] == w[1]["point_px"]);
            } else {
                assert!(!same_pose);
            }
        }
    }
    assert_eq!(failures, 1);
}

#[test]
fn every_task_is_feasible_in_its_scene_and_not_the_only_one() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    synth(
        &rec,
        &[
            "--episodes",
            "8",
            "--seed",
            "2",
            "--size",
            "64x48",
            "--tasks",
            "8",
        ],
    );
    let scenes = scenes(&rec);
    let labels: Vec<&str> = scenes["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t.as_str().unwrap())
        .collect();
    assert_eq!(labels.len(), 8);
    for (stem, ep) in scenes["episodes"].as_object().unwrap() {
        let names = |key: &str| -> Vec<String> {
            ep[key]
                .as_array()
                .unwrap()
                .iter()
                .map(|o| o["name"].as_str().unwrap().to_string())
                .collect()
        };
        let (objects, receptacles) = (names("objects"), names("receptacles"));
        assert!(
            objects.len() >= 3 && receptacles.len() >= 2,
            "{stem}: {objects:?} {receptacles:?}"
        );
        let task = ep["task"].as_str().unwrap();
        assert!(labels.contains(&task));
        let object = ep["object"].as_str().unwrap();
        assert!(
            objects.iter().any(|o| o == object),
            "{stem}: {object} not in {objects:?}"
        );
        match ep["family"].as_str().unwrap() {
            "poke" => assert_eq!(task, format!("poke the {object}")),
            "put" => {
                let r = ep["receptacle"].as_str().unwrap();
                assert!(
                    receptacles.iter().any(|x| x == r),
                    "{stem}: {r} not in {receptacles:?}"
                );
                assert_eq!(task, format!("put the {object} in the {r}"));
            }
            other => panic!("family {other}"),
        }
        let frames = ep["frames"].as_u64().unwrap();
        assert!((80..=200).contains(&frames), "{stem}: {frames} frames");
    }
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let args = ["--episodes", "2", "--size", "96x72", "--fail-rate", "0.5"];
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    let c = tmp.path().join("c");
    synth(&a, &[&args[..], &["--seed", "11"]].concat());
    synth(&b, &[&args[..], &["--seed", "11"]].concat());
    synth(&c, &[&args[..], &["--seed", "12"]].concat());
    let files = [
        "episode_0000.mcap",
        "episode_0001.mcap",
        "ground_truth.parquet",
        "scenes.json",
    ];
    for f in files {
        let (x, y, z) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            std::fs::read(c.join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between two runs with one seed");
        assert!(x != z, "{f} is the same for two seeds");
    }
}

#[test]
fn ros1_bags_open_with_rosbags() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    synth(
        &rec,
        &[
            "--episodes",
            "1",
            "--seed",
            "3",
            "--size",
            "96x72",
            "--format",
            "ros1",
        ],
    );
    let code = include_str!("py/read_synth_ros1_bag.py");
    let got: serde_json::Value = serde_json::from_str(&common::python(code, &[&rec])).unwrap();
    let scenes = scenes(&rec);
    let ep = &scenes["episodes"]["episode_0000"];
    let frames = ep["frames"].as_u64().unwrap();
    assert_eq!(
        got["/camera/third_view/image/compressed"],
        serde_json::json!(["sensor_msgs/msg/CompressedImage", frames])
    );
    assert_eq!(
        got["/camera/wrist/camera_info"],
        serde_json::json!(["sensor_msgs/msg/CameraInfo", frames])
    );
    assert_eq!(got["/ee_pose"][0], "geometry_msgs/msg/PoseStamped");
    assert_eq!(
        got["/gripper/joint_states"][0],
        "sensor_msgs/msg/JointState"
    );
    assert_eq!(got["label"], ep["task"]);
}

#[test]
fn bad_options_are_clear_errors_and_leave_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    let cases: [(&[&str], &str); 5] = [
        (&["--fps", "0"], "invalid option: --fps 0 is outside 5..60"),
        (
            &["--tasks", "2", "--held-out-combinations", "50"],
            "invalid option: --held-out-combinations 50: the tasks allow only",
        ),
        (
            &["--task", "put the hippo in the fridge"],
            "put the hippo in the fridge",
        ),
        (&["--size", "10"], "WIDTHxHEIGHT"),
        (&["--episodes", "0"], "--episodes"),
    ];
    for (args, needle) in cases {
        let mut all = vec!["synth", "--out", rec.to_str().unwrap()];
        all.extend_from_slice(args);
        let out = common::run(&all);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!rec.join("scenes.json").exists());
    }
    // A directory that already holds recordings is refused, and left as it was.
    synth(&rec, &["--episodes", "1", "--size", "64x48"]);
    let before = std::fs::read(rec.join("scenes.json")).unwrap();
    let out = common::run(&["synth", "--out", rec.to_str().unwrap(), "--episodes", "1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("already holds recordings"));
    assert_eq!(std::fs::read(rec.join("scenes.json")).unwrap(), before);
}

#[test]
fn libero_files_open_with_h5py_and_ground_truth_points_at_the_stored_gripper() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    synth(
        &rec,
        &[
            "--episodes",
            "3",
            "--tasks",
            "2",
            "--seed",
            "4",
            "--size",
            "160x160",
            "--fps",
            "20",
            "--format",
            "libero",
        ],
    );
    assert!(!rec.join(".libero").exists(), "staging left behind");
    let code = include_str!("py/read_synth_libero.py");
    let got: serde_json::Value = serde_json::from_str(&common::python(code, &[&rec])).unwrap();
    let scenes = scenes(&rec);
    let files = got["files"].as_object().unwrap();
    assert_eq!(files.len(), 2);
    let mut demos = 0;
    for (file, f) in files {
        let label = f["label"].as_str().unwrap();
        assert_eq!(file, &format!("{}_demo.hdf5", label.replace(' ', "_")));
        for (name, d) in f["demos"].as_object().unwrap() {
            let stem = format!("{}/{name}", file.trim_end_matches(".hdf5"));
            let ep = &scenes["episodes"][&stem];
            let t = ep["frames"].as_u64().unwrap();
            assert_eq!(ep["task"], label);
            assert_eq!(d["gt_rows"].as_u64().unwrap(), t);
            assert_eq!(
                d["shapes"]["agentview_rgb"],
                serde_json::json!([t, 160, 160, 3])
            );
            assert_eq!(
                d["shapes"]["eye_in_hand_rgb"],
                serde_json::json!([t, 160, 160, 3])
            );
            assert_eq!(d["shapes"]["ee_pos"], serde_json::json!([t, 3]));
            assert_eq!(d["shapes"]["ee_ori"], serde_json::json!([t, 3]));
            assert_eq!(d["shapes"]["gripper_states"], serde_json::json!([t, 2]));
            assert_eq!(d["actions"], serde_json::json!([t, 7]));
            assert_eq!(
                d["dones_last"].as_u64().unwrap(),
                u64::from(ep["success"].as_bool().unwrap())
            );
            assert_eq!(d["has_camera"], true);
            demos += 1;
        }
    }
    assert_eq!(demos, 3);
    // The stored frames are upside down and the ground truth refers to them as stored.
    let (checked, magenta) = (
        got["checked"].as_u64().unwrap(),
        got["magenta"].as_u64().unwrap(),
    );
    assert!(checked >= 10, "{checked}");
    assert!(
        magenta * 10 >= checked * 9,
        "{magenta} of {checked} points on the gripper"
    );
}
