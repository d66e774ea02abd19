//! Profiles (TOML) that map recording topics to roles: cameras, end-effector pose, gripper, task
//! label, outcome.
//!
//! ```toml
//! name = "my-rig"
//! base_frame = "base"                      # frame of poses and camera extrinsics
//!
//! [[cameras]]
//! name = "third_view"                      # dataset camera name
//! role = "third_view"                      # third_view | wrist | other; the first third_view is the clock
//! topic = "/camera/third_view/image/compressed"
//! info_topic = "/camera/third_view/camera_info"   # optional: intrinsics
//! optical_frame = "third_view_optical"     # optional: extrinsic from /tf_static (default: CameraInfo frame_id)
//!
//! [ee_pose]
//! topic = "/ee_pose"                       # PoseStamped or TransformStamped ...
//! # parent = "base"; child = "tool0"       # ... or a transform in /tf (and /tf_static)
//!
//! [gripper]                                # optional (without it the gripper reads 0, open)
//! topic = "/gripper/joint_states"
//! joint = "gripper_finger_joint"
//! open = 0.04                              # joint position when open -> 0
//! closed = 0.0                             # joint position when closed -> 1
//!
//! [task]                                   # one of: text, topic, file_regex (capture group 1)
//! topic = "/task"
//!
//! [outcome]                                # optional: a String topic saying "success"/"failure"
//! topic = "/episode/outcome"
//!
//! [alignment]
//! tolerance_periods = 1.0                  # other cameras: nearest frame within this many of *their own* frame periods
//! max_gap_fraction = 0.1                   # more dropped third-view frames than this is an error
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use tracekit_schema::CameraRole;

use crate::error::{Error, ProfileProblem, Result};

/// One camera: where its images and calibration come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraProfile {
    /// Dataset camera name (`observation.images.<name>`): letters, digits and `_`.
    pub name: String,
    /// What the camera is for; the first `third_view` is the reference clock.
    pub role: CameraRole,
    /// The image topic (`CompressedImage` or `Image`).
    pub topic: String,
    /// A `CameraInfo` topic with the intrinsics.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info_topic: Option<String>,
    /// The camera's optical frame in `/tf_static` (default: the `CameraInfo` frame id).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub optical_frame: Option<String>,
}

/// Where the end-effector pose comes from: a pose topic, or a parent/child pair in TF.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseProfile {
    /// A `PoseStamped` or `TransformStamped` topic.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topic: Option<String>,
    /// Parent frame of a TF transform (the base frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parent: Option<String>,
    /// Child frame of a TF transform (the end effector).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub child: Option<String>,
    /// TF topics searched for `parent` -> `child`.
    #[serde(default = "default_tf_topics")]
    pub tf_topics: Vec<String>,
}

fn default_tf_topics() -> Vec<String> {
    vec!["/tf".into(), "/tf_static".into()]
}

/// The gripper: a joint of a JointState topic mapped linearly so `open` -> 0 and `closed` -> 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperProfile {
    /// A `JointState` topic.
    pub topic: String,
    /// The joint in it.
    pub joint: String,
    /// Joint position when open (maps to 0).
    pub open: f64,
    /// Joint position when closed (maps to 1).
    pub closed: f64,
}

impl GripperProfile {
    /// The gripper state 0 (open) .. 1 (closed) of a joint position.
    pub fn normalise(&self, position: f64) -> f64 {
        let span = self.closed - self.open;
        if span == 0.0 {
            return 0.0;
        }
        ((position - self.open) / span).clamp(0.0, 1.0)
    }
}

/// Where the task label comes from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskProfile {
    /// A fixed label for every recording.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    /// A std_msgs/String topic; the first message is the label.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub topic: Option<String>,
    /// A regular expression over the file stem; capture group 1 (or the whole match) is the
    /// label, with `_` read as a space.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file_regex: Option<String>,
    /// The task group written to tasks.parquet (e.g. a scene name).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<String>,
}

/// Where the success flag comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutcomeProfile {
    /// A `String` topic.
    pub topic: String,
    /// Values (case-insensitive) that mark a failed demo.
    #[serde(default = "default_failure_values")]
    pub failure_values: Vec<String>,
}

fn default_failure_values() -> Vec<String> {
    vec!["failure".into(), "failed".into(), "fail".into()]
}

/// Tolerances of time alignment.
///
/// `tolerance_periods` is in each non-reference camera's own frame periods (see
/// [`crate::align::DEFAULT_TOLERANCE_PERIODS`] for the default of 1.0).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlignmentProfile {
    /// Other cameras: the nearest frame within this many of their own frame periods.
    #[serde(default = "default_tolerance")]
    pub tolerance_periods: f64,
    /// More dropped third-view frames than this fraction (0..=1) is an error.
    #[serde(default = "default_gap_fraction")]
    pub max_gap_fraction: f64,
}

fn default_tolerance() -> f64 {
    crate::align::DEFAULT_TOLERANCE_PERIODS
}
fn default_gap_fraction() -> f64 {
    0.1
}

impl Default for AlignmentProfile {
    fn default() -> Self {
        Self {
            tolerance_periods: default_tolerance(),
            max_gap_fraction: default_gap_fraction(),
        }
    }
}

/// How a recording's topics map to the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Name of the profile (errors name it).
    #[serde(default)]
    pub name: String,
    /// Frame of poses and camera extrinsics.
    #[serde(default = "default_base_frame")]
    pub base_frame: String,
    /// The static-TF topic for camera extrinsics.
    #[serde(default = "default_tf_static")]
    pub tf_static_topic: String,
    /// Cameras in image order.
    pub cameras: Vec<CameraProfile>,
    /// Where the end-effector pose comes from.
    pub ee_pose: PoseProfile,
    /// The gripper (without it the gripper reads 0, open).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper: Option<GripperProfile>,
    /// Where the task label comes from.
    #[serde(default)]
    pub task: TaskProfile,
    /// Where the success flag comes from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub outcome: Option<OutcomeProfile>,
    /// Tolerances of time alignment.
    #[serde(default)]
    pub alignment: AlignmentProfile,
}

fn default_base_frame() -> String {
    "base".into()
}
fn default_tf_static() -> String {
    "/tf_static".into()
}

/// The profile of the synthetic recordings (`tracekit synth`), shipped as `profiles/synth.toml`.
pub const SYNTH_PROFILE_TOML: &str = include_str!("../../profiles/synth.toml");

/// A topic the profile needs, and for what.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Need {
    /// The topic.
    pub topic: String,
    /// What it is for (`camera wrist`, `gripper`).
    pub role: String,
    /// Whether a recording without it is refused.
    pub required: bool,
}

impl Profile {
    /// Parse a profile from TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &Path) -> Result<Self> {
        let profile: Profile = toml::from_str(text).map_err(|e| Error::ProfileSyntax {
            path: origin.to_path_buf(),
            source: Box::new(e),
        })?;
        profile.check(origin)?;
        Ok(profile)
    }

    /// Read a profile file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_toml(&text, path)
    }

    /// The built-in profile of the synthetic recordings.
    pub fn synth() -> Self {
        // The shipped file is checked by a test; fall back to the same layout in code so that
        // a library user never sees a panic.
        Self::from_toml(SYNTH_PROFILE_TOML, Path::new("profiles/synth.toml"))
            .unwrap_or_else(|_| Self::synth_in_code())
    }

    fn synth_in_code() -> Self {
        let camera = |name: &str, role| CameraProfile {
            name: name.into(),
            role,
            topic: format!("/camera/{name}/image/compressed"),
            info_topic: Some(format!("/camera/{name}/camera_info")),
            optical_frame: Some(format!("{name}_optical")),
        };
        Self {
            name: "synth".into(),
            base_frame: default_base_frame(),
            tf_static_topic: default_tf_static(),
            cameras: vec![
                camera("third_view", CameraRole::ThirdView),
                camera("wrist", CameraRole::Wrist),
            ],
            ee_pose: PoseProfile {
                topic: Some("/ee_pose".into()),
                parent: None,
                child: None,
                tf_topics: default_tf_topics(),
            },
            gripper: Some(GripperProfile {
                topic: "/gripper/joint_states".into(),
                joint: "gripper_finger_joint".into(),
                open: 0.04,
                closed: 0.0,
            }),
            task: TaskProfile {
                topic: Some("/task".into()),
                ..TaskProfile::default()
            },
            outcome: Some(OutcomeProfile {
                topic: "/episode/outcome".into(),
                failure_values: default_failure_values(),
            }),
            alignment: AlignmentProfile::default(),
        }
    }

    /// Consistency: one third-view camera first among third views, unique names, a pose source.
    pub fn check(&self, origin: &Path) -> Result<()> {
        let bad = |problem: ProfileProblem| {
            Err(Error::Profile {
                path: origin.to_path_buf(),
                problem,
            })
        };
        if !self.cameras.iter().any(|c| c.role == CameraRole::ThirdView) {
            return bad(ProfileProblem::NoThirdView);
        }
        let mut names: Vec<&str> = self.cameras.iter().map(|c| c.name.as_str()).collect();
        names.sort_unstable();
        if names.windows(2).any(|w| w[0] == w[1]) {
            return bad(ProfileProblem::DuplicateCamera);
        }
        if self.cameras.iter().any(|c| {
            c.name.is_empty()
                || !c
                    .name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
        }) {
            return bad(ProfileProblem::CameraName);
        }
        match (
            &self.ee_pose.topic,
            &self.ee_pose.parent,
            &self.ee_pose.child,
        ) {
            (Some(_), None, None) | (None, Some(_), Some(_)) => {}
            _ => {
                return bad(ProfileProblem::PoseSource);
            }
        }
        let task_sources = [
            self.task.text.is_some(),
            self.task.topic.is_some(),
            self.task.file_regex.is_some(),
        ]
        .iter()
        .filter(|b| **b)
        .count();
        if task_sources > 1 {
            return bad(ProfileProblem::TaskSources);
        }
        if let Some(re) = &self.task.file_regex
            && let Err(e) = regex::Regex::new(re)
        {
            return bad(ProfileProblem::FileRegex(e));
        }
        if let Some(g) = &self.gripper
            && (!(g.open.is_finite() && g.closed.is_finite()) || g.open == g.closed)
        {
            return bad(ProfileProblem::GripperRange);
        }
        let a = &self.alignment;
        let tolerance_ok = a.tolerance_periods > 0.0 && a.tolerance_periods.is_finite();
        if !tolerance_ok || !(0.0..=1.0).contains(&a.max_gap_fraction) {
            return bad(ProfileProblem::Alignment);
        }
        Ok(())
    }

    /// The reference (first third-view) camera.
    pub fn reference_camera(&self) -> Option<&CameraProfile> {
        self.cameras
            .iter()
            .find(|c| c.role == CameraRole::ThirdView)
    }

    /// Every topic the profile reads, with its role and whether the recording must have it.
    pub fn needs(&self) -> Vec<Need> {
        let mut needs = Vec::new();
        let mut add = |topic: &str, role: String, required: bool| {
            needs.push(Need {
                topic: topic.to_string(),
                role,
                required,
            })
        };
        for c in &self.cameras {
            add(&c.topic, format!("camera {}", c.name), true);
            if let Some(info) = &c.info_topic {
                add(info, format!("camera info of {}", c.name), false);
            }
        }
        match &self.ee_pose.topic {
            Some(t) => add(t, "end-effector pose".into(), true),
            None => {
                for t in &self.ee_pose.tf_topics {
                    add(t, "end-effector pose (tf)".into(), false);
                }
            }
        }
        if let Some(g) = &self.gripper {
            add(&g.topic, "gripper".into(), true);
        }
        if let Some(t) = &self.task.topic {
            add(t, "task label".into(), true);
        }
        if let Some(o) = &self.outcome {
            add(&o.topic, "outcome".into(), false);
        }
        add(
            &self.tf_static_topic,
            "camera extrinsics (tf_static)".into(),
            false,
        );
        let mut seen = std::collections::HashSet::new();
        needs.retain(|n| seen.insert((n.topic.clone(), n.role.clone())));
        needs
    }

    /// Topic names to read (deduplicated, sorted).
    pub fn topics(&self) -> Vec<String> {
        let mut t: Vec<String> = self.needs().into_iter().map(|n| n.topic).collect();
        t.sort();
        t.dedup();
        t
    }

    /// The task label from the file name, when the profile says so (or the fixed text).
    pub fn task_from_path(&self, path: &Path) -> Option<String> {
        if let Some(text) = &self.task.text {
            return Some(text.clone());
        }
        let re = regex::Regex::new(self.task.file_regex.as_deref()?).ok()?;
        let stem = path.file_stem()?.to_string_lossy().into_owned();
        let caps = re.captures(&stem)?;
        let m = caps.get(1).or_else(|| caps.get(0))?;
        Some(m.as_str().replace('_', " ").trim().to_string())
    }

    /// The profile as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_synth_profile_matches_the_contract() {
        let p = Profile::from_toml(SYNTH_PROFILE_TOML, Path::new("synth.toml")).unwrap();
        assert_eq!(p, Profile::synth_in_code());
        assert_eq!(p.reference_camera().unwrap().name, "third_view");
        let topics = p.topics();
        for t in [
            "/camera/third_view/image/compressed",
            "/camera/wrist/camera_info",
            "/ee_pose",
            "/gripper/joint_states",
            "/tf_static",
            "/task",
            "/episode/outcome",
        ] {
            assert!(topics.contains(&t.to_string()), "{t}");
        }
    }

    #[test]
    fn round_trips_and_rejects_inconsistent_profiles() {
        let p = Profile::synth();
        let text = p.to_toml();
        assert_eq!(Profile::from_toml(&text, Path::new("x")).unwrap(), p);
        let no_third = text.replace("role = \"third_view\"", "role = \"other\"");
        let err = Profile::from_toml(&no_third, Path::new("x")).unwrap_err();
        assert!(err.to_string().contains("third_view"), "{err}");
        let unknown = format!("{text}\nbogus = 1\n");
        assert!(Profile::from_toml(&unknown, Path::new("x")).is_err());
    }

    #[test]
    fn gripper_mapping_and_file_regex() {
        let g = GripperProfile {
            topic: "/g".into(),
            joint: "j".into(),
            open: 0.04,
            closed: 0.0,
        };
        assert_eq!(g.normalise(0.04), 0.0);
        assert_eq!(g.normalise(0.0), 1.0);
        assert!((g.normalise(0.01) - 0.75).abs() < 1e-12);
        assert_eq!(g.normalise(0.08), 0.0);
        let mut p = Profile::synth();
        p.task = TaskProfile {
            file_regex: Some(r"^(.*)_demo$".into()),
            ..TaskProfile::default()
        };
        assert_eq!(
            p.task_from_path(Path::new("/x/pick_up_the_bowl_demo.hdf5"))
                .as_deref(),
            Some("pick up the bowl")
        );
        assert_eq!(p.task_from_path(Path::new("/x/other.hdf5")), None);
    }
}
