//! In-memory rows: what a writer takes and a reader gives back.

use crate::format::{ACTION_DIM, STATE_DIM};

/// An encoded image (JPEG or PNG bytes, stored as they are), with an optional source path.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EncodedImage {
    pub bytes: Vec<u8>,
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
    pub joints: Option<Vec<f32>>,
}

/// An episode to write: its steps and what is known about it.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// The language label; episodes with the same label form a task.
    pub task: String,
    /// The task's group (e.g. the scene); empty when unknown.
    pub group: String,
    pub success: bool,
    /// The recording it came from (used to resume a conversion).
    pub source: String,
    pub start_time_ns: i64,
    pub steps: Vec<Step>,
}

/// A row of `episodes.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    pub episode_index: i64,
    pub task_index: i64,
    pub length: i64,
    pub success: bool,
    pub source: String,
    pub start_time_ns: i64,
    pub steps_file: String,
}

/// A row of `tasks.parquet`.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskRecord {
    pub task_index: i64,
    pub task: String,
    pub group: String,
}
