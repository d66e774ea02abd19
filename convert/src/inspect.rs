//! Summaries of recordings: topics, types, counts, rates, duration, and a suggested profile.
//!
//! The suggestion looks at topic names and types only (plus the joint names of the first
//! JointState message): image topics whose names say `wrist`/`hand`/`gripper`/`eye_in_hand`
//! become the wrist camera, the first other image topic (preferring `third`, `front`, `scene`,
//! `agentview`, `external`, `static`, `top`) the third view; a PoseStamped/TransformStamped
//! topic named like an end effector (`ee`, `eef`, `end_effector`, `tcp`, `tool`) the pose; a
//! JointState topic and a joint named like a gripper or finger the gripper.

use std::path::Path;

use serde::Serialize;
use tracekit_schema::CameraRole;

use crate::error::{Result, SuggestProblem};
use crate::messages::{Message, MessageKind, Recording, TopicInfo};
use crate::profile::{
    AlignmentProfile, CameraProfile, GripperProfile, OutcomeProfile, PoseProfile, Profile,
    TaskProfile,
};

/// What `tracekit inspect` reports about one recording.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingSummary {
    /// The recording.
    pub path: String,
    /// Its size on disk, bytes (a bag folder's files summed).
    pub size_bytes: u64,
    /// Its topics, sorted by name.
    pub topics: Vec<TopicSummary>,
    /// Messages over all topics.
    pub message_count: u64,
    /// Log time of the first message, recording clock.
    pub start_time_ns: Option<i64>,
    /// Log time of the last message, recording clock.
    pub end_time_ns: Option<i64>,
    /// From the first to the last message, seconds.
    pub duration_secs: f64,
    /// The profile the converter would use (the built-in synth profile when it fits), as TOML.
    pub suggested_profile: Option<String>,
    /// Why no profile could be suggested.
    pub suggestion_problem: Option<String>,
    /// Where a truncated recording ends, when it was read salvaging
    /// ([`Recording::set_salvage`]): `truncated at S s (last whole message at N ns: REASON)`.
    pub truncated: Option<String>,
}

/// One topic in a [`RecordingSummary`].
#[derive(Debug, Clone, Serialize)]
pub struct TopicSummary {
    /// Name, type, encoding, count and log-time range.
    #[serde(flatten)]
    pub info: TopicInfo,
    /// Mean message rate, Hz (`None` with fewer than two messages).
    pub rate_hz: Option<f64>,
    /// Whether the converter can decode this topic.
    pub decodable: bool,
    /// The role the suggested profile gives it.
    pub role: Option<String>,
}

fn contains_any(name: &str, words: &[&str]) -> bool {
    let n = name.to_ascii_lowercase();
    words.iter().any(|w| n.contains(w))
}

const WRIST_WORDS: &[&str] = &["wrist", "hand", "gripper", "eye_in_hand", "eef_cam"];
const THIRD_WORDS: &[&str] = &[
    "third",
    "front",
    "scene",
    "agentview",
    "agent",
    "external",
    "static",
    "top",
    "overhead",
    "side",
];
const EE_WORDS: &[&str] = &["ee", "eef", "end_effector", "tcp", "tool", "tip"];
const GRIPPER_WORDS: &[&str] = &["gripper", "finger", "hand"];

/// The camera-info topic next to an image topic, if the recording has one.
fn info_topic_for(image_topic: &str, topics: &[TopicInfo]) -> Option<String> {
    let infos: Vec<&TopicInfo> = topics
        .iter()
        .filter(|t| t.kind() == Some(MessageKind::CameraInfo))
        .collect();
    let mut prefix = image_topic.to_string();
    while let Some(cut) = prefix.rfind('/') {
        prefix.truncate(cut);
        let candidate = format!("{prefix}/camera_info");
        if let Some(t) = infos.iter().find(|t| t.topic == candidate) {
            return Some(t.topic.clone());
        }
    }
    None
}

/// Suggest a profile from the topic list (and, for the gripper joint, the joint names of the
/// first JointState message of the chosen topic, if given).
pub fn suggest_profile(
    topics: &[TopicInfo],
    mut joint_names: impl FnMut(&str) -> Vec<String>,
) -> std::result::Result<Profile, SuggestProblem> {
    let synth = Profile::synth();
    let have = |t: &str| topics.iter().any(|x| x.topic == t && x.message_count > 0);
    if synth
        .needs()
        .iter()
        .filter(|n| n.required)
        .all(|n| have(&n.topic))
    {
        return Ok(synth);
    }
    let images: Vec<&TopicInfo> = topics
        .iter()
        .filter(|t| t.kind().is_some_and(MessageKind::is_image) && t.message_count > 0)
        .collect();
    if images.is_empty() {
        return Err(SuggestProblem::NoImage);
    }
    let wrist = images.iter().find(|t| contains_any(&t.topic, WRIST_WORDS));
    let third = images
        .iter()
        .filter(|t| Some(t.topic.as_str()) != wrist.map(|w| w.topic.as_str()))
        .max_by_key(|t| {
            (
                contains_any(&t.topic, THIRD_WORDS),
                std::cmp::Reverse(t.topic.clone()),
            )
        });
    let Some(third) = third else {
        return Err(SuggestProblem::OnlyWrist);
    };
    let mut cameras = vec![CameraProfile {
        name: "third_view".into(),
        role: CameraRole::ThirdView,
        topic: third.topic.clone(),
        info_topic: info_topic_for(&third.topic, topics),
        optical_frame: None,
    }];
    if let Some(w) = wrist {
        cameras.push(CameraProfile {
            name: "wrist".into(),
            role: CameraRole::Wrist,
            topic: w.topic.clone(),
            info_topic: info_topic_for(&w.topic, topics),
            optical_frame: None,
        });
    }
    let poses: Vec<&TopicInfo> = topics
        .iter()
        .filter(|t| {
            matches!(
                t.kind(),
                Some(MessageKind::PoseStamped | MessageKind::TransformStamped)
            ) && t.message_count > 0
        })
        .collect();
    let pose = poses
        .iter()
        .find(|t| contains_any(&t.topic, EE_WORDS))
        .or(poses.first())
        .ok_or(SuggestProblem::NoPose)?;
    let joint_topics: Vec<&TopicInfo> = topics
        .iter()
        .filter(|t| t.kind() == Some(MessageKind::JointState) && t.message_count > 0)
        .collect();
    let gripper = joint_topics
        .iter()
        .map(|t| (t, joint_names(&t.topic)))
        .find_map(|(t, names)| {
            let joint = names.into_iter().find(|n| contains_any(n, GRIPPER_WORDS))?;
            Some(GripperProfile {
                topic: t.topic.clone(),
                joint,
                // Parallel-jaw grippers in ROS report finger travel in metres, 0 = closed.
                open: 0.04,
                closed: 0.0,
            })
        });
    let string_topics: Vec<&TopicInfo> = topics
        .iter()
        .filter(|t| t.kind() == Some(MessageKind::String) && t.message_count > 0)
        .collect();
    let task_topic = string_topics
        .iter()
        .find(|t| contains_any(&t.topic, &["task", "instruction", "language", "prompt"]))
        .map(|t| t.topic.clone());
    let outcome = string_topics
        .iter()
        .find(|t| contains_any(&t.topic, &["outcome", "success", "result"]))
        .map(|t| OutcomeProfile {
            topic: t.topic.clone(),
            failure_values: vec!["failure".into(), "failed".into(), "fail".into()],
        });
    let task = match task_topic {
        Some(topic) => TaskProfile {
            topic: Some(topic),
            ..TaskProfile::default()
        },
        // Without a task topic the file name is the label.
        None => TaskProfile {
            file_regex: Some("^(.*)$".into()),
            ..TaskProfile::default()
        },
    };
    Ok(Profile {
        name: "suggested".into(),
        base_frame: "base".into(),
        tf_static_topic: "/tf_static".into(),
        cameras,
        ee_pose: PoseProfile {
            topic: Some(pose.topic.clone()),
            parent: None,
            child: None,
            tf_topics: vec!["/tf".into(), "/tf_static".into()],
        },
        gripper,
        task,
        outcome,
        alignment: AlignmentProfile::default(),
    })
}

/// Joint names of the first JointState message of `topic`.
pub fn first_joint_names(recording: &mut dyn Recording, topic: &str) -> Vec<String> {
    match recording.first_message(topic) {
        Some(Ok(m)) => match m.message {
            Message::JointState(j) => j.name,
            _ => Vec::new(),
        },
        _ => Vec::new(),
    }
}

/// Summarise a recording (reads it once, plus the first message of JointState topics).
pub fn inspect(recording: &mut dyn Recording) -> Result<RecordingSummary> {
    let path = recording.path().to_path_buf();
    let size_bytes = dir_or_file_size(&path);
    let topics = recording.topics()?;
    let truncation = recording.truncation();
    let suggestion = suggest_profile(&topics, |t| first_joint_names(recording, t));
    let roles = |topic: &str| -> Option<String> {
        let p = suggestion.as_ref().ok()?;
        let roles: Vec<String> = p
            .needs()
            .into_iter()
            .filter(|n| n.topic == topic)
            .map(|n| n.role)
            .collect();
        (!roles.is_empty()).then(|| roles.join(", "))
    };
    let start = topics.iter().filter_map(|t| t.first_log_time_ns).min();
    let end = topics.iter().filter_map(|t| t.last_log_time_ns).max();
    let summary_topics: Vec<TopicSummary> = topics
        .iter()
        .map(|t| TopicSummary {
            rate_hz: t.rate_hz(),
            decodable: t.kind().is_some() && crate::cdr::Wire::from_encoding(&t.encoding).is_some(),
            role: roles(&t.topic),
            info: t.clone(),
        })
        .collect();
    Ok(RecordingSummary {
        path: path.display().to_string(),
        size_bytes,
        message_count: topics.iter().map(|t| t.message_count).sum(),
        start_time_ns: start,
        end_time_ns: end,
        duration_secs: match (start, end) {
            (Some(s), Some(e)) => (e - s) as f64 * 1e-9,
            _ => 0.0,
        },
        suggested_profile: suggestion.as_ref().ok().map(Profile::to_toml),
        suggestion_problem: suggestion.err().map(|e| e.to_string()),
        truncated: truncation.map(|t| {
            format!(
                "truncated at {:.3} s (last whole message at {} ns: {})",
                (t.last_message_ns - start.unwrap_or(t.last_message_ns)) as f64 * 1e-9,
                t.last_message_ns,
                t.reason
            )
        }),
        topics: summary_topics,
    })
}

/// Size of a file, or of the files in a folder (ROS 2 bags).
pub fn dir_or_file_size(path: &Path) -> u64 {
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => m.len(),
        Ok(m) if m.is_dir() => std::fs::read_dir(path)
            .map(|rd| {
                rd.filter_map(|e| e.ok())
                    .filter_map(|e| e.metadata().ok())
                    .filter(|m| m.is_file())
                    .map(|m| m.len())
                    .sum()
            })
            .unwrap_or(0),
        _ => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn topic(name: &str, ty: &str) -> TopicInfo {
        TopicInfo {
            topic: name.into(),
            message_type: ty.into(),
            encoding: "cdr".into(),
            message_count: 10,
            first_log_time_ns: Some(0),
            last_log_time_ns: Some(1_000_000_000),
        }
    }

    #[test]
    fn suggests_the_synth_profile_when_it_fits() {
        let p = Profile::synth();
        let topics: Vec<TopicInfo> = p
            .needs()
            .iter()
            .map(|n| topic(&n.topic, "std_msgs/msg/String"))
            .collect();
        assert_eq!(suggest_profile(&topics, |_| vec![]).unwrap().name, "synth");
    }

    #[test]
    fn suggests_roles_for_a_generic_teleop_layout() {
        let topics = vec![
            topic(
                "/wrist_cam/color/image_raw/compressed",
                "sensor_msgs/msg/CompressedImage",
            ),
            topic("/front_cam/color/image_raw", "sensor_msgs/msg/Image"),
            topic("/front_cam/color/camera_info", "sensor_msgs/msg/CameraInfo"),
            topic("/franka/ee_pose", "geometry_msgs/msg/PoseStamped"),
            topic("/franka/joint_states", "sensor_msgs/msg/JointState"),
            topic("/instruction", "std_msgs/msg/String"),
        ];
        let p = suggest_profile(&topics, |_| {
            vec!["panda_joint1".into(), "panda_finger_joint1".into()]
        })
        .unwrap();
        assert_eq!(p.cameras[0].topic, "/front_cam/color/image_raw");
        assert_eq!(
            p.cameras[0].info_topic.as_deref(),
            Some("/front_cam/color/camera_info")
        );
        assert_eq!(p.cameras[1].role, CameraRole::Wrist);
        assert_eq!(p.ee_pose.topic.as_deref(), Some("/franka/ee_pose"));
        assert_eq!(p.gripper.as_ref().unwrap().joint, "panda_finger_joint1");
        assert_eq!(p.task.topic.as_deref(), Some("/instruction"));
        let err = suggest_profile(&topics[3..], |_| vec![]).unwrap_err();
        assert_eq!(err, SuggestProblem::NoImage);
        assert!(err.to_string().contains("no image topic"), "{err}");
    }
}
