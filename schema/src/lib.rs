//! tracekit-schema: the data model every tracekit crate shares.
//!
//! - `format`: the Arrow schemas of dataset format v1 (steps, episodes, tasks, annotation
//!   points and traces) with column names as constants;
//! - `meta`: `dataset.json` (fps, cameras with calibration, state/action names, provenance);
//! - `geometry` and `camera`: poses, pose deltas, interpolation, pinhole cameras with
//!   plumb-bob distortion and projection (nalgebra);
//! - `write` and `read`: a streaming, atomic [`DatasetWriter`] and a projecting
//!   [`DatasetReader`] that never loads a whole dataset;
//! - `episodes`: the episode selections of every `--episodes` ([`EpisodeRanges`]: `3`, `0..4`,
//!   `0..=3`, `5..`);
//! - `annotations`: the `annotations/` sidecar (gripper points and traces);
//! - `shards`: splits, training-shard manifests and statistics;
//! - `sharding` and `merge`: a run split over a job array ([`Shard`], `--shard I/N`) and the
//!   join of a sharded convert's datasets into one ([`Merge`]), byte-identical to a
//!   one-process convert;
//! - `fsio`: atomic files and JSON load/save, the one way every crate writes a file;
//! - `progress`: [`Progress`], the one progress interface of every long run;
//! - `rng`: [`Rng`], the one seeded random number generator every crate draws from;
//! - `validate`: every problem of a dataset, each naming episode, frame and column.
//!
//! # The public surface
//!
//! Five modules are public on purpose, as namespaces whose names read best qualified:
//! [`format`] (file and column names, the Arrow schemas), [`annotations`] (the sidecar's own
//! files and types: `annotations::META_NAME`, `annotations::Annotations`), [`shards`] (splits,
//! manifest and statistics, with their file names), [`fsio`] (`fsio::commit`,
//! `fsio::save_json`) and [`validate`] (`validate::Report`, `validate::Problem`).
//!
//! The other modules are private implementation: everything they offer other crates is
//! re-exported here (`tracekit_schema::DatasetReader`, `tracekit_schema::Rng`,
//! `tracekit_schema::Shard`, `tracekit_schema::Merge`, ...).

#![warn(missing_docs)]

pub mod annotations;
mod camera;
mod data;
mod episodes;
mod error;
pub mod format;
pub mod fsio;
mod geometry;
mod merge;
mod meta;
mod progress;
mod read;
mod rng;
mod sharding;
pub mod shards;
pub mod validate;
mod write;

pub use camera::{Camera, Distortion, ImageFlip, Intrinsics, Ray};
pub use data::{EncodedImage, Episode, EpisodeRecord, Step, TaskRecord};
pub use episodes::EpisodeRanges;
pub use error::{
    AnnotationsProblem, CameraProblem, ColumnProblem, DatasetProblem, EpisodeProblem,
    EpisodeSpecProblem, Error, MergeProblem, PoseProblem, Result, ShardSpecProblem, ShardsProblem,
    SplitProblem, SplitsProblem, chain as error_chain,
};
pub use geometry::{
    Pose, PoseDelta, PoseRecord, StampedPose, UNIT_QUATERNION_TOLERANCE, interpolate, lerp_slerp,
};
pub use merge::{
    CONVERT_PREFIX, Merge, MergeSummary, SHARDS_DIR, begin_shard, finish_shard, shard_dir,
};
pub use meta::{
    ACTION_NAMES, CameraMeta, CameraRole, CameraTiming, DatasetMeta, Provenance, STATE_NAMES,
};
pub use progress::Progress;
pub use read::{
    DatasetReader, StepProjection, fixed_f32_values, fixed_values, image_columns, read_parquet,
};
pub use rng::{BitGenerator, Pcg32, Rng, SplitMix64};
pub use sharding::{PlanDiff, SHARD_JSON, SHARD_PLAN_FORMAT, Shard, ShardPlan};
pub use validate::{ValidateOptions, validate};
pub use write::{
    DatasetWriter, EpisodeInfo, PartNotWhole, STREAM_BUFFER_BYTES, WriteSummary, WriterOptions,
    first_part_not_whole, fixed_f32, image_array, write_batch, write_batches,
};
