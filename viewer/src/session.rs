//! A viewing session: select episodes, read them one at a time, log each into its own Rerun
//! recording, and send the recordings to a file, a running viewer or a spawned one.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use rerun::external::re_log_encoding::{CrateVersion, Encoder, EncodingOptions};
use rerun::{RecordingStream, RecordingStreamBuilder};
use tracekit_schema::{CameraMeta, DatasetReader, Progress};

use crate::annotations::Annotations;
use crate::blueprint::{Framing, blueprint};
use crate::error::{Error, Result};
use crate::frames::EpisodeFrames;
use crate::log::EpisodeView;
use crate::select::Selection;

/// The Rerun application id every tracekit recording uses (one blueprint for all of them).
pub const APPLICATION_ID: &str = "tracekit";

/// Where the recordings go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// An `.rrd` file holding one recording per episode and the blueprint (written atomically).
    Save(PathBuf),
    /// A running viewer's gRPC endpoint, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
    /// Start the viewer at this path (or reuse one already listening on the default port).
    Spawn(PathBuf),
}

/// The default address of a viewer started with `rerun`.
pub fn default_connect_url() -> String {
    format!(
        "rerun+http://127.0.0.1:{}/proxy",
        rerun::DEFAULT_SERVER_PORT
    )
}

/// What to show.
#[derive(Debug, Clone, Default)]
pub struct ViewOptions {
    /// The episodes to log.
    pub selection: Selection,
    /// Cameras to log images of (`None`: all of dataset.json).
    pub cameras: Option<Vec<String>>,
    /// Give up streaming to a viewer that does not take the data within this time.
    pub flush_timeout: Option<Duration>,
}

impl ViewOptions {
    /// Every episode (up to the selection's limit), every camera, no flush timeout.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets the episodes to log.
    pub fn selection(mut self, selection: Selection) -> Self {
        self.selection = selection;
        self
    }

    /// Logs images of these cameras only.
    pub fn cameras(mut self, cameras: Vec<String>) -> Self {
        self.cameras = Some(cameras);
        self
    }

    /// Gives up streaming to a viewer after `timeout`.
    pub fn flush_timeout(mut self, timeout: Duration) -> Self {
        self.flush_timeout = Some(timeout);
        self
    }
}

/// What a session logged.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ViewSummary {
    /// The episodes logged, ascending.
    pub episodes: Vec<i64>,
    /// Steps logged.
    pub frames: usize,
    /// Images logged, over every camera.
    pub images: usize,
    /// Encoded image bytes logged (as stored in the dataset).
    pub image_bytes: u64,
    /// Steps whose trace was drawn.
    pub traces: usize,
    /// Size of the written `.rrd` (with [`Output::Save`]).
    pub rrd_bytes: Option<u64>,
    /// Wall time of the session, in seconds.
    pub elapsed_secs: f64,
}

impl ViewSummary {
    /// Frames logged per second of wall time.
    pub fn frames_per_sec(&self) -> f64 {
        if self.elapsed_secs > 0.0 {
            self.frames as f64 / self.elapsed_secs
        } else {
            0.0
        }
    }
}

/// The episodes `options` selects in the dataset at `dir` (reads no step data).
pub fn select(dir: &Path, selection: &Selection) -> Result<Vec<i64>> {
    let reader = DatasetReader::open(dir)?;
    let annotations = Annotations::open(dir)?;
    let flagged = annotations.as_ref().map(|a| a.info().flagged_episodes());
    selection.apply(dir, reader.episodes(), reader.tasks(), flagged.as_ref())
}

/// Logs the selected episodes of the dataset at `dir` to `output`; `progress` advances by one
/// after each episode.
pub fn view(
    dir: &Path,
    options: &ViewOptions,
    output: &Output,
    progress: &dyn Progress,
) -> Result<ViewSummary> {
    let start = Instant::now();
    let reader = DatasetReader::open(dir)?;
    let annotations = Annotations::open(dir)?;
    let flagged = annotations.as_ref().map(|a| a.info().flagged_episodes());
    let episodes =
        options
            .selection
            .apply(dir, reader.episodes(), reader.tasks(), flagged.as_ref())?;
    let meta = reader.meta();
    let cameras: Vec<&CameraMeta> = match &options.cameras {
        None => meta.cameras.iter().collect(),
        Some(names) => names
            .iter()
            .map(|n| {
                meta.camera(n).ok_or_else(|| Error::NoSuchCamera {
                    path: dir.join(tracekit_schema::format::DATASET_JSON),
                    camera: n.clone(),
                    known: meta.camera_names().iter().map(|c| c.to_string()).collect(),
                })
            })
            .collect::<Result<_>>()?,
    };
    let camera_names: Vec<String> = cameras.iter().map(|c| c.name.clone()).collect();
    let info = annotations.as_ref().map(|a| a.info());
    let calibration = meta
        .third_view()
        .and_then(|c| c.calibration.as_ref())
        .or_else(|| info.and_then(|i| i.fitted_camera.as_ref()));

    let mut sink = Sink::open(output, options.flush_timeout)?;
    let mut summary = ViewSummary {
        episodes: episodes.clone(),
        ..ViewSummary::default()
    };
    // One layout for every episode (they share the application id), its 3-D view framed on
    // the first episode's path and the camera (only that episode's small columns are read).
    let mut layout = match episodes.first() {
        Some(&episode) => {
            let camera = calibration
                .and_then(|c| c.base_from_camera.as_ref())
                .map(|pose| pose.xyz().map(|v| v as f32));
            let path = EpisodeFrames::read(&reader, episode, &[])?
                .state
                .iter()
                .map(|s| [s[0], s[1], s[2]])
                .collect::<Vec<_>>();
            Some(blueprint(
                meta,
                Framing::around(path.into_iter().chain(camera)),
            ))
        }
        None => None,
    };
    // The viewer makes the recording it heard of last the active one (and lists them by
    // name): logging the episodes last to first opens the audit on the first.
    for &episode in episodes.iter().rev() {
        let record = reader.episode(episode)?;
        let task = reader
            .task(record.task_index)
            .map(|t| t.task.as_str())
            .unwrap_or("");
        let frames = EpisodeFrames::read(&reader, episode, &camera_names)?;
        let episode_annotations = match &annotations {
            Some(a) => a.load(episode)?,
            None => None,
        };
        let builder = RecordingStreamBuilder::new(APPLICATION_ID)
            .recording_name(recording_name(episode, record.success, task))
            .send_properties(true);
        let rec = sink.recording(builder)?;
        if let Some(layout) = layout.take() {
            layout.send(&rec)?;
        }
        let logged = EpisodeView {
            meta,
            record,
            task,
            frames: &frames,
            cameras: &cameras,
            annotations: episode_annotations.as_ref(),
            annotation_info: info,
            calibration,
        }
        .log(&rec)?;
        sink.finish_recording(rec)?;
        summary.frames += logged.frames;
        summary.images += logged.images;
        summary.image_bytes += logged.image_bytes;
        summary.traces += logged.traces;
        tracing::debug!(episode, frames = logged.frames, "logged episode");
        progress.advance(1);
    }
    summary.rrd_bytes = sink.finish()?;
    summary.elapsed_secs = start.elapsed().as_secs_f64();
    Ok(summary)
}

/// The name the viewer's recording list shows. The list is narrow (about a dozen characters
/// before it is cut), so the episode number and outcome come first; the card has the task.
pub(crate) fn recording_name(episode: i64, success: bool, task: &str) -> String {
    let outcome = if success { "ok" } else { "failed" };
    if task.is_empty() {
        format!("{episode:04} {outcome}")
    } else {
        format!("{episode:04} {outcome} · {task}")
    }
}

/// The output side: a file encoder fed from per-recording memory sinks, or gRPC streams.
enum Sink {
    File {
        path: PathBuf,
        tmp: PathBuf,
        encoder: Option<Encoder<BufWriter<File>>>,
        storage: Option<rerun::sink::MemorySinkStorage>,
    },
    Grpc {
        url: String,
        flush_timeout: Option<Duration>,
    },
}

impl Sink {
    fn open(output: &Output, flush_timeout: Option<Duration>) -> Result<Sink> {
        match output {
            Output::Save(path) => {
                if let Some(parent) = path.parent()
                    && !parent.as_os_str().is_empty()
                    && !parent.is_dir()
                {
                    return Err(Error::io(
                        "creating",
                        path,
                        std::io::Error::new(
                            std::io::ErrorKind::NotFound,
                            format!("directory {} does not exist", parent.display()),
                        ),
                    ));
                }
                let tmp = tracekit_schema::fsio::temp_path(path);
                let file = File::create(&tmp).map_err(|e| Error::io("creating", &tmp, e))?;
                let encoder = Encoder::new_eager(
                    CrateVersion::LOCAL,
                    EncodingOptions::PROTOBUF_COMPRESSED,
                    BufWriter::with_capacity(1 << 20, file),
                )
                .map_err(|source| Error::Encode {
                    path: path.clone(),
                    source,
                })?;
                Ok(Sink::File {
                    path: path.clone(),
                    tmp,
                    encoder: Some(encoder),
                    storage: None,
                })
            }
            Output::Connect(url) => Ok(Sink::Grpc {
                url: url.clone(),
                flush_timeout,
            }),
            Output::Spawn(executable) => {
                let opts = rerun::SpawnOptions {
                    executable_path: Some(executable.to_string_lossy().into_owned()),
                    ..Default::default()
                };
                let info = rerun::spawn(&opts).map_err(|e| Error::Spawn {
                    executable: executable.clone(),
                    source: Box::new(e),
                })?;
                Ok(Sink::Grpc {
                    url: format!("rerun+http://127.0.0.1:{}/proxy", info.port),
                    flush_timeout,
                })
            }
        }
    }

    fn recording(&mut self, builder: RecordingStreamBuilder) -> Result<RecordingStream> {
        match self {
            Sink::File { storage, .. } => {
                let (rec, store) = builder.memory()?;
                *storage = Some(store);
                Ok(rec)
            }
            Sink::Grpc { url, .. } => Ok(builder.connect_grpc_opts(url.clone())?),
        }
    }

    /// Moves a finished episode's messages out of memory into the file (or flushes the
    /// stream), so memory holds one episode at a time.
    fn finish_recording(&mut self, rec: RecordingStream) -> Result<()> {
        match self {
            Sink::File {
                path,
                encoder,
                storage,
                ..
            } => {
                let messages = storage.take().map(|s| s.take()).unwrap_or_default();
                drop(rec);
                let Some(encoder) = encoder.as_mut() else {
                    return Ok(());
                };
                for msg in &messages {
                    encoder.append(msg).map_err(|source| Error::Encode {
                        path: path.clone(),
                        source,
                    })?;
                }
                Ok(())
            }
            Sink::Grpc { url, flush_timeout } => {
                let result = match flush_timeout {
                    Some(t) => rec.flush_with_timeout(*t),
                    None => rec.flush_blocking(),
                };
                result.map_err(|e| Error::Stream {
                    url: url.clone(),
                    source: Box::new(e),
                })
            }
        }
    }

    /// Finishes the file (footer, rename into place) and returns its size.
    fn finish(&mut self) -> Result<Option<u64>> {
        match self {
            Sink::File {
                path, tmp, encoder, ..
            } => {
                let encode_err =
                    |source: rerun::external::re_log_encoding::EncodeError| Error::Encode {
                        path: path.clone(),
                        source,
                    };
                let Some(mut enc) = encoder.take() else {
                    return Ok(None);
                };
                let written = enc
                    .finish()
                    .and_then(|()| enc.into_inner())
                    .map_err(encode_err)
                    .and_then(|writer| {
                        writer
                            .into_inner()
                            .map_err(|e| Error::io("writing", tmp.as_path(), e.into_error()))
                    })
                    .and_then(|file| {
                        file.sync_all()
                            .map_err(|e| Error::io("syncing", tmp.as_path(), e))
                    });
                if let Err(err) = written {
                    let _ = std::fs::remove_file(tmp.as_path());
                    return Err(err);
                }
                tracekit_schema::fsio::commit(tmp.as_path(), path.as_path())?;
                let size = std::fs::metadata(path.as_path())
                    .map_err(|e| Error::io("reading the size of", path.as_path(), e))?
                    .len();
                Ok(Some(size))
            }
            Sink::Grpc { .. } => Ok(None),
        }
    }
}

impl Drop for Sink {
    fn drop(&mut self) {
        // An unfinished file (an error part-way) is removed: no partial output is left.
        if let Sink::File { tmp, encoder, .. } = self
            && let Some(enc) = encoder.take()
        {
            let mut enc = enc;
            enc.do_not_emit_footer();
            drop(enc);
            let _ = std::fs::remove_file(tmp);
        }
    }
}
