//! In-memory rows: what a writer takes and a reader gives back.

use crate::format::{ACTION_DIM, STATE_DIM};

/// An encoded image (JPEG or PNG bytes, stored as they are), with an optional source path.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EncodedImage {
    /// The JPEG or PNG bytes (empty: no image).
    pub bytes: Vec<u8>,
    /// The file the image came from, if any.
    pub path: Option<String>,
}

/// One step of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Seconds since the episode's first step.
    pub timestamp: f64,
    /// The third-view frame's time on the recording clock.
    pub time_ns: i64,
    /// One per camera, in the order of `dataset.json`'s cameras (empty when not read).
    pub images: Vec<EncodedImage>,
    /// ee position xyz (m), quaternion xyzw, gripper 0 open..1 closed.
    pub state: [f32; STATE_DIM],
    /// delta position xyz (m), delta rotation axis-angle (rad), gripper command.
    pub action: [f32; ACTION_DIM],
    /// Joint positions, when recorded (`observation.joints`).
    pub joints: Option<Vec<f32>>,
}

/// An episode to write: its steps and what is known about it.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The language label; episodes with the same label form a task.
    pub task: String,
    /// The task's group (e.g. the scene); empty when unknown.
    pub group: String,
    /// Whether the demonstration succeeded.
    pub success: bool,
    /// The recording it came from (used to resume a conversion).
    pub source: String,
    /// The first step's time on the recording clock, nanoseconds.
    pub start_time_ns: i64,
    /// The steps, in order.
    pub steps: Vec<Step>,
}

/// A row of `episodes.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    /// The episode index, `0..episodes` in order.
    pub episode_index: i64,
    /// Its task, into `tasks.parquet`.
    pub task_index: i64,
    /// Its number of steps.
    pub length: i64,
    /// Whether the demonstration succeeded.
    pub success: bool,
    /// The recording it came from.
    pub source: String,
    /// The first step's time on the recording clock, nanoseconds.
    pub start_time_ns: i64,
    /// The part file of its steps, relative to the dataset.
    pub steps_file: String,
}

/// A row of `tasks.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskRecord {
    /// The task index, `0..tasks` in order.
    pub task_index: i64,
    /// The language label.
    pub task: String,
    /// The task's group (e.g. the scene); empty when unknown.
    pub group: String,
}
