//! tracekit-convert: readers for teleoperation recordings (MCAP, ROS 1 and ROS 2 bags, LIBERO
//! HDF5) and the conversion core that aligns them in time, computes absolute end-effector
//! state and delta-pose actions, filters no-ops and failed demos, and writes a tracekit
//! dataset through `tracekit-schema`.
//!
//! ```no_run
//! use std::path::{Path, PathBuf};
//! use tracekit_convert::{ConvertOptions, Profile, convert};
//!
//! let options = ConvertOptions::new().profile(Profile::load(Path::new("rig.toml"))?);
//! let summary = convert(&[PathBuf::from("demo.mcap")], Path::new("dataset"), &options)?;
//! println!("{} episodes", summary.episodes_written);
//! # Ok::<(), tracekit_convert::Error>(())
//! ```
//!
//! The surface is the items re-exported here. Three modules are public on purpose, as
//! namespaces: [`messages`] (the ROS message structs the readers decode into and the
//! recorders write, whose names such as `Image` and `Header` would be ambiguous at the root),
//! [`mjcf`] (MuJoCo models: `mjcf::cameras`, `mjcf::find_camera`, `mjcf::model_with_camera`)
//! and [`python`] (the embedded interpreter that the ROS bag reader and other Python-backed
//! steps share). Every other module is private implementation: `align`, `cdr`, `episode`,
//! `error`, `hdf5`, `inspect`, `mcap`, `pipeline`, `profile`, `rosbag`, `rosbag2`, `shard`,
//! `spill` and `write`.

#![warn(missing_docs)]

mod align;
mod cdr;
mod episode;
mod error;
mod hdf5;
mod inspect;
mod mcap;
pub mod messages;
pub mod mjcf;
mod pipeline;
mod profile;
pub mod python;
mod rosbag;
mod rosbag2;
mod shard;
mod spill;
mod write;

pub use cdr::DecodeError;
pub use episode::ImageCodec;
pub use error::{
    DatasetProblem, Error, Hdf5Problem, ImageProblem, InputProblem, LiberoWriteProblem,
    MatchProblem, MetadataProblem, ProfileProblem, ReadProblem, Result, StreamProblem,
    SuggestProblem, UnsupportedKind, ValueProblem,
};
pub use hdf5::{
    FINGER_OPEN_M, LiberoDemo, LiberoFile, LiberoOptions, LiberoStep, LiberoWriteOptions,
    LiberoWriter, agentview_camera, open_episodes,
};
pub use inspect::{RecordingSummary, TopicSummary, inspect};
pub use mcap::McapRecording;
pub use messages::{Message, MessageIter, Recording, TimedMessage, TopicInfo, Truncation};
pub use pipeline::{
    ConvertOptions, ConvertSummary, InputFailure, Reader, Source, TruncatedInput, convert,
    default_readers, expand_inputs,
};
pub use profile::{
    AlignmentProfile, CameraProfile, GripperProfile, OutcomeProfile, PoseProfile, Profile,
    SYNTH_PROFILE_TOML, TaskProfile,
};
pub use rosbag::{
    BagKind, BagRecording, Ros1Compression, is_ros_bag, open_recording, open_recording_with,
    write_ros1_bag, write_ros1_bag_with,
};
pub use rosbag2::is_mcap_folder;
pub use shard::{ShardRun, ShardSummary};
pub use write::{McapRecorder, RecorderOptions, WriteError};
