//! tracekit-schema: the data model every tracekit crate shares.
//!
//! - [`format`]: the Arrow schemas of dataset format v1 (steps, episodes, tasks, annotation
//!   points and traces) with column names as constants;
//! - [`meta`]: `dataset.json` (fps, cameras with calibration, state/action names, provenance);
//! - [`geometry`] and [`camera`]: poses, pose deltas, interpolation, pinhole cameras with
//!   plumb-bob distortion and projection (nalgebra);
//! - [`write`] and [`read`]: a streaming, atomic [`DatasetWriter`] and a projecting
//!   [`DatasetReader`] that never loads a whole dataset;
//! - [`episodes`]: the episode selections of every `--episodes` (`3`, `0..4`, `0..=3`, `5..`);
//! - [`annotations`]: the `annotations/` sidecar (gripper points and traces);
//! - [`shards`]: splits, training-shard manifests and statistics;
//! - [`sharding`] and [`merge`]: a run split over a job array (`--shard I/N`) and the join of
//!   a sharded convert's datasets into one, byte-identical to a one-process convert;
//! - [`fsio`]: atomic files and JSON load/save, the one way every crate writes a file;
//! - [`progress`]: the one progress interface of every long run;
//! - [`rng`]: the one seeded random number generator every crate draws from;
//! - [`validate`]: every problem of a dataset, each naming episode, frame and column.

pub mod annotations;
pub mod camera;
pub mod data;
pub mod episodes;
pub mod error;
pub mod format;
pub mod fsio;
pub mod geometry;
pub mod merge;
pub mod meta;
pub mod progress;
pub mod read;
pub mod rng;
pub mod sharding;
pub mod shards;
pub mod validate;
pub mod write;

pub use camera::{Camera, Distortion, ImageFlip, Intrinsics, Ray};
pub use data::{EncodedImage, Episode, EpisodeRecord, Step, TaskRecord};
pub use error::{Error, Result};
pub use geometry::{Pose, PoseDelta, StampedPose};
pub use meta::{CameraMeta, CameraRole, CameraTiming, DatasetMeta, Provenance};
pub use progress::Progress;
pub use read::{DatasetReader, StepProjection};
pub use write::{DatasetWriter, EpisodeInfo, WriteSummary, WriterOptions};
