//! Errors of the export: every variant names the file, episode, frame or camera a user has to
//! look at, and keeps the error it came from as its source. Messages never name command-line
//! flags; a command line adds its own hints by matching the variant.

use std::path::PathBuf;

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// An error of a video encoder (see [`crate::VideoEncoder`]), kept as the source.
pub type VideoError = Box<dyn std::error::Error + Send + Sync>;

/// What can go wrong planning or writing an export.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Reading the dataset, its annotations or its splits, or writing a metadata file.
    #[error(transparent)]
    Schema(#[from] tracekit_schema::Error),
    /// The dataset could not be opened.
    #[error("opening dataset {}", path.display())]
    OpenDataset {
        /// The dataset folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: tracekit_schema::Error,
    },
    /// `splits.json` or the annotations could not be read.
    #[error("reading {}", path.display())]
    Read {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        #[source]
        source: tracekit_schema::Error,
    },
    /// An episode's steps could not be read.
    #[error("reading episode {episode}")]
    ReadEpisode {
        /// The episode.
        episode: i64,
        /// Why.
        #[source]
        source: tracekit_schema::Error,
    },
    /// An episode's traces could not be read.
    #[error("reading traces of episode {episode}")]
    ReadTraces {
        /// The episode.
        episode: i64,
        /// Why.
        #[source]
        source: tracekit_schema::Error,
    },
    /// A file or folder could not be created, written, renamed or removed.
    #[error("{}: {action}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done (`creating`, `renaming into place`, ...).
        action: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Writing a Parquet file failed.
    #[error("{}: writing Parquet", path.display())]
    Parquet {
        /// The file being written.
        path: PathBuf,
        /// The Parquet writer's error.
        #[source]
        source: parquet::errors::ParquetError,
    },
    /// Building the Arrow rows of an episode failed.
    #[error("episode {episode}: building its rows")]
    Rows {
        /// The dataset's episode index.
        episode: i64,
        /// Arrow's error.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A metadata table (tasks, episodes) could not be built.
    #[error("{}: building the table", path.display())]
    Table {
        /// The file it was meant for.
        path: PathBuf,
        /// Arrow's error.
        #[source]
        source: arrow::error::ArrowError,
    },
    /// A JSON file could not be serialised.
    #[error("{}: serialising JSON", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// serde_json's error.
        #[source]
        source: serde_json::Error,
    },
    /// `stats.json` or `manifest.json` could not be written.
    #[error("writing {file}")]
    Write {
        /// The file name.
        file: &'static str,
        /// Why.
        #[source]
        source: tracekit_schema::Error,
    },
    /// The dataset has no `splits.json`.
    #[error("{}: missing", path.display())]
    NoSplits {
        /// Where `splits.json` was looked for.
        path: PathBuf,
    },
    /// `splits.json` lists an episode the dataset does not have.
    #[error("{}: lists episode {episode}, which the dataset does not have", path.display())]
    SplitEpisodeMissing {
        /// `splits.json`.
        path: PathBuf,
        /// The episode it lists.
        episode: i64,
    },
    /// `splits.json` no longer matches the dataset (task or success of an episode changed).
    #[error("{}: episode {episode} (task {task}) does not match the dataset any more", path.display())]
    SplitsOutdated {
        /// `splits.json`.
        path: PathBuf,
        /// The episode.
        episode: i64,
        /// Its task index in the dataset.
        task: i64,
    },
    /// The chosen splits hold no episode.
    #[error("{}: no episodes to export", path.display())]
    NothingToExport {
        /// `splits.json`.
        path: PathBuf,
    },
    /// Traces were asked for but the dataset is not annotated.
    #[error("{}: the dataset has no annotations", path.display())]
    NoAnnotations {
        /// The annotations folder.
        path: PathBuf,
    },
    /// The traces refer to a camera the dataset does not describe.
    #[error("{}: traces refer to camera {camera:?}, which dataset.json does not have", path.display())]
    TraceCameraMissing {
        /// The annotations folder.
        path: PathBuf,
        /// The camera the traces name.
        camera: String,
    },
    /// The traces were computed for images of another size than the camera's.
    #[error(
        "{}: traces are for {}x{} images but camera {camera:?} is {}x{}",
        path.display(), traces.0, traces.1, image.0, image.1
    )]
    TraceImageSize {
        /// The annotations folder.
        path: PathBuf,
        /// The trace camera.
        camera: String,
        /// Width and height the traces were computed for.
        traces: (u32, u32),
        /// Width and height of the camera's frames.
        image: (u32, u32),
    },
    /// An exported episode has no traces, or not one per step.
    #[error("{}: episode {episode} has {found} traces but {steps} steps", path.display())]
    TraceCount {
        /// The traces file.
        path: PathBuf,
        /// The episode.
        episode: i64,
        /// Traces found (0 when the episode is not annotated).
        found: usize,
        /// Steps of the episode.
        steps: usize,
    },
    /// An episode without traces in an export with traces.
    #[error("episode {episode}: no traces")]
    MissingTraces {
        /// The episode.
        episode: i64,
    },
    /// The output image size is zero.
    #[error("the output image size must be at least 1 pixel")]
    ZeroImageSize,
    /// An episode's step columns are not what dataset format v1 says.
    #[error("{}: episode {episode}: {problem}", path.display())]
    Steps {
        /// The steps part file.
        path: PathBuf,
        /// The episode.
        episode: i64,
        /// What is wrong.
        problem: StepsProblem,
    },
    /// An image of an episode could not be decoded, cropped, re-encoded or has the wrong size.
    #[error(
        "{}episode {episode} frame {frame}: camera {camera}",
        path_prefix(path)
    )]
    Image {
        /// The steps part file, when the image came from one.
        path: Option<PathBuf>,
        /// The episode (the dataset's index).
        episode: i64,
        /// The frame within the episode.
        frame: usize,
        /// The camera.
        camera: String,
        /// What is wrong.
        #[source]
        source: Box<ImageError>,
    },
    /// An episode's task is not among the tasks of the export.
    #[error("episode {episode}: task {task} not in the export")]
    TaskNotExported {
        /// The episode.
        episode: i64,
        /// Its task index.
        task: i64,
    },
    /// The video encoder failed.
    #[error("{}: {action} the video", path.display())]
    Video {
        /// The MP4 file (or the camera, before a file exists).
        path: PathBuf,
        /// What was being done.
        action: &'static str,
        /// The encoder's error.
        #[source]
        source: VideoError,
    },
    /// The video encoder wrote another number of frames than it was given.
    #[error("{}: {written} frames encoded of {expected}", path.display())]
    VideoFrames {
        /// The MP4 file.
        path: PathBuf,
        /// Frames the encoder reports.
        written: usize,
        /// Frames of the episode.
        expected: usize,
    },
    /// The output folder exists and replacing it was not asked for.
    #[error("{}: already exists", path.display())]
    OutputExists {
        /// The output folder.
        path: PathBuf,
    },
    /// The output path has no folder name.
    #[error("{}: not a folder name", path.display())]
    NotAFolderName {
        /// The output path.
        path: PathBuf,
    },
}

/// Creates the folder `path` is in.
pub(crate) fn create_parent(path: &std::path::Path) -> Result<()> {
    match path.parent() {
        Some(parent) => std::fs::create_dir_all(parent).map_err(|source| Error::Io {
            path: parent.to_path_buf(),
            action: "creating",
            source,
        }),
        None => Ok(()),
    }
}

/// The size of the file at `path`, in bytes.
pub(crate) fn file_size(path: &std::path::Path) -> Result<u64> {
    std::fs::metadata(path)
        .map(|m| m.len())
        .map_err(|source| Error::Io {
            path: path.to_path_buf(),
            action: "reading the size of",
            source,
        })
}

fn path_prefix(path: &Option<PathBuf>) -> String {
    path.as_ref()
        .map(|p| format!("{}: ", p.display()))
        .unwrap_or_default()
}

/// What is wrong with an episode's step columns.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum StepsProblem {
    /// The episode has no rows.
    #[error("no steps")]
    Empty,
    /// A column is missing.
    #[error("column {0} is missing")]
    MissingColumn(String),
    /// A column has another type.
    #[error("{column} is not {expected}")]
    ColumnType {
        /// The column.
        column: String,
        /// The type format v1 gives it.
        expected: &'static str,
    },
    /// `frame_index` is not `0..n` in order.
    #[error("frame_index is not 0..{0} in order")]
    FrameOrder(usize),
    /// A state or action value is NaN or infinite.
    #[error("frame {frame}: {column} is not finite")]
    NotFinite {
        /// The column.
        column: String,
        /// The frame.
        frame: usize,
    },
}

/// What is wrong with one image.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImageError {
    /// The bytes are not an image the decoder reads.
    #[error("cannot decode the image")]
    Decode(#[source] image::ImageError),
    /// The cropped and resized image could not be encoded.
    #[error("cannot encode {format}")]
    Encode {
        /// `PNG` or `JPEG`.
        format: &'static str,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The crop does not fit the image.
    #[error(
        "image is {}x{}, too small for the crop {side}x{side} at ({}, {})",
        image.0, image.1, origin.0, origin.1
    )]
    CropOutside {
        /// Width and height of the image.
        image: (u32, u32),
        /// Top-left corner of the crop.
        origin: (u32, u32),
        /// Side of the square crop.
        side: u32,
    },
    /// The image has another size than the camera's frames.
    #[error(
        "the image is {}x{} but the camera's frames are {}x{}{}",
        found.0, found.1, expected.0, expected.1,
        if *changed { " (its size changed within the episode)" } else { "" }
    )]
    Size {
        /// Width and height of this image.
        found: (u32, u32),
        /// Width and height of the camera.
        expected: (u32, u32),
        /// Whether earlier frames of the episode had the camera's size.
        changed: bool,
    },
}
