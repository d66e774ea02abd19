//! Typed errors of the annotation stage.
//!
//! Every variant names what a user needs to act on: the dataset or file, the camera, the
//! episode and frame, the model and tensor, and keeps the error it came from as its source.
//! Messages never name command-line flags; a command line adds its own hints by matching the
//! variant.

use std::path::PathBuf;

use crate::pointer::PointerError;

/// Result of the annotation crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Errors of the annotation stage and its methods.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Reading or writing the dataset or the sidecar failed.
    #[error(transparent)]
    Schema(#[from] tracekit_schema::Error),

    /// A file system operation failed.
    #[error("{}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },

    /// The dataset has no camera of the name asked for.
    #[error("dataset {}: no camera `{camera}` (cameras: {})", dataset.display(), cameras.join(", "))]
    NoCamera {
        /// The dataset folder.
        dataset: PathBuf,
        /// The camera asked for.
        camera: String,
        /// The cameras the dataset has.
        cameras: Vec<String>,
    },

    /// No camera was named and the dataset has no camera of role third view.
    #[error(
        "dataset {}: no camera with role third_view (cameras: {})",
        dataset.display(),
        cameras.join(", ")
    )]
    NoThirdView {
        /// The dataset folder.
        dataset: PathBuf,
        /// The cameras the dataset has.
        cameras: Vec<String>,
    },

    /// A camera's calibration was made for another image size than the frames it stores.
    #[error(
        "dataset {}: camera `{camera}` stores {}x{} images but its calibration is for {}x{}",
        dataset.display(), image.0, image.1, calibration.0, calibration.1
    )]
    CalibrationSize {
        /// The dataset folder.
        dataset: PathBuf,
        /// The camera.
        camera: String,
        /// Width and height of the stored frames, pixels.
        image: (u32, u32),
        /// Width and height the calibration is for, pixels.
        calibration: (u32, u32),
    },

    /// Projection needs a calibrated camera and the dataset has none for it.
    #[error(
        "camera `{camera}` of dataset {} has no calibration (dataset.json cameras[].calibration is null): \
         projection needs intrinsics and base_from_camera",
        dataset.display()
    )]
    MissingCalibration {
        /// The dataset folder.
        dataset: PathBuf,
        /// The camera.
        camera: String,
    },

    /// A calibrated camera lacks its extrinsic (`base_from_camera`).
    #[error(
        "camera `{camera}` of dataset {} has intrinsics but no base_from_camera: \
         projection of base-frame positions needs the camera pose",
        dataset.display()
    )]
    MissingExtrinsic {
        /// The dataset folder.
        dataset: PathBuf,
        /// The camera.
        camera: String,
    },

    /// A step's state is unusable.
    #[error("episode {episode} frame {frame}: {problem}")]
    BadState {
        /// The episode.
        episode: i64,
        /// The frame within the episode.
        frame: i64,
        /// What is wrong with it.
        problem: StateProblem,
    },

    /// A point method failed with its own error (methods may live outside this crate, so the
    /// error is any error type, kept as the source).
    #[error("method `{method}`, episode {episode}")]
    Method {
        /// The method's name.
        method: String,
        /// The episode.
        episode: i64,
        /// What went wrong, as the method reports it.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },

    /// A method returned another number of points than the episode has frames.
    #[error("method `{method}`, episode {episode}: {points} points for {frames} frames")]
    PointCount {
        /// The method's name.
        method: String,
        /// The episode.
        episode: i64,
        /// Points returned.
        points: usize,
        /// Frames asked for.
        frames: usize,
    },

    /// A method returned an unusable point.
    #[error("method `{method}`, episode {episode}: frame {frame}: {problem}")]
    BadPoint {
        /// The method's name.
        method: String,
        /// The episode.
        episode: i64,
        /// The position of the frame in the episode.
        frame: usize,
        /// What is wrong with the point.
        problem: PointProblem,
    },

    /// Fewer than 2 points per trace were asked for.
    #[error("a trace needs at least 2 points (the current frame and the last), got {points}")]
    TooFewTracePoints {
        /// Points per trace asked for.
        points: usize,
    },

    /// More points per trace were asked for than are supported ([`crate::MAX_TRACE_POINTS`]).
    #[error(
        "{points} points per trace is more than the supported {}",
        crate::MAX_TRACE_POINTS
    )]
    TooManyTracePoints {
        /// Points per trace asked for.
        points: usize,
    },

    /// An episode has more frames than the `i32` `trace_frames` column holds.
    #[error("episode {episode}: {frames} frames do not fit the i32 trace_frames column")]
    EpisodeTooLong {
        /// The episode.
        episode: i64,
        /// Its frames.
        frames: usize,
    },

    /// A tool offset `x,y,z` has a part that is not a number.
    #[error("tool offset `{text}`: `{value}` is not a number")]
    ToolOffsetNumber {
        /// The whole text.
        text: String,
        /// The part that is not a number.
        value: String,
        /// The parser's error.
        #[source]
        source: std::num::ParseFloatError,
    },

    /// A tool offset is not three finite numbers `x,y,z`.
    #[error("tool offset `{text}`: expected three finite numbers x,y,z")]
    ToolOffsetShape {
        /// The text.
        text: String,
    },

    /// A tool offset is NaN or infinite.
    #[error("tool offset {offset:?} is not finite")]
    ToolOffsetNotFinite {
        /// The offset in the end-effector frame, metres.
        offset: [f64; 3],
    },

    /// The worker threads could not be started.
    #[error("cannot start {threads} worker threads")]
    ThreadPool {
        /// Threads asked for.
        threads: usize,
        /// rayon's error.
        #[source]
        source: rayon::ThreadPoolBuildError,
    },

    /// Zero frames per episode, or a frame step of zero, was asked for.
    #[error("the frames per episode and the frame step must be at least 1")]
    ZeroFrames,

    /// The output folder exists and holds files.
    #[error("{} exists and is not empty", path.display())]
    OutputNotEmpty {
        /// The output folder.
        path: PathBuf,
    },

    /// A value could not be written as, or read back from, JSON.
    #[error("{}: serialising JSON", path.display())]
    Json {
        /// The file it was meant for.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },

    /// An episode selected does not exist.
    #[error("dataset {} has no episode {episode}", dataset.display())]
    NoEpisode {
        /// The dataset folder.
        dataset: PathBuf,
        /// The episode asked for.
        episode: i64,
    },

    /// An episode is too short to annotate.
    #[error("episode {episode} has no steps")]
    EmptyEpisode {
        /// The episode.
        episode: i64,
    },

    /// An episode's steps disagree with its length in `episodes.parquet`.
    #[error("{}: episode {episode} has {steps} steps, episodes.parquet says {length}", path.display())]
    StepCount {
        /// The steps part file.
        path: PathBuf,
        /// The episode.
        episode: i64,
        /// Steps read.
        steps: usize,
        /// The length `episodes.parquet` gives.
        length: i64,
    },

    /// A finished episode's file of an earlier run does not fit this run.
    #[error("{}: {problem}", path.display())]
    StaleEpisode {
        /// The episode's file in the work folder.
        path: PathBuf,
        /// How it differs.
        problem: StaleProblem,
    },

    /// The outputs of a sharded run are missing, incomplete or overlapping.
    #[error("merge in {}: {problem}", dir.display())]
    Merge {
        /// The annotations folder holding the shard folders.
        dir: PathBuf,
        /// What is wrong.
        problem: MergeProblem,
    },

    /// A shard of a sharded run is not finished.
    #[error("merge in {}: shard {index}/{count} is not finished", dir.display())]
    ShardUnfinished {
        /// The annotations folder holding the shard folders.
        dir: PathBuf,
        /// The shard (0-based).
        index: usize,
        /// Shards of the run.
        count: usize,
        /// Why its output does not open.
        #[source]
        source: tracekit_schema::Error,
    },

    /// The pointing model failed on an episode.
    #[error("episode {episode}")]
    Pointer {
        /// The episode.
        episode: i64,
        /// The model's error.
        #[source]
        source: Box<PointerError>,
    },

    /// The pointing model returned NaN or infinity for a frame.
    #[error(
        "model {}, tensor `{tensor}`: output is not finite (NaN or infinity) for episode {episode} frame {frame}",
        model.display()
    )]
    ModelNotFinite {
        /// The model file.
        model: PathBuf,
        /// The output tensor.
        tensor: String,
        /// The episode.
        episode: i64,
        /// The frame within the episode.
        frame: i64,
    },

    /// A frame's image is missing or could not be decoded.
    #[error("episode {episode} frame {frame}, camera `{camera}`")]
    Image {
        /// The episode.
        episode: i64,
        /// The frame within the episode.
        frame: i64,
        /// The camera.
        camera: String,
        /// What is wrong with the image.
        #[source]
        source: ImageProblem,
    },

    /// An imported points file is malformed or gives the dataset nothing.
    #[error("points file {}{}: {problem}", file.display(), line.map(|l| format!(" line {l}")).unwrap_or_default())]
    Import {
        /// The points file.
        file: PathBuf,
        /// The first line at fault (1-based), when one is.
        line: Option<usize>,
        /// What is wrong.
        problem: ImportProblem,
    },

    /// Camera fitting failed.
    #[error("camera fit for `{camera}`: {problem}")]
    Fit {
        /// The camera being fitted.
        camera: String,
        /// Why.
        problem: FitProblem,
    },

    /// Arrow failed while building annotation batches.
    #[error("building annotation columns: {0}")]
    Arrow(#[from] arrow::error::ArrowError),
}

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

/// What is wrong with a step's `observation.state`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum StateProblem {
    /// The position is not finite or the orientation quaternion is zero.
    #[error("observation.state {0:?} has a non-finite position or a zero quaternion")]
    Pose([f32; 8]),
    /// The end-effector position is not finite.
    #[error("the end-effector position is not finite")]
    Position,
}

/// What is wrong with a point a method returned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PointProblem {
    /// The confidence is outside `[0, 1]`.
    #[error("confidence {0} is not in [0, 1]")]
    Confidence(f32),
    /// A coordinate is NaN or infinite.
    #[error("non-finite point ({x}, {y})")]
    NotFinite {
        /// x, pixels.
        x: f64,
        /// y, pixels.
        y: f64,
    },
}

/// What is wrong with an imported points file.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum ImportProblem {
    /// The extension names no format this crate reads.
    #[error("cannot tell the format from the extension: use .csv or .jsonl")]
    UnknownFormat,
    /// The file has no rows.
    #[error("no rows")]
    NoRows,
    /// The file as a whole cannot be read (no header, an unterminated quote, ...).
    #[error("{0}")]
    Unreadable(FileProblem),
    /// Rows are malformed: the first one's problem, then a few more by line.
    #[error(
        "{first}; {bad} of {total} rows are malformed{}{}{}",
        if also.is_empty() { "" } else { ", also " },
        also.iter().map(|(l, m)| format!("line {l}: {m}")).collect::<Vec<_>>().join("; "),
        if *more > 0 { format!(" and {more} more") } else { String::new() }
    )]
    Malformed {
        /// What is wrong with the first malformed row.
        first: Box<RowProblem>,
        /// Malformed rows.
        bad: usize,
        /// All rows.
        total: usize,
        /// (line, problem) of the next few malformed rows.
        also: Vec<(usize, RowProblem)>,
        /// Malformed rows not listed.
        more: usize,
    },
    /// No row names a frame of the dataset.
    #[error(
        "no row names a frame of dataset {} (is the file for another dataset?): {}",
        dataset.display(),
        report.describe()
    )]
    NoMatch {
        /// The dataset folder.
        dataset: PathBuf,
        /// How the rows matched.
        report: Box<crate::import::ImportReport>,
    },
    /// Rows match frames but none holds a point.
    #[error(
        "no matched row holds a point (every answer says there is no gripper): {}",
        report.describe()
    )]
    NoPoint {
        /// How the rows matched.
        report: Box<crate::import::ImportReport>,
    },
}

/// What is wrong with one frame's image.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImageProblem {
    /// The step stores no image bytes for the camera.
    #[error("no stored image")]
    Missing,
    /// The bytes are not an image the decoder reads.
    #[error("cannot decode the image")]
    Decode(#[source] image::ImageError),
}

/// How a finished episode's file of an earlier run differs from this run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum StaleProblem {
    /// It holds another episode or another number of frames.
    #[error(
        "holds {found_frames} frames of episode {found}, expected {frames} of episode {episode}"
    )]
    Frames {
        /// The episode it holds.
        found: i64,
        /// The frames it holds.
        found_frames: usize,
        /// The episode expected.
        episode: i64,
        /// The frames expected.
        frames: i64,
    },
    /// It was made for another camera or with another method.
    #[error("another camera or method")]
    Settings,
    /// It has no quality record.
    #[error("no quality record")]
    NoQuality,
    /// Its quality record is of another episode.
    #[error("quality record of another episode")]
    OtherQuality,
}

/// What is wrong with the shard folders of a sharded run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MergeProblem {
    /// There are no shard folders.
    #[error("no shard folders (shard-IIIII-of-NNNNN)")]
    NoShards,
    /// Shard folders of runs with different shard counts are present.
    #[error("shard folders of different runs: counts {counts:?}")]
    MixedCounts {
        /// The shard counts found.
        counts: Vec<usize>,
    },
    /// Some shards are missing.
    #[error("shards {missing:?} of {count} are missing")]
    Missing {
        /// The missing shards (0-based).
        missing: Vec<usize>,
        /// Shards of the run.
        count: usize,
    },
    /// A shard folder's `shard.json` describes another shard.
    #[error("{} describes shard {index}/{count}", path.display())]
    WrongShard {
        /// The shard folder.
        path: PathBuf,
        /// The shard it describes.
        index: usize,
        /// The shard count it describes.
        count: usize,
    },
    /// A shard was run on another episode selection.
    #[error("shard {index}/{count} was run on another episode selection")]
    OtherSelection {
        /// The shard.
        index: usize,
        /// Shards of the run.
        count: usize,
    },
    /// A shard was run with other settings.
    #[error("shard {index}/{count} was run with other settings (method, K, camera or thresholds)")]
    OtherSettings {
        /// The shard.
        index: usize,
        /// Shards of the run.
        count: usize,
    },
    /// An episode is in more than one shard.
    #[error("episode {0} is in more than one shard")]
    Duplicate(i64),
    /// The shards hold another number of episodes than the selection.
    #[error("the shards hold {held} episodes, the selection has {selected}")]
    Coverage {
        /// Episodes the shards hold.
        held: usize,
        /// Episodes of the selection.
        selected: usize,
    },
    /// A shard's episodes ended early.
    #[error("shard {shard} ended before episode {episode}")]
    EndedEarly {
        /// The shard.
        shard: usize,
        /// The episode expected next.
        episode: i64,
    },
    /// A shard's episodes are out of order.
    #[error("shard {shard}: expected episode {expected}, found {found}")]
    Order {
        /// The shard.
        shard: usize,
        /// The episode expected.
        expected: i64,
        /// The episode found.
        found: i64,
    },
}

/// Why a camera fit failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FitProblem {
    /// The points and the pixels differ in number.
    #[error("points and pixels differ in number")]
    CountMismatch,
    /// Too few correspondences for the fit.
    #[error(
        "{found} correspondences; at least {needed} pointed frames are needed {}",
        if *intrinsics_known { "with known intrinsics" } else { "without intrinsics" }
    )]
    TooFewPoints {
        /// Correspondences given.
        found: usize,
        /// Correspondences needed.
        needed: usize,
        /// Whether the intrinsics were known (only the pose fitted).
        intrinsics_known: bool,
    },
    /// The end-effector positions do not span the space the fit needs.
    #[error(
        "the end-effector positions are (nearly) {}",
        if *intrinsics_known {
            "collinear; a camera cannot be fitted"
        } else {
            "collinear or coplanar; a camera cannot be fitted without intrinsics"
        }
    )]
    Degenerate {
        /// Whether the intrinsics were known (only the pose fitted).
        intrinsics_known: bool,
    },
    /// The known intrinsics are invalid.
    #[error("the known intrinsics are invalid")]
    Intrinsics(#[source] tracekit_schema::Error),
    /// RANSAC found no pose for known intrinsics.
    #[error("no pose explains the points (RANSAC found none)")]
    NoPose,
    /// Too few points agree with the best pose.
    #[error("too few points agree with any pose")]
    TooFewInliers,
    /// RANSAC found no full camera.
    #[error("no camera explains the points (RANSAC found no model)")]
    NoModel,
    /// An episode to project was not part of the fit.
    #[error("episode {0} was not part of the fit")]
    EpisodeNotFitted(i64),
}

/// Why an imported points file as a whole cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum FileProblem {
    /// A CSV file without even a header line.
    #[error("empty file")]
    Empty,
    /// The CSV header lacks a column every row needs.
    #[error("the header has no `{column}` column (it has: {})", header.join(", "))]
    NoColumn {
        /// The column (`episode`, `frame`; `_index` names are accepted too).
        column: &'static str,
        /// The header's columns, lower case.
        header: Vec<String>,
    },
    /// A quoted CSV field is never closed.
    #[error("unterminated quoted field")]
    UnterminatedQuote,
}

/// What is wrong with one row of an imported points file.
#[derive(Debug, Clone, thiserror::Error)]
#[non_exhaustive]
pub enum RowProblem {
    /// A JSON Lines row does not parse.
    #[error("not JSON: {0}")]
    NotJson(#[source] std::sync::Arc<serde_json::Error>),
    /// A JSON Lines row is not an object.
    #[error("not a JSON object")]
    NotObject,
    /// A CSV row has another number of fields than the header.
    #[error("{fields} fields, the header has {header}")]
    FieldCount {
        /// Fields of the row.
        fields: usize,
        /// Columns of the header.
        header: usize,
    },
    /// The row names no episode.
    #[error("no episode")]
    NoEpisode,
    /// The row names no frame.
    #[error("no frame (an integer frame_index)")]
    NoFrame,
    /// The frame is not an integer.
    #[error("frame \"{text}\" is not an integer")]
    Frame {
        /// The field's text.
        text: String,
    },
    /// A numeric field (`x`, `y`, `score`, `confidence`) is not a number.
    #[error("{field} \"{text}\" is not a number")]
    Number {
        /// The field.
        field: &'static str,
        /// Its text.
        text: String,
    },
    /// `x` or `y` is NaN or infinite.
    #[error("x, y are not finite")]
    NotFinite,
    /// Only one of `x` and `y` is given.
    #[error("x and y go together")]
    HalfPoint,
    /// The score is NaN or infinite.
    #[error("score is not finite")]
    Score,
    /// The row's model answer holds a point tag that does not parse.
    #[error("{0}")]
    Answer(AnswerProblem),
}

/// What is wrong with the point tag of a Molmo / Molmo2 answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AnswerProblem {
    /// A coordinate attribute is not a number.
    #[error("attribute {name}=\"{value}\" is not a number")]
    Attribute {
        /// The attribute (`x`, `y1`, ...).
        name: &'static str,
        /// Its text.
        value: String,
    },
    /// The point is NaN or infinite.
    #[error("the point is not finite")]
    NotFinite,
    /// A `<point>` / `<points>` tag has neither x/y attributes nor `coords`.
    #[error("<{tag}> tag without x/y or coords")]
    NoCoordinates {
        /// The tag's name.
        tag: String,
    },
    /// A `coords` value is not a number.
    #[error("coords value \"{text}\" is not a number")]
    CoordsValue {
        /// The value's text.
        text: String,
    },
    /// A `coords` group is not an optional frame id followed by (index x y) triples.
    #[error("coords \"{group}\" is not [frame] followed by (index x y) triples")]
    CoordsShape {
        /// The group's text.
        group: String,
    },
    /// A `coords` point lies outside Molmo2's 0..1000 scale.
    #[error("coords point ({x}, {y}) is outside 0..1000")]
    CoordsRange {
        /// x, on 0..1000.
        x: f64,
        /// y, on 0..1000.
        y: f64,
    },
}
