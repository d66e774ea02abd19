//! tracekit-annotate: finds the gripper's pixel in every third-view frame of a dataset (by
//! camera projection, an ONNX pointing model, imported points, or a fitted camera) and builds
//! each step's visual reasoning trace into the `annotations/` sidecar.
//!
//! A [`PointMethod`] gives one [`FramePoint`] per frame of an episode: [`Projection`] (the
//! calibrated camera), [`PointerMethod`] (an ONNX model described by a [`ModelCard`]),
//! [`ImportedPoints`] (points computed elsewhere) or [`FitMethod`] (a camera fitted to another
//! method's points, then projection). [`annotate`] runs a method over the selected episodes,
//! checks the points ([`QualityOptions`]), samples every step's trace ([`build_traces`]) and
//! writes the sidecar; a run split over a job array ([`Shard`]) is combined by [`merge`].
//! [`write_frames`] exports chosen frames for a pointing model that runs elsewhere.
//!
//! ```no_run
//! use tracekit_annotate::{Projection, ProjectionOptions, StageOptions};
//! use tracekit_schema::DatasetReader;
//!
//! let reader = DatasetReader::open("dataset".as_ref())?;
//! let camera = tracekit_annotate::camera_of(&reader, None)?;
//! let method = Projection::new(reader.dir(), camera, &ProjectionOptions::new())?;
//! let summary = tracekit_annotate::annotate(&reader, &method, &StageOptions::new(), &())?;
//! println!("{} frames, {:.1}% valid", summary.frames, 100.0 * summary.valid_fraction);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! Everything a caller needs is re-exported here; the modules are implementation and are
//! meant to become private (none is a namespace of its own).

#![warn(missing_docs)]

mod card;
mod error;
mod fit;
mod frames;
mod import;
mod lm;
mod method;
mod pnp;
mod pointer;
mod projection;
mod quality;
mod stage;
mod trace;

pub use card::{
    CardError, CardProblem, ColorOrder, FrameTransform, HeatmapDecode, HeatmapLayout, InputSpec,
    KeypointOrder, Layout, METADATA_KEY, ModelCard, ModelInfo, OutputProblem, OutputSpec, Resize,
};
pub use error::{
    AnswerProblem, Error, FileProblem, FitProblem, ImageProblem, ImportProblem, MergeProblem,
    PointProblem, Result, RowProblem, StaleProblem, StateProblem,
};
pub use fit::{
    CameraFit, CameraGroup, EpisodeCheck, FitMethod, FitModel, FitOptions, FitReport, fit_camera,
    fit_extrinsic,
};
pub use frames::{FRAMES_JSONL, FrameChoice, FramesOptions, FramesSummary, write_frames};
pub use import::{
    EpisodeKey, ImportFormat, ImportOptions, ImportReport, ImportedPoints, ImportedRow, PointUnits,
    Scale,
};
pub use method::{EpisodeInput, FramePoint, PointMethod};
pub use pointer::{
    Detection, PointerError, PointerMethod, PointerOptions, PointerTimings, TensorProblem,
};
pub use projection::{Projection, ProjectionOptions, parse_tool_offset};
pub use quality::{EpisodeQuality, QualityOptions};
pub use stage::{Shard, StageOptions, Summary, annotate, camera_of, merge};
pub use trace::{EpisodeTraces, MAX_TRACE_POINTS, build_traces, trace_frame};
