//! Gripper pointing with an ONNX model through ONNX Runtime (ort, load-dynamic).
//!
//! ONNX Runtime's shared library is loaded at run time from the project's virtual environment
//! (the `onnxruntime` wheel ships `onnxruntime/capi/libonnxruntime.so.*`), found without
//! configuration: `ORT_DYLIB_PATH` if set, else the `.venv` of the checkout this crate was
//! built from, else a `.venv` beside or above the executable.
//!
//! ```no_run
//! use tracekit_annotate::{PointerMethod, PointerOptions};
//! let pointer = PointerMethod::load("models/gripper_pointer.onnx".as_ref(), &PointerOptions::new())?;
//! let jpeg = std::fs::read("frame.jpg").unwrap();
//! let points = pointer.point_images(&[jpeg])?;
//! # Ok::<(), tracekit_annotate::PointerError>(())
//! ```

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

use image::RgbImage;
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorElementType, TensorRef, ValueType};
use rayon::prelude::*;

use crate::card::{CardError, FrameTransform, Layout, METADATA_KEY, ModelCard, OutputProblem};
use crate::error::{Error, ImageProblem};
use crate::method::{EpisodeInput, FramePoint, PointMethod};

/// Errors of the ONNX pointer; every variant names the model (and the tensor, where one is
/// involved). The `message` fields hold ONNX Runtime's own text, or what is wrong with a
/// tensor's type, shape or values.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PointerError {
    /// ONNX Runtime's shared library was not found.
    #[error(
        "ONNX Runtime's shared library (libonnxruntime.so.*) was not found; looked in {}. \
         Run scripts/setup.sh to make the project's .venv, or set ORT_DYLIB_PATH",
        searched.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    )]
    RuntimeNotFound {
        /// The virtual environments searched.
        searched: Vec<PathBuf>,
    },
    /// ONNX Runtime's library was found but did not load.
    #[error("cannot load ONNX Runtime from {path}: {message}")]
    RuntimeLoad {
        /// The library, or `ONNX Runtime` when the first attempt of the process failed.
        path: String,
        /// ONNX Runtime's error.
        message: String,
    },
    /// The model file does not exist.
    #[error("cannot load model {model}: no such file")]
    ModelMissing {
        /// The model file.
        model: String,
    },
    /// ONNX Runtime could not load the model.
    #[error("cannot load model {model}: {message}")]
    ModelLoad {
        /// The model file.
        model: String,
        /// ONNX Runtime's error.
        message: String,
    },
    /// No card was given, none lies beside the model and the model embeds none.
    #[error(
        "model {model} has no card: put {beside} beside it, or embed it as ONNX metadata \
         '{METADATA_KEY}'"
    )]
    NoCard {
        /// The model file.
        model: String,
        /// Where a card beside the model is looked for.
        beside: String,
    },
    /// The model's card is unreadable or wrong.
    #[error("model {model}: {source}")]
    Card {
        /// The model file.
        model: String,
        /// What is wrong with the card.
        #[source]
        source: CardError,
    },
    /// The model has an input its card does not describe.
    #[error(
        "model {model} has input '{tensor}' that its card does not describe (the card feeds '{card_input}')"
    )]
    UndescribedInput {
        /// The model file.
        model: String,
        /// The model's input.
        tensor: String,
        /// The input the card names.
        card_input: String,
    },
    /// The card names a tensor the model does not have.
    #[error("model {model} has no {what} '{tensor}' named by its card (it has: {available})")]
    MissingTensor {
        /// The model file.
        model: String,
        /// `input` or `output`.
        what: &'static str,
        /// The tensor the card names.
        tensor: String,
        /// The model's tensors of that kind, comma-separated.
        available: String,
    },
    /// A tensor has another type or shape than the card says, or could not be read.
    #[error("model {model}, tensor '{tensor}': {problem}")]
    Tensor {
        /// The model file.
        model: String,
        /// The tensor.
        tensor: String,
        /// What is wrong.
        problem: TensorProblem,
    },
    /// An output is NaN or infinite.
    #[error("model {model}, output '{tensor}' is not finite (NaN or infinity) for frame {frame}")]
    NonFinite {
        /// The model file.
        model: String,
        /// The output.
        tensor: String,
        /// The position of the frame among the images given.
        frame: usize,
    },
    /// Running the model failed.
    #[error("model {model}: inference failed: {message}")]
    Inference {
        /// The model file.
        model: String,
        /// ONNX Runtime's error.
        message: String,
    },
    /// An earlier inference on the same session panicked, so the session is not used again.
    #[error("model {model}: inference failed: an earlier inference panicked")]
    WorkerPanicked {
        /// The model file.
        model: String,
    },
    /// An image could not be decoded.
    #[error("frame {frame}: cannot decode the image")]
    Image {
        /// The position of the frame among the images given.
        frame: usize,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
}

/// What is wrong with one of the model's tensors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TensorProblem {
    /// ONNX Runtime refused to build or read the tensor: its error text, kept as text like the
    /// other ONNX Runtime failures of [`PointerError`].
    #[error("{text}")]
    Runtime {
        /// ONNX Runtime's error text.
        text: String,
    },
    /// The input is not a tensor (a sequence or a map).
    #[error("is not a tensor")]
    NotTensor,
    /// The input's element type is not float32.
    #[error("is {element:?}; only float32 image inputs are supported")]
    InputType {
        /// The element type the model declares.
        element: TensorElementType,
    },
    /// An output's element type is not float32.
    #[error("is {element:?}; float32 outputs are read")]
    OutputType {
        /// The element type the model declares.
        element: TensorElementType,
    },
    /// The input is not of rank 4.
    #[error("has shape {shape:?}; an image input has rank 4 ({layout:?})")]
    Rank {
        /// The input's shape (-1: dynamic).
        shape: Vec<i64>,
        /// The card's layout.
        layout: Layout,
    },
    /// The axis the card's layout makes the colour axis does not hold 3 channels.
    #[error(
        "has {channels} channels where the card's {layout:?} layout puts the colour axis (shape {shape:?})"
    )]
    Channels {
        /// The size of that axis.
        channels: i64,
        /// The card's layout.
        layout: Layout,
        /// The input's shape.
        shape: Vec<i64>,
    },
    /// The input's fixed size differs from the size the card feeds.
    #[error("has shape {shape:?} but the card feeds {width}x{height} (width x height)")]
    InputSize {
        /// The input's shape.
        shape: Vec<i64>,
        /// The card's input width.
        width: u32,
        /// The card's input height.
        height: u32,
    },
    /// An output does not hold one row per frame given.
    #[error("expected {frames} frames along the first axis, got shape {shape:?}")]
    FrameAxis {
        /// Frames given.
        frames: usize,
        /// The output's shape.
        shape: Vec<i64>,
    },
    /// The output cannot be read the way the card says.
    #[error("{0}")]
    Output(OutputProblem),
}

/// `Result` with [`PointerError`] as the default error type.
pub type Result<T, E = PointerError> = std::result::Result<T, E>;

/// Options of [`PointerMethod::load`].
#[derive(Clone, Debug)]
pub struct PointerOptions {
    /// The card file (`None`: beside the model, else the model's metadata).
    pub card: Option<PathBuf>,
    /// Frames per inference call.
    pub batch: usize,
    /// Inference workers (0: one per core).
    pub threads: usize,
}

impl Default for PointerOptions {
    fn default() -> Self {
        PointerOptions::new()
    }
}

impl PointerOptions {
    /// Batch 8, threads 0 (one per core), card found automatically.
    pub fn new() -> PointerOptions {
        PointerOptions {
            card: None,
            batch: 8,
            threads: 0,
        }
    }
    /// An explicit card file (instead of MODEL.toml beside the model or ONNX metadata).
    pub fn card(mut self, card: Option<PathBuf>) -> Self {
        self.card = card;
        self
    }
    /// Frames per inference call (at least 1).
    pub fn batch(mut self, batch: usize) -> Self {
        self.batch = batch.max(1);
        self
    }
    /// Inference workers (0 = one per core). Each worker has its own ONNX Runtime session
    /// with one intra-op thread and decodes and runs its own batches: a small network's
    /// operators split over two intra-op threads cost about twice the CPU time per frame
    /// (the threads synchronise at every operator), batches side by side do not.
    pub fn threads(mut self, threads: usize) -> Self {
        self.threads = threads;
        self
    }
}

/// One frame's answer: the point in frame pixels (None = no gripper found) and the score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Detection {
    /// The point in pixels of the frame as stored (`None`: no gripper found).
    pub point_px: Option<[f64; 2]>,
    /// The model's score.
    pub score: f32,
}

/// Time spent decoding/preparing frames and in ONNX Runtime, summed over the workers, and the
/// wall time of the call.
#[derive(Clone, Copy, Debug, Default)]
pub struct PointerTimings {
    /// Frames pointed at.
    pub frames: usize,
    /// Decoding and preparing frames, summed over the workers.
    pub decode: Duration,
    /// Inside ONNX Runtime, summed over the workers.
    pub inference: Duration,
    /// Wall time of the call.
    pub wall: Duration,
}

static ENVIRONMENT: OnceLock<std::result::Result<ort::environment::Environment, String>> =
    OnceLock::new();

/// Candidates for ONNX Runtime's shared library, in the order they are tried.
fn runtime_candidates() -> Vec<PathBuf> {
    let mut venvs = vec![Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv")];
    if let Ok(exe) = std::env::current_exe() {
        venvs.extend(exe.ancestors().skip(1).map(|d| d.join(".venv")));
    }
    venvs
}

/// `VENV/lib/python*/site-packages/onnxruntime/capi/libonnxruntime.so.*`, newest name first.
fn find_in_venv(venv: &Path) -> Option<PathBuf> {
    let lib = std::fs::read_dir(venv.join("lib")).ok()?;
    let mut found: Vec<PathBuf> = lib
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("python"))
        .filter_map(|e| std::fs::read_dir(e.path().join("site-packages/onnxruntime/capi")).ok())
        .flat_map(|d| d.flatten().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("libonnxruntime.so"))
        })
        .collect();
    found.sort();
    found.pop()
}

/// Path of ONNX Runtime's shared library, found without configuration.
pub(crate) fn runtime_library() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return Ok(PathBuf::from(p));
    }
    let venvs = runtime_candidates();
    for venv in &venvs {
        if let Some(p) = find_in_venv(venv) {
            return Ok(p);
        }
    }
    Err(PointerError::RuntimeNotFound { searched: venvs })
}

/// The process-wide ONNX Runtime environment, loading the library on first use.
fn environment() -> Result<&'static ort::environment::Environment> {
    let env = ENVIRONMENT.get_or_init(|| {
        let path = runtime_library().map_err(|e| e.to_string())?;
        tracing::debug!(path = %path.display(), "loading ONNX Runtime");
        let builder = ort::init_from(&path).map_err(|e| {
            PointerError::RuntimeLoad {
                path: path.display().to_string(),
                message: e.to_string(),
            }
            .to_string()
        })?;
        builder.with_name("tracekit").build().map_err(|e| {
            PointerError::RuntimeLoad {
                path: path.display().to_string(),
                message: e.to_string(),
            }
            .to_string()
        })
    });
    env.as_ref().map_err(|message| PointerError::RuntimeLoad {
        path: "ONNX Runtime".into(),
        message: message.clone(),
    })
}

/// A pointing model loaded into ONNX Runtime with its card.
pub struct PointerMethod {
    model: String,
    card: ModelCard,
    batch: usize,
    /// One session per worker, each with one intra-op thread.
    sessions: Vec<Mutex<Session>>,
}

impl std::fmt::Debug for PointerMethod {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PointerMethod")
            .field("model", &self.model)
            .field("card", &self.card)
            .field("batch", &self.batch)
            .finish()
    }
}

impl PointerMethod {
    /// Load `model` and its card (`opts.card`, else `MODEL.toml` beside it, else the ONNX
    /// metadata entry `tracekit.card`), and check the card against the graph.
    pub fn load(model: &Path, opts: &PointerOptions) -> Result<PointerMethod> {
        let name = model.display().to_string();
        if !model.is_file() {
            return Err(PointerError::ModelMissing { model: name });
        }
        let env = environment()?;
        let load_err = |message: String| PointerError::ModelLoad {
            model: name.clone(),
            message,
        };
        let workers = if opts.threads > 0 {
            opts.threads
        } else {
            std::thread::available_parallelism().map_or(1, usize::from)
        };
        let open = || -> Result<Session> {
            Session::builder(env)
                .map_err(|e| load_err(e.to_string()))?
                .with_intra_threads(1)
                .map_err(|e| load_err(e.to_string()))?
                .with_inter_threads(1)
                .map_err(|e| load_err(e.to_string()))?
                .with_optimization_level(GraphOptimizationLevel::Level3)
                .map_err(|e| load_err(e.to_string()))?
                // No idle thread spins: the other workers decode meanwhile.
                .with_intra_op_spinning(false)
                .map_err(|e| load_err(e.to_string()))?
                .commit_from_file(model)
                .map_err(|e| load_err(e.to_string()))
        };
        let session = open()?;

        let beside = model.with_extension("toml");
        let card = if let Some(path) = &opts.card {
            ModelCard::load(path)
        } else if beside.is_file() {
            ModelCard::load(&beside)
        } else {
            let meta = session.metadata().map_err(|e| load_err(e.to_string()))?;
            match meta.custom(METADATA_KEY) {
                Some(text) => {
                    ModelCard::from_toml_str(&text, &format!("in the metadata of {name}"))
                }
                None => {
                    return Err(PointerError::NoCard {
                        model: name,
                        beside: beside.display().to_string(),
                    });
                }
            }
        }
        .map_err(|source| PointerError::Card {
            model: name.clone(),
            source,
        })?;

        let mut card = card;
        let (batch, fixed_size) = check_card(&name, &session, &card, opts.batch)?;
        if let Some((w, h)) = fixed_size {
            // The graph fixes the size the card leaves open: feed that size.
            card.input.width = Some(w);
            card.input.height = Some(h);
        }
        let mut sessions = vec![Mutex::new(session)];
        for _ in 1..workers {
            sessions.push(Mutex::new(open()?));
        }
        tracing::info!(model = %name, batch, workers, "pointer loaded");
        Ok(PointerMethod {
            model: name,
            card,
            batch,
            sessions,
        })
    }

    /// The model file this pointer runs.
    pub fn model(&self) -> &str {
        &self.model
    }

    /// The card in use.
    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    /// Frames per inference call.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// A method name for the annotations: `model:<file stem>`.
    pub fn method_name(&self) -> String {
        let stem = Path::new(&self.model)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!("model:{stem}")
    }

    /// Point at the gripper in each encoded image (JPEG/PNG), one answer per image.
    pub fn point_images<B: AsRef<[u8]> + Sync>(&self, images: &[B]) -> Result<Vec<Detection>> {
        self.point_images_timed(images).map(|(d, _)| d)
    }

    /// [`Self::point_images`] with the time split between decoding and inference. Each worker
    /// takes every n-th batch, decodes and prepares it straight into its own input buffer
    /// (reused, so nothing is allocated or copied per frame) and runs it through its own
    /// session; while one worker runs a batch, the others decode theirs.
    pub fn point_images_timed<B: AsRef<[u8]> + Sync>(
        &self,
        images: &[B],
    ) -> Result<(Vec<Detection>, PointerTimings)> {
        let start = Instant::now();
        let chunks: Vec<&[B]> = images.chunks(self.batch).collect();
        let workers = self.sessions.len().min(chunks.len()).max(1);
        type Answer = (usize, Result<Vec<Detection>>, Duration, Duration);
        let (tx, rx) = std::sync::mpsc::channel::<Answer>();
        let stop = std::sync::atomic::AtomicBool::new(false);
        std::thread::scope(|scope| {
            for w in 0..workers {
                let (tx, chunks, stop) = (tx.clone(), &chunks, &stop);
                // Plain threads, not rayon: callers (the stage, the fit) may hold every pool
                // worker waiting for this call, so work injected into the pool would never run.
                scope.spawn(move || {
                    let mut buf = Batch::default();
                    for c in (w..chunks.len()).step_by(workers) {
                        if stop.load(std::sync::atomic::Ordering::Relaxed) {
                            return;
                        }
                        let t = Instant::now();
                        let filled = self.fill(&mut buf, chunks[c], c * self.batch);
                        let decode = t.elapsed();
                        let t = Instant::now();
                        let answer = filled.and_then(|()| self.run_batch(w, &buf, c * self.batch));
                        if answer.is_err() {
                            stop.store(true, std::sync::atomic::Ordering::Relaxed);
                        }
                        if tx.send((c, answer, decode, t.elapsed())).is_err() {
                            return;
                        }
                    }
                });
            }
        });
        drop(tx);
        let mut timings = PointerTimings {
            frames: images.len(),
            ..PointerTimings::default()
        };
        let mut answers: Vec<Option<Vec<Detection>>> = vec![None; chunks.len()];
        let mut first_error: Option<(usize, PointerError)> = None;
        for (c, answer, decode, inference) in rx {
            timings.decode += decode;
            timings.inference += inference;
            match answer {
                Ok(d) => answers[c] = Some(d),
                // The error of the earliest batch, as a single worker would have met it.
                Err(e) => {
                    if first_error.as_ref().is_none_or(|(k, _)| c < *k) {
                        first_error = Some((c, e));
                    }
                }
            }
        }
        if let Some((_, e)) = first_error {
            return Err(e);
        }
        let mut out = Vec::with_capacity(images.len());
        for a in answers {
            out.extend(a.unwrap_or_default());
        }
        timings.wall = start.elapsed();
        Ok((out, timings))
    }

    /// One prepared batch through worker `w`'s session; frames of different sizes (without a
    /// fixed input size) go in separate runs.
    fn run_batch(&self, w: usize, filled: &Batch, first: usize) -> Result<Vec<Detection>> {
        let mut out = Vec::with_capacity(filled.frames.len());
        let mut k = 0;
        while k < filled.frames.len() {
            let size = filled.frames[k].0;
            let end = k + filled.frames[k..]
                .iter()
                .take_while(|f| f.0 == size)
                .count();
            let per = 3 * size.0 as usize * size.1 as usize;
            let data = &filled.data[filled.frames[k].1..filled.frames[k].1 + per * (end - k)];
            let transforms: Vec<FrameTransform> =
                filled.frames[k..end].iter().map(|f| f.2).collect();
            out.extend(self.infer(w, data, size, &transforms, first + k)?);
            k = end;
        }
        Ok(out)
    }

    /// Decode and prepare `chunk` (frames `first`..) into `buf`, reusing its allocation.
    fn fill<B: AsRef<[u8]>>(&self, buf: &mut Batch, chunk: &[B], first: usize) -> Result<()> {
        buf.frames.clear();
        let mut len = 0;
        for (k, bytes) in chunk.iter().enumerate() {
            let frame = decode_image(bytes.as_ref(), first + k)?;
            let (w, h) = self.card.input_size(frame.width(), frame.height());
            let per = 3 * w as usize * h as usize;
            if buf.data.len() < len + per {
                buf.data.resize(len + per, 0.0);
            }
            let transform = self
                .card
                .prepare_into(&frame, &mut buf.data[len..len + per]);
            buf.frames.push(((w, h), len, transform));
            len += per;
        }
        Ok(())
    }

    /// Point at the gripper in decoded frames (no JPEG decoding).
    pub fn point_frames(&self, frames: Vec<RgbImage>) -> Result<Vec<Detection>> {
        let mut out = Vec::with_capacity(frames.len());
        let prepared = self.prepare(frames);
        for chunk in prepared.chunks(self.batch) {
            let mut k = 0;
            while k < chunk.len() {
                let size = chunk[k].input;
                let end = k + chunk[k..].iter().take_while(|p| p.input == size).count();
                let mut data = Vec::with_capacity((end - k) * chunk[k].data.len());
                for p in &chunk[k..end] {
                    data.extend_from_slice(&p.data);
                }
                let transforms: Vec<FrameTransform> =
                    chunk[k..end].iter().map(|p| p.transform).collect();
                out.extend(self.infer(0, &data, size, &transforms, out.len())?);
                k = end;
            }
        }
        Ok(out)
    }

    /// Frames as the model's input tensor data, with their transforms.
    fn prepare(&self, frames: Vec<RgbImage>) -> Vec<Prepared> {
        frames
            .into_par_iter()
            .map(|frame| self.prepare_one(frame))
            .collect()
    }

    fn prepare_one(&self, frame: RgbImage) -> Prepared {
        let (w, h) = self.card.input_size(frame.width(), frame.height());
        let mut data = vec![0.0f32; 3 * w as usize * h as usize];
        let transform = self.card.prepare_into(&frame, &mut data);
        Prepared {
            data,
            input: (w, h),
            transform,
        }
    }

    /// One ONNX Runtime call, in worker `worker`'s session, on `transforms.len()` frames of
    /// one input size `(w, h)`, their input tensor data back to back in `data`; `first`
    /// numbers frames in errors.
    fn infer(
        &self,
        worker: usize,
        data: &[f32],
        (w, h): (u32, u32),
        transforms: &[FrameTransform],
        first: usize,
    ) -> Result<Vec<Detection>> {
        let n = transforms.len();
        if n == 0 {
            return Ok(Vec::new());
        }
        let shape: Vec<i64> = match self.card.input.layout {
            Layout::Nchw => vec![n as i64, 3, i64::from(h), i64::from(w)],
            Layout::Nhwc => vec![n as i64, i64::from(h), i64::from(w), 3],
        };
        let input_name = self.card.input.name.as_str();
        let tensor =
            TensorRef::from_array_view((shape, data)).map_err(|e| PointerError::Tensor {
                model: self.model.clone(),
                tensor: input_name.to_string(),
                problem: TensorProblem::Runtime {
                    text: e.to_string(),
                },
            })?;
        let mut session =
            self.sessions[worker]
                .lock()
                .map_err(|_| PointerError::WorkerPanicked {
                    model: self.model.clone(),
                })?;
        let outputs = session
            .run(ort::inputs![input_name => tensor])
            .map_err(|e| PointerError::Inference {
                model: self.model.clone(),
                message: e.to_string(),
            })?;
        let extract = |name: &str| -> Result<(Vec<i64>, &[f32])> {
            let value = outputs
                .get(name)
                .ok_or_else(|| PointerError::MissingTensor {
                    model: self.model.clone(),
                    what: "output",
                    tensor: name.to_string(),
                    available: String::new(),
                })?;
            let (shape, values) =
                value
                    .try_extract_tensor::<f32>()
                    .map_err(|e| PointerError::Tensor {
                        model: self.model.clone(),
                        tensor: name.to_string(),
                        problem: TensorProblem::Runtime {
                            text: e.to_string(),
                        },
                    })?;
            let shape: Vec<i64> = shape.iter().copied().collect();
            if shape.first().copied() != Some(n as i64) {
                return Err(PointerError::Tensor {
                    model: self.model.clone(),
                    tensor: name.to_string(),
                    problem: TensorProblem::FrameAxis { frames: n, shape },
                });
            }
            let per = values.len() / n.max(1);
            if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
                return Err(PointerError::NonFinite {
                    model: self.model.clone(),
                    tensor: name.to_string(),
                    frame: first + bad / per.max(1),
                });
            }
            Ok((shape, values))
        };
        let main_name = self.card.output.name();
        let main = extract(main_name)?;
        let score = match self.card.output.score_name() {
            Some(s) => Some(extract(s)?),
            None => None,
        };
        (0..n)
            .map(|k| {
                let (point, score) = self
                    .card
                    .decode(
                        (&main.0, main.1),
                        score.as_ref().map(|(s, v)| (s.as_slice(), *v)),
                        k,
                        (w, h),
                    )
                    .map_err(|problem| PointerError::Tensor {
                        model: self.model.clone(),
                        tensor: main_name.to_string(),
                        problem: TensorProblem::Output(problem),
                    })?;
                Ok(Detection {
                    point_px: point.map(|p| transforms[k].to_frame(p)),
                    score,
                })
            })
            .collect()
    }
}

struct Prepared {
    data: Vec<f32>,
    input: (u32, u32),
    transform: FrameTransform,
}

/// A batch's input tensor data and, per frame, its input size, offset into `data` and
/// transform.
#[derive(Default)]
struct Batch {
    data: Vec<f32>,
    frames: Vec<((u32, u32), usize, FrameTransform)>,
}

fn decode_image(bytes: &[u8], frame: usize) -> Result<RgbImage> {
    image::load_from_memory(bytes)
        .map(|img| img.to_rgb8())
        .map_err(|source| PointerError::Image { frame, source })
}

/// Check the card against the graph; returns the usable batch size and a fixed input size the
/// card leaves open.
fn check_card(
    model: &str,
    session: &Session,
    card: &ModelCard,
    batch: usize,
) -> Result<(usize, Option<(u32, u32)>)> {
    let names = |outlets: &[ort::value::Outlet]| {
        outlets
            .iter()
            .map(|o| o.name().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let want = card.input.name.as_str();
    if let Some(other) = session.inputs().iter().find(|i| i.name() != want) {
        return Err(PointerError::UndescribedInput {
            model: model.to_string(),
            tensor: other.name().to_string(),
            card_input: want.to_string(),
        });
    }
    let Some(input) = session.inputs().iter().find(|i| i.name() == want) else {
        return Err(PointerError::MissingTensor {
            model: model.to_string(),
            what: "input",
            tensor: want.to_string(),
            available: names(session.inputs()),
        });
    };
    let tensor_err = |tensor: &str, problem: TensorProblem| PointerError::Tensor {
        model: model.to_string(),
        tensor: tensor.to_string(),
        problem,
    };
    let ValueType::Tensor { ty, shape, .. } = input.dtype() else {
        return Err(tensor_err(want, TensorProblem::NotTensor));
    };
    if *ty != TensorElementType::Float32 {
        return Err(tensor_err(want, TensorProblem::InputType { element: *ty }));
    }
    let dims: Vec<i64> = shape.iter().copied().collect();
    if dims.len() != 4 {
        return Err(tensor_err(
            want,
            TensorProblem::Rank {
                shape: dims,
                layout: card.input.layout,
            },
        ));
    }
    let (c, h, w) = match card.input.layout {
        Layout::Nchw => (dims[1], dims[2], dims[3]),
        Layout::Nhwc => (dims[3], dims[1], dims[2]),
    };
    if c != 3 && c >= 0 {
        return Err(tensor_err(
            want,
            TensorProblem::Channels {
                channels: c,
                layout: card.input.layout,
                shape: dims,
            },
        ));
    }
    let mut fixed = None;
    match (card.input.width, card.input.height) {
        (Some(cw), Some(ch)) => {
            if (w >= 0 && w != i64::from(cw)) || (h >= 0 && h != i64::from(ch)) {
                return Err(tensor_err(
                    want,
                    TensorProblem::InputSize {
                        shape: dims,
                        width: cw,
                        height: ch,
                    },
                ));
            }
        }
        _ => {
            if w > 0 && h > 0 {
                fixed = Some((w as u32, h as u32));
            }
        }
    }
    let batch = if dims[0] > 0 {
        if batch as i64 != dims[0] {
            tracing::warn!(model, batch = dims[0], "the model's batch size is fixed");
        }
        dims[0] as usize
    } else {
        batch.max(1)
    };
    for name in std::iter::once(card.output.name()).chain(card.output.score_name()) {
        let Some(out) = session.outputs().iter().find(|o| o.name() == name) else {
            return Err(PointerError::MissingTensor {
                model: model.to_string(),
                what: "output",
                tensor: name.to_string(),
                available: names(session.outputs()),
            });
        };
        if let ValueType::Tensor { ty, .. } = out.dtype()
            && *ty != TensorElementType::Float32
        {
            return Err(tensor_err(name, TensorProblem::OutputType { element: *ty }));
        }
    }
    Ok((batch, fixed))
}

impl PointerError {
    /// The error in the annotation stage's terms, placed at `episode`'s frame `frame`.
    fn into_stage(self, model: &str, episode: &EpisodeInput<'_>, frames: &[i64]) -> Error {
        let frame_of = |frame: usize| frames.get(frame).copied().unwrap_or(frame as i64);
        match self {
            PointerError::Image { frame, source } => Error::Image {
                episode: episode.episode_index(),
                frame: frame_of(frame),
                camera: episode.camera.name.clone(),
                source: ImageProblem::Decode(source),
            },
            PointerError::NonFinite { tensor, frame, .. } => Error::ModelNotFinite {
                model: PathBuf::from(model),
                tensor,
                episode: episode.episode_index(),
                frame: frame_of(frame),
            },
            source => Error::Pointer {
                episode: episode.episode_index(),
                source: Box::new(source),
            },
        }
    }
}

impl PointMethod for PointerMethod {
    fn name(&self) -> &str {
        "model"
    }

    fn needs_images(&self) -> bool {
        true
    }

    fn points(&self, episode: &EpisodeInput<'_>) -> crate::error::Result<Vec<FramePoint>> {
        let mut images = Vec::with_capacity(episode.steps.len());
        for i in 0..episode.steps.len() {
            let Some(image) = episode.image(i) else {
                return Err(Error::Image {
                    episode: episode.episode_index(),
                    frame: episode.frame_indices.get(i).copied().unwrap_or(i as i64),
                    camera: episode.camera.name.clone(),
                    source: ImageProblem::Missing,
                });
            };
            images.push(image.bytes.as_slice());
        }
        let detections = self
            .point_images(&images)
            .map_err(|e| e.into_stage(&self.model, episode, episode.frame_indices))?;
        Ok(detections
            .into_iter()
            .map(|d| match d.point_px {
                Some(p) => FramePoint::found(p, d.score.clamp(0.0, 1.0)),
                None => FramePoint {
                    point_px: None,
                    confidence: d.score.clamp(0.0, 1.0),
                },
            })
            .collect())
    }

    fn info(&self) -> serde_json::Value {
        serde_json::json!({
            "model": Path::new(&self.model).file_name().map(|f| f.to_string_lossy().into_owned()),
            "card": serde_json::to_value(&self.card).unwrap_or_default(),
        })
    }
}
