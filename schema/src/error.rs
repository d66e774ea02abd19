//! Errors of the data model: every variant names the file (and where it helps, the episode,
//! frame or column) so that a user can act on it.

use std::path::PathBuf;

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// What can go wrong reading, writing or interpreting a tracekit dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file or folder could not be opened, created, read, written, renamed or removed. The
    /// message names the file and the action; the operating system's error is the source
    /// (printed after it by `{:#}`).
    #[error("{}: {action}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done (`opening`, `creating`, `renaming`, ...).
        action: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A Parquet file could not be read or written.
    #[error("{path}: not a readable Parquet file: {source}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// The Parquet library's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// An Arrow table could not be built or converted.
    #[error("{path}: {source}")]
    Arrow {
        /// The file the table belongs to.
        path: PathBuf,
        /// Arrow's error.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A JSON file could not be parsed or serialised.
    #[error("{path}: invalid JSON: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// A column is missing or is not what dataset format v1 says.
    #[error("{path}: column `{column}`: {problem}")]
    Column {
        /// The Parquet file.
        path: PathBuf,
        /// The column.
        column: String,
        /// What is wrong (boxed: the error stays small).
        problem: Box<ColumnProblem>,
    },
    /// The folder is not a dataset, or its `dataset.json` does not describe one.
    #[error("{path}: not a tracekit dataset ({problem})")]
    NotADataset {
        /// The dataset folder or `dataset.json`.
        path: PathBuf,
        /// What is missing or wrong.
        problem: DatasetProblem,
    },
    /// A new dataset was to be written where one already is.
    #[error("{path}: a dataset already exists here (resume it or choose another output)")]
    DatasetExists {
        /// The dataset folder.
        path: PathBuf,
    },
    /// A file names another format, or a version this build does not read.
    #[error(
        "{path}: format {found:?} version {version} is not supported (expected {expected:?} version {expected_version})"
    )]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
        /// The format name the file gives.
        found: String,
        /// The version the file gives.
        version: u32,
        /// The format name expected.
        expected: &'static str,
        /// The version this build reads.
        expected_version: u32,
    },
    /// An episode cannot be written or read as it is.
    #[error("episode {episode}: {problem}")]
    Episode {
        /// The episode.
        episode: i64,
        /// What is wrong.
        problem: EpisodeProblem,
    },
    /// The episode index is not among the dataset's episodes.
    #[error("no episode {episode} in the dataset")]
    NoSuchEpisode {
        /// The episode asked for.
        episode: i64,
    },
    /// A pose has a non-finite value or a quaternion that is not a unit one.
    #[error("invalid pose: {0}")]
    InvalidPose(PoseProblem),
    /// A camera's size or intrinsics cannot project.
    #[error("invalid camera: {0}")]
    InvalidCamera(CameraProblem),
    /// An episode selection (`3`, `0..4`, `5..`) could not be parsed.
    #[error("episode selection `{spec}`: {problem}")]
    EpisodeSpec {
        /// The selection as given.
        spec: String,
        /// What is wrong.
        problem: EpisodeSpecProblem,
    },
    /// An episode selection names an episode the dataset does not have.
    #[error("no episode {episode} (the dataset has {count} episodes: 0..{count})")]
    EpisodeOutOfRange {
        /// The episode.
        episode: i64,
        /// Episodes of the dataset.
        count: u64,
    },
    /// A shard (`I/N`) could not be parsed.
    #[error("shard `{spec}`: {problem}")]
    ShardSpec {
        /// The shard as given.
        spec: String,
        /// What is wrong.
        problem: ShardSpecProblem,
    },
    /// The shards of a sharded run cannot be merged.
    #[error("{}: cannot merge the shards: {problem}", dir.display())]
    Merge {
        /// The merge's output folder (or the shard's folder the problem is in).
        dir: PathBuf,
        /// What is wrong (boxed: the largest of the kinds).
        problem: Box<MergeProblem>,
    },
    /// A shard's folder holds a shard begun by another plan (other inputs or options).
    #[error(
        "{} was begun with {diff} than now; run the same command as before, or remove the folder",
        dir.display()
    )]
    ShardPlanChanged {
        /// The shard's folder.
        dir: PathBuf,
        /// What differs.
        diff: crate::sharding::PlanDiff,
    },
    /// A shard plan names one input twice.
    #[error("input {input} is given twice")]
    DuplicateInput {
        /// The input.
        input: String,
    },
    /// A shard of a sharded run has not finished, so the run cannot be merged yet.
    #[error(
        "{}: cannot merge the shards: shard {shard} ({}) is not finished",
        dir.display(),
        shard_dir.display()
    )]
    ShardNotFinished {
        /// The merge's output folder.
        dir: PathBuf,
        /// The shard.
        shard: crate::sharding::Shard,
        /// The shard's folder.
        shard_dir: PathBuf,
    },
    /// A task chosen to be unseen has fewer successful episodes than a split's minimum.
    #[error(
        "unseen task {task:?} has {demos} successful episodes, fewer than the minimum of {min_demos}"
    )]
    UnseenTaskTooSmall {
        /// The task's language label.
        task: String,
        /// Its successful episodes.
        demos: usize,
        /// The minimum ([`crate::shards::SplitOptions::min_demos`]).
        min_demos: usize,
    },
    /// An annotations folder contradicts its own `annotation.json` (an interrupted or older
    /// run).
    #[error("{}: {problem}", path.display())]
    Annotations {
        /// `annotation.json`, or the file it does not match.
        path: PathBuf,
        /// What is wrong.
        problem: AnnotationsProblem,
    },
    /// Tasks and episodes cannot be split as asked.
    #[error("{0}")]
    Split(SplitProblem),
    /// A `splits.json` is inconsistent in itself (edited by hand, or from an older dataset).
    #[error("{}: {problem}", path.display())]
    Splits {
        /// The `splits.json`.
        path: PathBuf,
        /// What is wrong.
        problem: SplitsProblem,
    },
    /// An export's `manifest.json` or `stats.json` contradicts itself.
    #[error("{}: {problem}", path.display())]
    Shards {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: ShardsProblem,
    },
    /// The library was called out of order by its caller (an episode pushed to before it was
    /// begun, a writer used after it finished): a bug of the calling code, not of the data.
    #[error("{what}")]
    Misuse {
        /// Which call, and what was out of order.
        what: &'static str,
    },
}

/// The error and its sources as one line, `: ` between them, as the command line prints
/// errors: a source whose text ends the message already (`{path}: {source}`) is not
/// repeated. For reports that hold text and for advice that follows the whole chain.
pub fn chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(e) = source {
        let part = e.to_string();
        // A message that already ends with its source's text (`{path}: {source}`) is not
        // followed by that text a second time.
        if !text.ends_with(&part) {
            text.push_str(": ");
            text.push_str(&part);
        }
        source = e.source();
    }
    text
}

impl Error {
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
        source: std::io::Error,
    ) -> Self {
        Error::Io {
            path: path.into(),
            action,
            source,
        }
    }
    pub(crate) fn parquet(path: impl Into<PathBuf>, source: parquet::errors::ParquetError) -> Self {
        Error::Parquet {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn arrow(path: impl Into<PathBuf>, source: arrow::error::ArrowError) -> Self {
        Error::Arrow {
            path: path.into(),
            source,
        }
    }
    pub(crate) fn column(
        path: impl Into<PathBuf>,
        column: impl Into<String>,
        problem: ColumnProblem,
    ) -> Self {
        Error::Column {
            path: path.into(),
            column: column.into(),
            problem: Box::new(problem),
        }
    }
    pub(crate) fn misuse(what: &'static str) -> Self {
        Error::Misuse { what }
    }
}

/// What is wrong with a column ([`Error::Column`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ColumnProblem {
    /// The file has no such column.
    #[error("is missing")]
    Missing,
    /// The step table has no such column.
    #[error("no such column in the step table")]
    NotInStepTable,
    /// The step table lacks a column every step has.
    #[error("missing from the step table")]
    MissingFromStepTable,
    /// The column is missing, or its type is not the expected one.
    #[error("missing or of the wrong type")]
    MissingOrWrongType,
    /// The column is not of the type format v1 gives it.
    #[error("not {expected}")]
    NotOfType {
        /// The type expected (`int64`, `a fixed-size list`, ...).
        expected: &'static str,
    },
    /// The column's type differs from the one format v1 gives it.
    #[error("has type {found}, expected {expected}")]
    Type {
        /// The column's type.
        found: arrow::datatypes::DataType,
        /// The type of format v1.
        expected: arrow::datatypes::DataType,
    },
    /// A struct column lacks one of its fields.
    #[error("no {kind} `{field}` field")]
    NoField {
        /// The field.
        field: &'static str,
        /// Its type (`binary`, `string`).
        kind: &'static str,
    },
    /// A fixed-size list has another width than expected.
    #[error("has {found} values per row, expected {expected}")]
    Width {
        /// Values per row in the file.
        found: usize,
        /// Values per row of format v1.
        expected: usize,
    },
    /// A list's values are not of the expected type.
    #[error("values of the wrong type")]
    ValueType,
    /// A list of booleans holds something else.
    #[error("values are not booleans")]
    NotBooleans,
    /// A table's rows of an episode are not its frames `0..n` in order.
    #[error(
        "{table}: episode {episode} rows are not frames 0..{frames} in order (row {row} is episode {row_episode} frame {row_frame})"
    )]
    FramesOutOfOrder {
        /// The table (`annotations/points.parquet`, ...).
        table: &'static str,
        /// The episode.
        episode: i64,
        /// Its rows.
        frames: usize,
        /// The first row out of place.
        row: usize,
        /// That row's episode.
        row_episode: i64,
        /// That row's frame.
        row_frame: i64,
    },
    /// A steps part's row group holds other than exactly one episode.
    #[error("row group {group} does not hold exactly one episode")]
    GroupNotOneEpisode {
        /// The row group.
        group: usize,
    },
    /// A steps part has no rows of an episode that `episodes.parquet` places there.
    #[error("no rows of episode {episode} ({episode_source})")]
    NoRowsOfEpisode {
        /// The episode.
        episode: i64,
        /// The recording it came from.
        episode_source: String,
    },
    /// A row group reads as no rows at all.
    #[error("row group {group} is empty")]
    EmptyRowGroup {
        /// The row group.
        group: usize,
    },
    /// A row group has fewer rows than its metadata says.
    #[error("row group {group}: read {read} of {rows} rows")]
    ShortRowGroup {
        /// The row group.
        group: usize,
        /// Rows read.
        read: usize,
        /// Rows its metadata gives.
        rows: usize,
    },
}

/// Why a folder is not a usable dataset ([`Error::NotADataset`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetProblem {
    /// The folder has no `dataset.json`.
    #[error("no {}", crate::format::DATASET_JSON)]
    NoDatasetJson,
    /// A table the dataset needs is missing.
    #[error("{} is missing", file.display())]
    MissingFile {
        /// The file.
        file: PathBuf,
    },
    /// A run adding to an existing dataset records other cameras than it has.
    #[error("the existing dataset has other cameras than this run: choose another output")]
    OtherCameras,
    /// The frame rate is zero, negative or not a number.
    #[error("fps {fps} is not a positive number")]
    Fps {
        /// The frame rate given.
        fps: f64,
    },
    /// The state has other than 8 names.
    #[error("{found} state names, expected {}", crate::format::STATE_DIM)]
    StateNames {
        /// Names given.
        found: usize,
    },
    /// The action has other than 7 names.
    #[error("{found} action names, expected {}", crate::format::ACTION_DIM)]
    ActionNames {
        /// Names given.
        found: usize,
    },
    /// A camera's calibration cannot project.
    #[error("camera {camera}: invalid camera: {problem}")]
    Calibration {
        /// The camera.
        camera: String,
        /// What is wrong with it (boxed: the error stays small).
        problem: Box<CameraProblem>,
    },
}

/// Why an episode cannot be written or read ([`Error::Episode`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeProblem {
    /// The episode has no steps.
    #[error("{episode_source}: no steps")]
    NoSteps {
        /// The recording it came from.
        episode_source: String,
    },
    /// A step has another number of images than the dataset has cameras.
    #[error("{episode_source}: step {step} has {images} images, the dataset has {cameras} cameras")]
    ImageCount {
        /// The recording it came from.
        episode_source: String,
        /// The step (within the rows being written).
        step: usize,
        /// Its images.
        images: usize,
        /// The dataset's cameras.
        cameras: usize,
    },
    /// A step's joint count is not that of `joint_names`.
    #[error("{episode_source}: step {step}: joint count does not match joint_names")]
    JointCount {
        /// The recording it came from.
        episode_source: String,
        /// The step (within the rows being written).
        step: usize,
    },
    /// The steps do not make a table of the dataset's step schema.
    #[error("{episode_source}: cannot build the step table: {error}")]
    StepTable {
        /// The recording it came from.
        episode_source: String,
        /// Arrow's error, shown in the message.
        error: arrow::error::ArrowError,
    },
    /// Steps copied from another dataset do not fit this one's step schema.
    #[error("{episode_source}: its steps do not fit this dataset: {error}")]
    StepsDoNotFit {
        /// The recording it came from.
        episode_source: String,
        /// Arrow's error, shown in the message.
        error: arrow::error::ArrowError,
    },
    /// Points, confidences and filled flags have different lengths.
    #[error("{points} points, {confidences} confidences, {filled} filled flags")]
    PointArrays {
        /// Points.
        points: usize,
        /// Confidences.
        confidences: usize,
        /// Filled flags.
        filled: usize,
    },
    /// The trace arrays do not hold K points per step.
    #[error("inconsistent trace arrays for K = {k}")]
    TraceArrays {
        /// Points per trace.
        k: usize,
    },
    /// Annotations were written out of order, or their parts disagree.
    #[error(
        "annotations must be written once per episode, in increasing order, with points, traces and quality of the same episode and K"
    )]
    AnnotationOrder,
}

/// Why a pose is rejected ([`Error::InvalidPose`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PoseProblem {
    /// A position or quaternion value is NaN or infinite.
    #[error("non-finite value in position {position:?} / quaternion {xyzw:?}")]
    NonFinite {
        /// The position.
        position: [f64; 3],
        /// The quaternion, xyzw.
        xyzw: [f64; 4],
    },
    /// The quaternion is not a unit one.
    #[error("quaternion {xyzw:?} has norm {norm:.6}, not 1")]
    NotUnit {
        /// The quaternion, xyzw.
        xyzw: [f64; 4],
        /// Its norm.
        norm: f64,
    },
}

/// Why a camera cannot project ([`Error::InvalidCamera`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CameraProblem {
    /// An empty image, a non-finite intrinsic or a focal length that is not positive.
    #[error("{width}x{height} with fx={fx} fy={fy} cx={cx} cy={cy}")]
    Unusable {
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
        /// Focal length x, pixels.
        fx: f64,
        /// Focal length y, pixels.
        fy: f64,
        /// Principal point x, pixels.
        cx: f64,
        /// Principal point y, pixels.
        cy: f64,
    },
}

/// Why an episode selection cannot be parsed ([`Error::EpisodeSpec`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EpisodeSpecProblem {
    /// A bound is not a number.
    #[error("{text:?} is not an episode index")]
    NotAnIndex {
        /// The text.
        text: String,
    },
    /// A bound is negative.
    #[error("episode indices start at 0")]
    Negative,
    /// Two commas with nothing between.
    #[error("empty item")]
    EmptyItem,
    /// A range whose end is not after its start.
    #[error("range {range:?} is empty")]
    EmptyRange {
        /// The range as given.
        range: String,
    },
}

/// Why a shard (`I/N`) cannot be parsed ([`Error::ShardSpec`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ShardSpecProblem {
    /// No `/`.
    #[error("expected I/N, e.g. 0/4")]
    NoSlash,
    /// The index is not a number.
    #[error("`{text}` is not a shard number")]
    NotAnIndex {
        /// The text.
        text: String,
    },
    /// The count is not a number.
    #[error("`{text}` is not a shard count")]
    NotACount {
        /// The text.
        text: String,
    },
    /// The count is 0.
    #[error("the shard count must be at least 1")]
    ZeroCount,
    /// The index is not below the count.
    #[error(
        "the shard index counts from 0 and must be below the count (0/{count}..{}/{count})",
        count - 1
    )]
    IndexTooLarge {
        /// The count.
        count: usize,
    },
}

/// Why the shards of a sharded convert cannot be merged ([`Error::Merge`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MergeProblem {
    /// The output already holds a dataset (`None`: one whose episodes cannot be read).
    #[error(
        "it already holds a dataset ({} episodes); merge into a new output",
        episodes.map_or_else(|| "an unreadable number of".to_string(), |n| n.to_string())
    )]
    HoldsDataset {
        /// Its episodes.
        episodes: Option<usize>,
    },
    /// `steps/` or `annotations/` is there without `dataset.json`.
    #[error("{} exists without {}; remove it", path.display(), crate::format::DATASET_JSON)]
    Leftover {
        /// The folder.
        path: PathBuf,
    },
    /// No shard folders.
    #[error(
        "no shard folders ({}/{}-IIIII-of-NNNNN) to merge",
        crate::merge::SHARDS_DIR,
        crate::merge::CONVERT_PREFIX
    )]
    NoShardFolders,
    /// Shard folders of runs with different shard counts.
    #[error("shard folders of runs with different shard counts {counts:?}; remove the stale ones")]
    MixedCounts {
        /// The counts found.
        counts: std::collections::BTreeSet<usize>,
    },
    /// Shards of the run have no folder.
    #[error(
        "shard(s) {} missing (no {}/{}-IIIII-of-{count:05} folder): run them first",
        shards.iter().map(ToString::to_string).collect::<Vec<_>>().join(", "),
        crate::merge::SHARDS_DIR,
        crate::merge::CONVERT_PREFIX
    )]
    MissingShards {
        /// The shards missing.
        shards: Vec<crate::sharding::Shard>,
        /// The run's shard count.
        count: usize,
    },
    /// A shard's part is not whole (a power cut after the shard finished): the shard is to
    /// be run again, which converts its episodes again.
    #[error(
        "shard {shard} ({}): {file} is not whole ({problem}); run the shard again \
         (--shard {}/{}), then merge",
        shard_dir.display(),
        shard.index,
        shard.count
    )]
    PartNotWhole {
        /// The shard.
        shard: crate::sharding::Shard,
        /// The shard's folder.
        shard_dir: PathBuf,
        /// The part, relative to the shard's folder.
        file: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A shard folder has no `shard.json`.
    #[error(
        "shard {shard} ({}) has no {}: it was not made by a sharded convert, or it has not started",
        shard_dir.display(),
        crate::sharding::SHARD_JSON
    )]
    NoPlan {
        /// The shard.
        shard: crate::sharding::Shard,
        /// Its folder.
        shard_dir: PathBuf,
    },
    /// A shard folder's `shard.json` describes another shard.
    #[error("{} describes shard {found}", path.display())]
    WrongShard {
        /// The `shard.json`.
        path: PathBuf,
        /// The shard it describes.
        found: crate::sharding::Shard,
    },
    /// Two shards were made by different plans.
    #[error(
        "shard {shard} was made with {diff} than shard {first}: run every shard with the same inputs and options"
    )]
    DifferentPlans {
        /// The shard.
        shard: crate::sharding::Shard,
        /// What differs.
        diff: crate::sharding::PlanDiff,
        /// The shard it differs from.
        first: crate::sharding::Shard,
    },
    /// No shard converted any episode.
    #[error("no shard converted any episode (every input failed or was left out)")]
    NoEpisodes,
    /// A shard's `episodes.parquet` is not numbered `0..n`.
    #[error(
        "shard {shard}: {} is not numbered 0..{episodes}",
        crate::format::EPISODES_FILE
    )]
    Numbering {
        /// The shard.
        shard: crate::sharding::Shard,
        /// Its episodes.
        episodes: usize,
    },
    /// A shard's episode has a task its `tasks.parquet` lacks.
    #[error(
        "shard {shard}: episode {episode} has task {task_index} which {} lacks",
        crate::format::TASKS_FILE
    )]
    UnknownTask {
        /// The shard.
        shard: crate::sharding::Shard,
        /// The episode.
        episode: usize,
        /// Its task index.
        task_index: i64,
    },
    /// A shard's episode comes from a recording the run was not given.
    #[error(
        "shard {shard}: episode {episode} comes from {episode_source}, which is not an input of the run"
    )]
    NotAnInput {
        /// The shard.
        shard: crate::sharding::Shard,
        /// The episode.
        episode: i64,
        /// The recording it names.
        episode_source: String,
    },
    /// A shard's episode comes from an input another shard converts.
    #[error(
        "shard {shard}: episode {episode} comes from {episode_source}, an input of another shard"
    )]
    OtherShardsInput {
        /// The shard.
        shard: crate::sharding::Shard,
        /// The episode.
        episode: i64,
        /// The recording it names.
        episode_source: String,
    },
    /// Two shards recorded different rigs.
    #[error(
        "shard {shard} has cameras {cameras:?} (joints {joints:?}), shard {first} has {first_cameras:?} (joints {first_joints:?}): recordings of different rigs go into different datasets"
    )]
    DifferentRigs {
        /// The shard.
        shard: crate::sharding::Shard,
        /// Its cameras.
        cameras: Vec<String>,
        /// Its joint count.
        joints: Option<usize>,
        /// The shard it differs from.
        first: crate::sharding::Shard,
        /// That shard's cameras.
        first_cameras: Vec<String>,
        /// That shard's joint count.
        first_joints: Option<usize>,
    },
    /// An episode's length in `episodes.parquet` differs from its rows.
    #[error(
        "episode {episode} ({episode_source}) has {length} steps in {} but {rows} in {steps_file}",
        crate::format::EPISODES_FILE
    )]
    Length {
        /// The episode.
        episode: i64,
        /// The recording it came from.
        episode_source: String,
        /// Its length in `episodes.parquet`.
        length: i64,
        /// Its rows in the part.
        rows: usize,
        /// The part.
        steps_file: String,
    },
    /// Some shards were annotated, others not.
    #[error("shard {bare} has no (finished) annotations but shard {annotated} has")]
    PartlyAnnotatedRun {
        /// A shard without annotations.
        bare: crate::sharding::Shard,
        /// A shard with.
        annotated: crate::sharding::Shard,
    },
    /// A shard's annotations cannot be read.
    #[error("shard {shard}: its annotations cannot be read: {error}")]
    UnreadableAnnotations {
        /// The shard.
        shard: crate::sharding::Shard,
        /// Why, shown in the message.
        error: Box<Error>,
    },
    /// A shard's annotations do not cover all its episodes.
    #[error("shard {shard}: its annotations cover {covered} of its {episodes} episodes")]
    PartlyAnnotatedShard {
        /// The shard.
        shard: crate::sharding::Shard,
        /// Episodes annotated.
        covered: usize,
        /// Its episodes.
        episodes: usize,
    },
    /// Two shards were annotated with different settings.
    #[error(
        "shards {first} and {shard} were annotated with other settings (method, K, camera, thresholds, or a camera fitted per shard)"
    )]
    AnnotationSettings {
        /// The first shard.
        first: crate::sharding::Shard,
        /// The shard that differs.
        shard: crate::sharding::Shard,
    },
    /// A shard has no annotations for an episode being merged.
    #[error("no annotations for episode {episode}")]
    NoAnnotations {
        /// The shard's episode.
        episode: usize,
    },
    /// A shard's annotations are not in the order its episodes are merged.
    #[error(
        "annotations of episode {found} come where episode {expected} is merged (the shard's episodes are not in input order)"
    )]
    AnnotationOrder {
        /// The episode the annotations are of.
        found: i64,
        /// The shard's episode being merged.
        expected: usize,
    },
}

/// What contradicts `annotation.json` ([`Error::Annotations`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AnnotationsProblem {
    /// A trace of fewer than 2 points.
    #[error("k = {k} (a trace has at least 2 points)")]
    TooFewPoints {
        /// Points per trace it gives.
        k: usize,
    },
    /// `annotation.json` does not list one of the annotation files.
    #[error("does not list {name}")]
    Unlisted {
        /// The file's name.
        name: &'static str,
    },
    /// A file's size differs from the one `annotation.json` records.
    #[error(
        "{bytes} bytes but {} says {recorded} (an interrupted run?)",
        crate::annotations::META_NAME
    )]
    Size {
        /// The file's size.
        bytes: u64,
        /// The size recorded.
        recorded: u64,
    },
    /// A file has fewer rows than `annotation.json` lists.
    #[error("fewer rows than {} lists", crate::annotations::META_NAME)]
    FewerRows,
}

/// Why tasks and episodes cannot be split as asked ([`Error::Split`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SplitProblem {
    /// `tasks.parquet` lists a task index twice.
    #[error("{}: task index {task_index} appears twice", crate::format::TASKS_FILE)]
    TaskTwice {
        /// The task index.
        task_index: i64,
    },
    /// An episode's task is not in `tasks.parquet`.
    #[error(
        "{}: episode {episode} has task index {task_index}, which {} does not list",
        crate::format::EPISODES_FILE,
        crate::format::TASKS_FILE
    )]
    UnknownTask {
        /// The episode.
        episode: i64,
        /// Its task index.
        task_index: i64,
    },
    /// A task asked to be unseen is not a task of the dataset.
    #[error("unseen task {label:?} is not in {}", crate::format::TASKS_FILE)]
    UnknownUnseenTask {
        /// The label asked for.
        label: String,
    },
    /// The unseen fraction is outside [0, 1).
    #[error("unseen fraction {fraction} is not in [0, 1)")]
    UnseenFraction {
        /// The fraction asked for.
        fraction: f64,
    },
    /// The validation fraction is outside [0, 1).
    #[error("validation fraction {fraction} is not in [0, 1)")]
    ValFraction {
        /// The fraction asked for.
        fraction: f64,
    },
    /// As many unseen tasks asked for as there are eligible tasks, or more.
    #[error(
        "{asked} unseen tasks asked for, but only {eligible} tasks have at least {min_demos} successful episodes (at least one must stay seen)"
    )]
    TooManyUnseen {
        /// Unseen tasks asked for.
        asked: usize,
        /// Tasks with enough successful episodes.
        eligible: usize,
        /// The minimum of successful episodes.
        min_demos: usize,
    },
    /// The computed split is inconsistent (a bug of the split itself).
    #[error("{0}")]
    Inconsistent(SplitsProblem),
}

/// What is inconsistent in a split ([`Error::Splits`], [`crate::shards::Splits::check`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SplitsProblem {
    /// A task is both seen and unseen.
    #[error("task {task:?} is both seen and unseen")]
    SeenAndUnseen {
        /// The task's label.
        task: String,
    },
    /// An episode list is not sorted and unique.
    #[error("{list}_episodes is not sorted and unique")]
    NotSorted {
        /// The list (`train`, `val`, `unseen`).
        list: &'static str,
    },
    /// An episode is in more than one split.
    #[error("episode {episode} is in more than one split")]
    InSeveralSplits {
        /// The episode.
        episode: i64,
    },
    /// The episode lists are not those of the task lists.
    #[error("the episode lists do not match the task lists")]
    ListsDiffer,
}

/// What contradicts itself in an export's `manifest.json` or `stats.json` ([`Error::Shards`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ShardsProblem {
    /// An episode's rows do not start where the previous episode's end.
    #[error("shard {file} episode {episode} starts at row {row_start} (expected {expected})")]
    RowStart {
        /// The shard file.
        file: String,
        /// The episode.
        episode: i64,
        /// The row it starts at.
        row_start: u64,
        /// The row it should start at.
        expected: u64,
    },
    /// A shard's rows are not those its episodes cover.
    #[error("shard {file} has {rows} rows but its episodes cover {covered}")]
    Rows {
        /// The shard file.
        file: String,
        /// Its rows.
        rows: u64,
        /// Rows its episodes cover.
        covered: u64,
    },
    /// A feature's statistics have different lengths.
    #[error("feature {feature:?} has statistics of different lengths")]
    StatLengths {
        /// The feature.
        feature: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chain_does_not_repeat_a_source_the_message_ends_with() {
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "gone");
        // `{path}: {source}` with the source chained as well.
        #[derive(Debug)]
        struct Repeats(std::io::Error);
        impl std::fmt::Display for Repeats {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                write!(f, "x.mcap: {}", self.0)
            }
        }
        impl std::error::Error for Repeats {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.0)
            }
        }
        assert_eq!(chain(&Repeats(io())), "x.mcap: gone");
        assert_eq!(
            chain(&Error::io("reading", "x.json", io())),
            "x.json: reading: gone"
        );
    }
}
