//! Tests: ROS 1 / ROS 2 bags through the embedded `rosbags`, checked against `rosbags` run in
//! plain Python on the same files; LIBERO HDF5 and the robosuite agentview camera.

// Helpers unwrap like the tests do; the JSON rows from Python are tuples by design.
#![allow(clippy::unwrap_used, clippy::type_complexity)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tracekit_convert::BagRecording;
use tracekit_convert::messages::{Message, TimedMessage};
use tracekit_convert::{ConvertOptions, convert};
use tracekit_schema::{DatasetReader, ImageFlip, StepProjection};

use crate::common;

fn ros1(name: &str) -> PathBuf {
    common::shared_data().join("ros1").join(name)
}

fn ros2(name: &str) -> PathBuf {
    common::shared_data().join("ros2").join(name)
}

/// All decodable messages of a bag.
fn read_all(path: &Path) -> (BagRecording, Vec<TimedMessage>) {
    use tracekit_convert::messages::Recording;
    let mut bag = BagRecording::open(path).unwrap();
    let topics: Vec<String> = bag
        .topics()
        .unwrap()
        .into_iter()
        .filter(|t| t.kind().is_some())
        .map(|t| t.topic)
        .collect();
    let msgs: Vec<TimedMessage> = bag.messages(&topics).unwrap().map(|m| m.unwrap()).collect();
    (bag, msgs)
}

fn topic_counts(bag: &mut BagRecording) -> BTreeMap<String, u64> {
    use tracekit_convert::messages::Recording;
    bag.topics()
        .unwrap()
        .into_iter()
        .map(|t| (t.topic, t.message_count))
        .collect()
}

/// Per-topic counts as plain-Python rosbags (low-level readers) reports them, as JSON.
const PY_COUNTS: &str = include_str!("py/rosbags_topic_counts.py");

fn python_counts(path: &Path) -> BTreeMap<String, u64> {
    serde_json::from_str(&common::python(PY_COUNTS, &[path])).unwrap()
}

#[test]
fn realsense_images_with_trailing_bytes_decode() {
    let path = ros1("lerobot_realsense_test_rs.bag");
    let (mut bag, msgs) = read_all(&path);
    assert_eq!(bag.message_count(), 375);
    assert_eq!(topic_counts(&mut bag), python_counts(&path));
    // Plain Python: AnyReader refuses these Images; the generated deserialiser reads them
    // and leaves the 4 extra bytes. Python writes each payload to a file to compare bytes.
    let dir = tempfile::tempdir().unwrap();
    let py = common::python(
        include_str!("py/realsense_payloads.py"),
        &[&path, dir.path()],
    );
    let expected: Vec<(String, i64, u32, u32, String, u32, usize, String)> =
        serde_json::from_str(&py).unwrap();
    assert_eq!(expected.len(), 11);
    assert!(
        expected.iter().all(|e| e.6 == 4),
        "each Image has 4 trailing bytes"
    );
    let images: Vec<_> = msgs
        .iter()
        .filter_map(|m| match &m.message {
            Message::Image(i) => Some((m, i)),
            _ => None,
        })
        .collect();
    assert_eq!(images.len(), expected.len());
    for ((m, img), e) in images.iter().zip(&expected) {
        assert_eq!(m.topic, e.0);
        assert_eq!(m.log_time_ns, e.1);
        assert_eq!(
            (img.width, img.height, img.encoding.as_str(), img.step),
            (e.2, e.3, e.4.as_str(), e.5)
        );
        assert!(
            img.data == std::fs::read(&e.7).unwrap(),
            "{} at {}: pixel data differs",
            m.topic,
            m.log_time_ns
        );
    }
    let color = images
        .iter()
        .filter(|(m, _)| m.topic.contains("Color"))
        .count();
    assert_eq!(color, 5);
    let (_, trailing) = bag.stats().unwrap();
    assert_eq!(trailing.iter().map(|t| t.1).sum::<u64>(), 11);
    // CameraInfo decodes too (2 of them).
    let infos = msgs
        .iter()
        .filter(|m| matches!(m.message, Message::CameraInfo(_)))
        .count();
    assert_eq!(infos, 2);
}

#[test]
fn pr2_joint_states_with_old_header_definition() {
    let path = ros1("pr2_joint_states_indexed.bag");
    let (_, msgs) = read_all(&path);
    assert_eq!(msgs.len(), 1598);
    let py = common::python(include_str!("py/pr2_joint_states.py"), &[&path]);
    let expected: Vec<(usize, i64, i64, Vec<String>, Vec<f64>, Vec<f64>)> =
        serde_json::from_str(&py).unwrap();
    for (i, t, stamp, names, pos, vel) in expected {
        let m = &msgs[i];
        assert_eq!(m.topic, "joint_states");
        assert_eq!(m.log_time_ns, t);
        let Message::JointState(j) = &m.message else {
            panic!("not a JointState")
        };
        assert_eq!(j.header.stamp_ns, stamp);
        assert_eq!(j.name.len(), 42);
        assert_eq!(j.name, names);
        assert_eq!(j.position, pos);
        assert_eq!(j.velocity, vel);
    }
}

#[test]
fn turtlesim_compressions_give_the_same_messages() {
    let plain = ros1("rosbagjs_turtlesim_example.bag");
    let (mut bag, reference) = read_all(&plain);
    assert_eq!(topic_counts(&mut bag), python_counts(&plain));
    assert_eq!(bag.message_count(), 8647);
    // /tf (tf/tfMessage, two connections) and /tf_static (tf2_msgs/TFMessage) are read.
    assert_eq!(reference.len(), 1344 * 2 + 1);
    for name in [
        "rosbagjs_turtlesim_example-bz2.bag",
        "rosbagjs_turtlesim_example-lz4.bag",
    ] {
        let (_, msgs) = read_all(&ros1(name));
        assert_eq!(msgs, reference, "{name}");
    }
    // Every /tf transform (decoded by the Rust ROS 1 decoder: tf/tfMessage has the standard
    // tf2_msgs/TFMessage layout) against plain Python's deserialisation.
    let py = common::python(include_str!("py/turtlesim_tf.py"), &[&plain]);
    type Row = (i64, i64, String, String, Vec<f64>);
    let expected: Vec<Row> = serde_json::from_str(py.trim()).unwrap();
    let mut ours: Vec<Row> = Vec::new();
    for m in reference.iter().filter(|m| m.topic == "/tf") {
        let Message::TfMessage(tf) = &m.message else {
            panic!("not a TFMessage")
        };
        for t in &tf.transforms {
            let (p, q) = (t.transform.position, t.transform.orientation);
            ours.push((
                m.log_time_ns,
                t.header.stamp_ns,
                t.header.frame_id.clone(),
                t.child_frame_id.clone(),
                vec![p[0], p[1], p[2], q[0], q[1], q[2], q[3]],
            ));
        }
    }
    // rosbags' reader and ours may order equal log times differently
    ours.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let mut expected = expected;
    expected.sort_by(|a, b| a.partial_cmp(b).unwrap());
    assert_eq!(ours.len(), 2688);
    assert_eq!(ours, expected);
}

#[test]
fn a_bag_without_messages_is_a_clear_error() {
    let path = ros1("rosbagjs_no-messages.bag");
    let err = tracekit_convert::open_recording(&path)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("no messages"), "{err}");
    assert!(err.contains("rosbagjs_no-messages.bag"), "{err}");
}

#[test]
fn ros2_talker_sqlite3_and_mcap_storage_agree() {
    let (mut sq, a) = read_all(&ros2("rosbag2_talker_sqlite3"));
    let (mut mc, b) = read_all(&ros2("rosbag2_talker_mcap"));
    assert_eq!(a.len(), 10);
    assert_eq!(a, b);
    assert_eq!(topic_counts(&mut sq), topic_counts(&mut mc));
    assert_eq!(
        topic_counts(&mut sq),
        python_counts(&ros2("rosbag2_talker_sqlite3"))
    );
    // The strings, against plain Python reading the storage file directly.
    let py = common::python(
        include_str!("py/ros2_talker_strings.py"),
        &[&ros2("rosbag2_talker_sqlite3/talker.db3")],
    );
    let expected: Vec<(i64, String)> = serde_json::from_str(&py).unwrap();
    assert_eq!(expected.len(), 10);
    let got: Vec<(i64, String)> = a
        .iter()
        .map(|m| match &m.message {
            Message::String(s) => (m.log_time_ns, s.data.clone()),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(got, expected);
    assert_eq!(got[0].1, "Hello, world! 0");
    // metadata.yaml has no per-topic times: inspect gives each topic the bag's range.
    let summary = tracekit_convert::inspect(&mut sq).unwrap();
    assert_eq!(summary.start_time_ns, Some(1_585_866_235_112_411_371));
    assert_eq!(summary.end_time_ns, Some(1_585_866_239_643_508_140));
    assert!(
        (summary.duration_secs - 4.531096769).abs() < 1e-6,
        "{summary:?}"
    );
    assert!(
        expected
            .iter()
            .all(|(t, _)| (1_585_866_235_112_411_371..=1_585_866_239_643_508_140).contains(t))
    );
    let topic = summary
        .topics
        .iter()
        .find(|t| t.info.topic == "/topic")
        .unwrap();
    // 10 messages over 4.53 s
    assert!(
        topic
            .rate_hz
            .is_some_and(|r| (r - 9.0 / 4.531096769).abs() < 1e-6),
        "{topic:?}"
    );
}

#[test]
fn a_bare_db3_without_metadata_reads() {
    let path = ros2("foxglove_chatter_bare.db3");
    let (bag, msgs) = read_all(&path);
    assert_eq!(bag.kind(), tracekit_convert::BagKind::Ros2Db3);
    let py = common::python(include_str!("py/bare_db3_messages.py"), &[&path]);
    let expected: Vec<(i64, String)> = serde_json::from_str(&py).unwrap();
    assert_eq!(expected.len(), 7);
    let got: Vec<(i64, String)> = msgs
        .iter()
        .map(|m| match &m.message {
            Message::String(s) => (m.log_time_ns, s.data.clone()),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(got, expected);
}

#[test]
fn unparseable_service_events_are_skipped_and_named() {
    use tracekit_convert::messages::Recording;
    let path = ros2("rosbag2_topics_and_service_events_mcap");
    let mut bag = BagRecording::open(&path).unwrap();
    let skipped = bag.skipped();
    let events: Vec<_> = skipped
        .iter()
        .filter(|s| s.reason.starts_with("cannot parse"))
        .collect();
    assert_eq!(events.len(), 2, "{skipped:?}");
    assert!(
        events
            .iter()
            .all(|s| s.topic.ends_with("/_service_event") && s.messages == 4)
    );
    assert!(
        skipped
            .iter()
            .any(|s| s.topic == "/test_topic1" && s.reason.contains("not a message type"))
    );
    let err = bag
        .messages(&["/test_service1/_service_event".to_string()])
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("/test_service1/_service_event") && err.contains("cannot parse"),
        "{err}"
    );
    assert_eq!(topic_counts(&mut bag), python_counts(&path));
}

#[test]
fn rosbag2_cdr_test_folders_list_their_topics() {
    for name in [
        "rosbag2_cdr_test_sqlite3",
        "rosbag2_cdr_test_mcap",
        "rosbag2_test_bag_for_seek_mcap",
    ] {
        let path = ros2(name);
        let mut bag = BagRecording::open(&path).unwrap();
        assert_eq!(topic_counts(&mut bag), python_counts(&path), "{name}");
    }
}

#[test]
fn written_ros1_bags_read_back_in_rust_and_python() {
    use tracekit_convert::messages::*;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.bag");
    let header = |t: i64| Header {
        stamp_ns: t,
        frame_id: "base".into(),
    };
    let mut msgs = vec![TimedMessage {
        topic: "/task".into(),
        log_time_ns: 1_000,
        message: Message::String(StdString {
            data: "put the hippo in the red box".into(),
        }),
    }];
    msgs.push(TimedMessage {
        topic: "/tf_static".into(),
        log_time_ns: 1_000,
        message: Message::TfMessage(TfMessage {
            transforms: vec![TransformStamped {
                header: header(1_000),
                child_frame_id: "third_view_optical".into(),
                transform: RawPose {
                    position: [0.5, -0.1, 0.8],
                    orientation: [
                        0.0,
                        std::f64::consts::FRAC_1_SQRT_2,
                        0.0,
                        std::f64::consts::FRAC_1_SQRT_2,
                    ],
                },
            }],
        }),
    });
    for i in 0..5i64 {
        let t = 1_000_000_000 + i * 33_333_333;
        msgs.push(TimedMessage {
            topic: "/camera/third_view/image/compressed".into(),
            log_time_ns: t,
            message: Message::CompressedImage(CompressedImage {
                header: header(t),
                format: "jpeg".into(),
                data: vec![0xff, 0xd8, 0xff, i as u8, 1, 2, 3].into(),
            }),
        });
        msgs.push(TimedMessage {
            topic: "/ee_pose".into(),
            log_time_ns: t + 1,
            message: Message::PoseStamped(PoseStamped {
                header: header(t + 1),
                pose: RawPose {
                    position: [0.1 * i as f64, 0.2, 0.3],
                    orientation: [0.0, 0.0, 0.0, 1.0],
                },
            }),
        });
        msgs.push(TimedMessage {
            topic: "/gripper/joint_states".into(),
            log_time_ns: t + 2,
            message: Message::JointState(JointState {
                header: header(t + 2),
                name: vec!["gripper_finger_joint".into()],
                position: vec![0.04 - 0.01 * i as f64],
                velocity: vec![0.0],
                effort: vec![],
            }),
        });
    }
    msgs.push(TimedMessage {
        topic: "/camera/third_view/camera_info".into(),
        log_time_ns: 2_000_000_000,
        message: Message::CameraInfo(CameraInfo {
            header: header(2_000_000_000),
            width: 320,
            height: 240,
            distortion_model: "plumb_bob".into(),
            d: vec![0.1, 0.0, 0.0, 0.0, 0.0],
            k: [250.0, 0.0, 159.5, 0.0, 250.0, 119.5, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [
                250.0, 0.0, 159.5, 0.0, 0.0, 250.0, 119.5, 0.0, 0.0, 0.0, 1.0, 0.0,
            ],
        }),
    });
    assert_eq!(
        tracekit_convert::write_ros1_bag(&path, &msgs).unwrap(),
        msgs.len()
    );
    let (_, back) = read_all(&path);
    let mut want = msgs.clone();
    want.sort_by_key(|m| m.log_time_ns);
    let mut got = back;
    got.sort_by_key(|m| m.log_time_ns);
    assert_eq!(got, want);
    // Plain-Python AnyReader reads it with the types the converter expects.
    let py = common::python(include_str!("py/read_written_ros1_bag.py"), &[&path]);
    let py: BTreeMap<String, (String, u64)> = serde_json::from_str(&py).unwrap();
    assert_eq!(py["/tf_static"], ("tf2_msgs/msg/TFMessage".to_string(), 1));
    assert_eq!(
        py["/ee_pose"],
        ("geometry_msgs/msg/PoseStamped".to_string(), 5)
    );
    assert_eq!(py.len(), 6);
}

#[test]
fn robosuite_agentview_camera_known_numbers() {
    let path = common::shared_data().join("hdf5/robosuite_lift_panda_demo.hdf5");
    // <camera name="agentview" pos="0.5 0 1.35" quat="0.653098 0.271041 0.271041 0.653098"/>, no fovy (45 deg).
    let cam =
        tracekit_convert::agentview_camera(&path, "demo_1", 128, 128, ImageFlip::Vertical).unwrap();
    // f = 0.5 * 128 / tan(22.5 deg) = 64 / 0.41421356 = 154.5097
    assert!(
        (cam.intrinsics.fx - 154.5097).abs() < 1e-3,
        "{:?}",
        cam.intrinsics
    );
    assert_eq!(cam.intrinsics.fx, cam.intrinsics.fy);
    assert_eq!((cam.intrinsics.cx, cam.intrinsics.cy), (63.5, 63.5));
    assert_eq!(cam.flip, ImageFlip::Vertical);
    let pose = cam.base_from_camera.unwrap();
    assert_eq!(pose.xyz(), [0.5, 0.0, 1.35]);
    // By hand from the quaternion (w, x, y, z): MuJoCo camera axes in the world are
    // x = (0, 1, 0), y (up) = (-0.7062, 0, 0.7081), z (backwards) = (0.7081, 0, 0.7062).
    // The OpenCV optical frame: x = (0, 1, 0), y = -y_mj = (0.7062, 0, -0.7081),
    // z = -z_mj = (-0.7081, 0, -0.7062) (looking back at the robot and down, 45 degrees).
    let r = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    let expect = [
        [0.0, 0.7062, -0.7081],
        [1.0, 0.0, 0.0],
        [0.0, -0.7081, -0.7062],
    ];
    for (i, row) in expect.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            assert!(
                (m[(i, j)] - v).abs() < 1e-3,
                "R[{i},{j}] = {} (want {v})",
                m[(i, j)]
            );
        }
    }
    // The table top centre (0, 0, 0.8): d = (-0.5, 0, -0.55) from the camera; in the optical
    // frame x = 0, y = 0.7062*-0.5 + -0.7081*-0.55 = 0.03634, z = 0.7081*0.5 + 0.7062*0.55 = 0.74247:
    // v = 63.5 + 154.51 * 0.03634 / 0.74247 = 71.06, stored upside down: 127 - 71.06 = 55.94.
    let table = tracekit_schema::Pose::from_xyz_xyzw([0.0, 0.0, 0.8], [0.0, 0.0, 0.0, 1.0])
        .unwrap()
        .position;
    let px = cam.project(&table).unwrap();
    assert!((px.x - 63.5).abs() < 1e-3, "{px}");
    assert!((px.y - 55.94).abs() < 0.02, "{px}");
    // The raw robosuite demo has no observations: reading it as episodes is a named error.
    let err = tracekit_convert::open_episodes(&path, Default::default())
        .unwrap()
        .next()
        .unwrap()
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("no obs group") && err.contains("robosuite_lift_panda_demo.hdf5"),
        "{err}"
    );
}

/// Steps of every episode, with the columns that must agree between twins.
fn dataset_steps(dir: &Path) -> Vec<(String, Vec<(i64, [f32; 8], [f32; 7], Vec<Vec<u8>>)>)> {
    let reader = DatasetReader::open(dir).unwrap();
    let tasks: BTreeMap<i64, String> = reader
        .tasks()
        .iter()
        .map(|t| (t.task_index, t.task.clone()))
        .collect();
    reader
        .episodes()
        .iter()
        .map(|e| {
            let steps = reader
                .read_steps(e.episode_index, &StepProjection::all())
                .unwrap()
                .into_iter()
                .map(|s| {
                    (
                        s.time_ns,
                        s.state,
                        s.action,
                        s.images.into_iter().map(|i| i.bytes).collect(),
                    )
                })
                .collect();
            (tasks[&e.task_index].clone(), steps)
        })
        .collect()
}

fn synth(out: &Path, format: &str) {
    let out_s = out.to_str().unwrap();
    let o = common::run(&[
        "synth",
        "--out",
        out_s,
        "--episodes",
        "2",
        "--seed",
        "7",
        "--format",
        format,
        "--size",
        "96x72",
    ]);
    assert!(
        o.status.success(),
        "synth {format}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn synthetic_ros1_bags_convert_like_their_mcap_twins() {
    let dir = tempfile::tempdir().unwrap();
    let (mcap, bags) = (dir.path().join("mcap"), dir.path().join("ros1"));
    synth(&mcap, "mcap");
    synth(&bags, "ros1");
    let options = ConvertOptions::new();
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    let sa = convert(&[mcap], &a, &options).unwrap();
    let sb = convert(&[bags], &b, &options).unwrap();
    assert_eq!(sa.episodes_written, 2);
    assert_eq!(sb.episodes_written, 2);
    assert_eq!(sa.noops_removed, sb.noops_removed);
    let (ea, eb) = (dataset_steps(&a), dataset_steps(&b));
    assert_eq!(ea.len(), eb.len());
    for (x, y) in ea.iter().zip(&eb) {
        assert_eq!(x.0, y.0, "task labels");
        assert!(x.1.len() > 10);
        assert_eq!(x.1, y.1, "steps of {}", x.0);
    }
    let ma = DatasetReader::open(&a).unwrap().meta().clone();
    let mb = DatasetReader::open(&b).unwrap().meta().clone();
    assert_eq!(ma.cameras, mb.cameras);
}

#[test]
fn libero_files_convert_to_their_known_steps() {
    use tracekit_convert::{LiberoDemo, LiberoStep, LiberoWriteOptions, LiberoWriter};
    use tracekit_schema::{Camera, Pose};
    let dir = tempfile::tempdir().unwrap();
    let file = dir
        .path()
        .join("KITCHEN_SCENE1_put_the_black_bowl_on_the_plate_demo.hdf5");
    let calibration = Camera::from_fovy(64, 48, 0.9).with_base_from_camera(
        Pose::from_xyz_xyzw([0.6, 0.0, 1.2], [0.653098, 0.271041, 0.271041, 0.653098]).unwrap(),
    );
    // The language instruction is in problem_info; the file name says something else on purpose.
    let mut writer = LiberoWriter::create(
        &file,
        LiberoWriteOptions::new("put the bowl on the plate")
            .camera(calibration)
            .fps(20.0),
    )
    .unwrap();
    let mut truth = Vec::new();
    for (demo, success) in [(0usize, true), (1, false), (2, true)] {
        let steps: Vec<LiberoStep> = (0..12)
            .map(|i| {
                let mut img = image::RgbImage::from_pixel(64, 48, image::Rgb([10, 20, 30]));
                img.put_pixel(i as u32, (demo * 3) as u32, image::Rgb([230, 40, 210]));
                // Steps 4 and 5 hold still: the no-op filter drops one of them.
                let k = if i == 5 { 4.0 } else { i as f64 };
                let angle = 0.05 * k;
                LiberoStep {
                    ee_pose: Pose::from_xyz_xyzw(
                        [0.01 * k, 0.1 + 0.001 * demo as f64, 0.9 - 0.005 * k],
                        [0.0, (angle / 2.0).sin(), 0.0, (angle / 2.0).cos()],
                    )
                    .unwrap(),
                    gripper: if i >= 8 { 1.0 } else { 0.0 },
                    joints: vec![0.1 * i as f64; 7],
                    action: [0.0; 7],
                    agentview: img.clone(),
                    eye_in_hand: image::imageops::flip_horizontal(&img),
                }
            })
            .collect();
        truth.push(steps.clone());
        writer
            .write_demo(&LiberoDemo {
                steps,
                success,
                camera: None,
            })
            .unwrap();
    }
    writer.finish().unwrap();
    // h5py opens what the pure-Rust writer wrote, with LIBERO's layout.
    let py = common::python(include_str!("py/read_written_libero_file.py"), &[&file]);
    let (demos, task, shape, dtype, ori, grip, failed_dones, has_camera): (
        Vec<String>,
        String,
        Vec<u64>,
        String,
        Vec<u64>,
        Vec<f64>,
        u64,
        bool,
    ) = serde_json::from_str(py.trim()).unwrap();
    assert_eq!(demos, ["demo_0", "demo_1", "demo_2"]);
    assert_eq!(task, "put the bowl on the plate");
    assert_eq!((shape, dtype.as_str()), (vec![12, 48, 64, 3], "uint8"));
    assert_eq!(ori, [12, 3]);
    assert_eq!(grip, [0.0, -0.0]);
    assert_eq!(failed_dones, 0);
    assert!(has_camera);

    let out = dir.path().join("ds");
    let options = ConvertOptions::new();
    let summary = convert(std::slice::from_ref(&file), &out, &options).unwrap();
    assert_eq!(
        summary.episodes_written, 2,
        "the failed demo (dones all 0) is dropped"
    );
    assert_eq!(summary.failed_demos_dropped, 1);
    assert_eq!(summary.noops_removed, 2, "one still step per kept demo");
    let reader = DatasetReader::open(&out).unwrap();
    assert_eq!(reader.meta().fps, 20.0);
    let third = reader.meta().third_view().unwrap();
    let cal = third.calibration.unwrap();
    assert_eq!(cal.flip, ImageFlip::Vertical);
    assert!((cal.intrinsics.fy - calibration.intrinsics.fy).abs() < 1e-6);
    assert_eq!(reader.tasks().len(), 1);
    assert_eq!(reader.tasks()[0].task, "put the bowl on the plate");
    let episodes = dataset_steps(&out);
    for ((_, steps), demo) in episodes.iter().zip([&truth[0], &truth[2]]) {
        assert_eq!(steps.len(), 11);
        // Step 4's motion to step 5 is none: the filter drops step 4.
        let kept: Vec<&LiberoStep> = demo
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 4)
            .map(|(_, s)| s)
            .collect();
        for (j, ((time_ns, state, action, images), s)) in steps.iter().zip(&kept).enumerate() {
            let xyz = s.ee_pose.xyz();
            for k in 0..3 {
                assert!((state[k] as f64 - xyz[k]).abs() < 1e-6, "step {j}");
            }
            assert_eq!(state[7] as f64, s.gripper);
            if j + 1 < kept.len() {
                let next = kept[j + 1].ee_pose.xyz();
                assert!((action[0] as f64 - (next[0] - xyz[0])).abs() < 1e-6);
                assert_eq!(action[6] as f64, kept[j + 1].gripper);
            }
            assert!(*time_ns >= 0);
            // The stored frame is the pinhole image upside down.
            let png = image::load_from_memory(&images[0]).unwrap().to_rgb8();
            assert!(
                png == image::imageops::flip_vertical(&s.agentview),
                "step {j}: stored frame"
            );
        }
    }
}

#[test]
fn the_cli_inspects_bags_and_reports_empty_ones() {
    let talker = ros2("rosbag2_talker_sqlite3");
    let o = common::run(&["inspect", talker.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("/topic") && text.contains("std_msgs/msg/String"),
        "{text}"
    );
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let empty = ros1("rosbagjs_no-messages.bag");
    let o = common::run(&[
        "convert",
        empty.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("rosbagjs_no-messages.bag") && err.contains("no messages"),
        "{err}"
    );
    assert!(!out.join("dataset.json").exists());
}

/// Decoded RGB pixels of stored image bytes, rows reversed when `flip` says they are stored
/// upside down.
fn pixels(bytes: &[u8], flip: ImageFlip) -> image::RgbImage {
    let img = image::load_from_memory(bytes).unwrap().to_rgb8();
    match flip {
        ImageFlip::Vertical => image::imageops::flip_vertical(&img),
        ImageFlip::None => img,
        other => panic!("unexpected flip {other:?}"),
    }
}

#[test]
fn synthetic_libero_files_convert_like_their_mcap_twins() {
    // The same seed as MCAP recordings (JPEG cameras, 100 Hz pose and 50 Hz gripper streams
    // aligned to the frames) and as LIBERO files (raw upside-down frames, per-step poses and
    // finger widths, the camera in a MuJoCo model): the steps must agree.
    let dir = tempfile::tempdir().unwrap();
    let (mcap, libero) = (dir.path().join("mcap"), dir.path().join("libero"));
    synth(&mcap, "mcap");
    synth(&libero, "libero");
    let options = ConvertOptions::new();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let sa = convert(&[mcap], &a, &options).unwrap();
    let sb = convert(&[libero], &b, &options).unwrap();
    assert_eq!(sa.episodes_written, 2);
    assert_eq!(sb.episodes_written, 2);
    assert_eq!(sa.noops_removed, sb.noops_removed, "{sa:?}\n{sb:?}");
    let ma = DatasetReader::open(&a).unwrap().meta().clone();
    let mb = DatasetReader::open(&b).unwrap().meta().clone();
    assert_eq!(mb.fps, ma.fps, "the file's control frequency");
    // LIBERO files hold one task each (in name order), MCAP one episode each: pair by label.
    let mut ea = dataset_steps(&a);
    let mut eb = dataset_steps(&b);
    ea.sort_by(|x, y| x.0.cmp(&y.0));
    eb.sort_by(|x, y| x.0.cmp(&y.0));
    let flip_a = ma.cameras[0].calibration.as_ref().unwrap().flip;
    let flip_b = mb.cameras[0].calibration.as_ref().unwrap().flip;
    assert_eq!((flip_a, flip_b), (ImageFlip::None, ImageFlip::Vertical));
    for (x, y) in ea.iter().zip(&eb) {
        assert_eq!(x.0, y.0, "task labels");
        assert_eq!(x.1.len(), y.1.len(), "steps of {}", x.0);
        let (t0a, t0b) = (x.1[0].0, y.1[0].0);
        for (i, (sa, sb)) in x.1.iter().zip(&y.1).enumerate() {
            let (ta, tb) = (sa.0 - t0a, sb.0 - t0b);
            assert!(
                (ta - tb).abs() < 1_000,
                "step {i} of {}: {ta} vs {tb} ns",
                x.0
            );
            let pos = (0..3)
                .map(|k| (sa.1[k] - sb.1[k]).abs())
                .fold(0.0, f32::max);
            // q and -q are the same rotation.
            let dot: f32 = (3..7).map(|k| sa.1[k] * sb.1[k]).sum();
            let rot = 1.0 - dot.abs();
            let grip = (sa.1[7] - sb.1[7]).abs();
            let act = (0..6)
                .map(|k| (sa.2[k] - sb.2[k]).abs())
                .fold(0.0, f32::max);
            let cmd = (sa.2[6] - sb.2[6]).abs();
            assert!(
                pos < 2e-4,
                "step {i} of {}: position {:?} vs {:?}",
                x.0,
                sa.1,
                sb.1
            );
            assert!(
                rot < 1e-6,
                "step {i} of {}: rotation {:?} vs {:?}",
                x.0,
                sa.1,
                sb.1
            );
            assert!(
                grip < 0.02,
                "step {i} of {}: gripper {} vs {}",
                x.0,
                sa.1[7],
                sb.1[7]
            );
            assert!(
                act < 1e-4,
                "step {i} of {}: action {:?} vs {:?}",
                x.0,
                sa.2,
                sb.2
            );
            assert!(
                cmd < 0.02,
                "step {i} of {}: command {:?} vs {:?}",
                x.0,
                sa.2,
                sb.2
            );
            // Both cameras: the MCAP JPEG as it was sent, the LIBERO frame (rendered upside
            // down, stored raw, encoded to PNG once) turned back up.
            let mean_diff = |p: &image::RgbImage, q: &image::RgbImage| {
                assert_eq!(p.dimensions(), q.dimensions());
                let total: u64 = p
                    .as_raw()
                    .iter()
                    .zip(q.as_raw())
                    .map(|(a, b)| a.abs_diff(*b) as u64)
                    .sum();
                total as f64 / p.as_raw().len() as f64
            };
            for cam in 0..2 {
                let (pa, pb) = (pixels(&sa.3[cam], flip_a), pixels(&sb.3[cam], flip_b));
                let d = mean_diff(&pa, &pb);
                // Two JPEG round trips apart; the frame the wrong way up is far off.
                let upside_down = mean_diff(&pa, &pixels(&sb.3[cam], ImageFlip::None));
                assert!(
                    d < 6.0 && upside_down > 2.0 * d,
                    "step {i} of {}, camera {cam}: images differ by {d:.2} on average \
                     ({upside_down:.2} without the flip)",
                    x.0
                );
            }
        }
    }
    // Measured worst cases: position 2.9e-5 m, gripper 0.009, motion 4.1e-5, pixels 3.9.
    // The cameras: same sizes and pose; a point projects to the same pixel, mirrored in rows
    // for the upside-down store.
    let (ca, cb) = (
        ma.cameras[0].calibration.as_ref().unwrap(),
        mb.cameras[0].calibration.as_ref().unwrap(),
    );
    assert_eq!((ca.width, ca.height), (cb.width, cb.height));
    let state = ea[0].1[0].1;
    let gripper = tracekit_schema::Pose::from_xyz_xyzw(
        [state[0] as f64, state[1] as f64, state[2] as f64],
        [0.0, 0.0, 0.0, 1.0],
    )
    .unwrap()
    .position;
    let (pa, pb) = (ca.project(&gripper).unwrap(), cb.project(&gripper).unwrap());
    assert!((pa.x - pb.x).abs() < 0.6, "{pa} vs {pb}");
    assert!(
        (pa.y - (ca.height as f64 - 1.0 - pb.y)).abs() < 0.6,
        "{pa} vs {pb}"
    );
}
