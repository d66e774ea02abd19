//! tracekit-synth: synthetic teleoperation recordings of tabletop tasks with ground truth
//! (rendered third-view and wrist images, end-effector poses, gripper, task labels) written as
//! ROS 2 MCAP or ROS 1 bags, for the demo and the tests.
//!
//! Each episode is a scene from a fixed catalogue (objects such as the hippo or the tomato,
//! receptacles such as the red box or the blue bowl), a task of one of two families ("poke
//! the X", "put the X in the Y"), a teleoperator-like motion (minimum-jerk segments, tremor,
//! pauses of exactly zero motion) and the images two cameras see of it. Beside the recordings
//! go `ground_truth.parquet` (the tool point's pixel in every third-view frame) and
//! `scenes.json` (items, tasks, outcomes, pauses, calibration). The same seed gives
//! byte-identical files.
//!
//! ```no_run
//! use tracekit_synth::{SynthOptions, generate};
//! let summary = generate(
//!     std::path::Path::new("recordings"),
//!     &SynthOptions::new().episodes(4).seed(7),
//!     &(),
//! )?;
//! assert_eq!(summary.episodes, 4);
//! # Ok::<(), tracekit_synth::Error>(())
//! ```
//!
//! The surface is the items re-exported here, and one module public on purpose: [`truth`],
//! the column names of `ground_truth.parquet`, a namespace. Every other module is
//! implementation: `env`, `episode`, `error`, `generate`, `libero`, `mcap_sink`, `motion`,
//! `render`, `rig`, `ros1` and `scene`.

#![warn(missing_docs)]

mod env;
mod episode;
mod error;
mod generate;
mod libero;
mod mcap_sink;
mod motion;
mod render;
mod rig;
mod ros1;
mod scene;
pub mod truth;

/// The generator of every synthetic draw: PCG32, seeded per set and episode and derived per
/// purpose, so files are byte-identical per seed.
pub type Rng = tracekit_schema::Rng<tracekit_schema::Pcg32>;

pub use env::{ROLLOUT_SCENE_BASE, StepOutcome, TabletopEnv};
pub use episode::{EpisodeRecord, ItemRecord};
pub use error::{Error, Result, SynthOption};
pub use generate::{
    Background, CameraMove, CamerasRecord, Format, Lighting, Look, MovedCamera, ScenesFile,
    Summary, SynthOptions, generate,
};
pub use libero::STAGING;
pub use render::GripperLook;
pub use scene::Task;
