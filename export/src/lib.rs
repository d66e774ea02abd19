//! tracekit-export: a dataset's episodes as training data, one episode in memory at a time.
//!
//! A [`Plan`] settles what is exported (the splits of `splits.json`, the traces of
//! `annotations/`, the cameras and an optional centre crop and resize) and loads one episode
//! at a time as [`EpisodeData`]; a writer takes them in plan order:
//!
//! - [`ShardWriter`]: tracekit shards (`<split>/shard-NNNNN.parquet`, `manifest.json`,
//!   `stats.json`), what the trainer reads; with [`ShardOptions::molmoact`], MolmoAct's
//!   integer trace column too;
//! - [`LerobotWriter`]: a LeRobot v3.0 dataset, its cameras as images or, through a
//!   [`VideoEncoder`], as MP4 videos.
//!
//! Everything is written into a [`Staging`] folder that becomes the output only when it is
//! complete.
//!
//! ```no_run
//! use std::path::Path;
//! use tracekit_export::{Plan, PlanOptions, ShardOptions, ShardWriter, ShardsSource, Staging};
//!
//! let plan = Plan::new(Path::new("dataset"), &PlanOptions::new())?;
//! let staging = Staging::new(Path::new("shards"), false)?;
//! let mut writer = ShardWriter::new(
//!     staging.dir(),
//!     plan.cameras(),
//!     plan.k(),
//!     ShardOptions::new(256_000_000),
//! );
//! for (split, episode) in plan.episodes() {
//!     writer.write(&plan.load(*split, *episode)?)?;
//! }
//! writer.finish(ShardsSource::of(&plan))?;
//! staging.publish()?;
//! # Ok::<(), tracekit_export::Error>(())
//! ```

#![warn(missing_docs)]

mod error;
mod image;
mod lerobot;
mod plan;
mod shards;
mod staging;
mod stats;
mod video;

pub use error::{Error, ImageError, Result, StepsProblem, VideoError};
pub use image::{JPEG_QUALITY, crop_resize};
pub use lerobot::{
    CODEBASE_VERSION, DEFAULT_ROBOT_TYPE, LerobotOptions, LerobotWriter, SOURCE_TIME_NS,
    VISUAL_TRACE, VISUAL_TRACE_MASK, downsample, sample_indices,
};
pub use plan::{EpisodeData, MOLMOACT_BINS, Plan, PlanOptions, transform_traces};
pub use shards::{ShardOptions, ShardWriter, ShardsSource, TRACE_MOLMOACT};
pub use staging::Staging;
pub use stats::{Moments, PixelStats, QUANTILE_SAMPLE, StatsAccumulator, TrainStats, quantile};
pub use video::{VideoEncoder, VideoFile, VideoStream};
