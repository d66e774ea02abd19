//! `tracekit annotate`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use super::hint::chain;
use anyhow::{Context, bail};
use tracekit_annotate::PointMethod;
use tracekit_annotate::QualityOptions;
use tracekit_annotate::{Error, MergeProblem};
use tracekit_annotate::{FitMethod, FitOptions, FitReport};
use tracekit_annotate::{ImportOptions, ImportReport, ImportedPoints, PointUnits};
use tracekit_annotate::{PointerError, PointerMethod, PointerOptions};
use tracekit_annotate::{Projection, ProjectionOptions, parse_tool_offset};
use tracekit_annotate::{Shard, StageOptions, Summary};
use tracekit_schema::DatasetReader;

/// Which gripper-pixel method to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// Project the end-effector tool point with the calibrated third-view camera.
    Projection,
    /// Run a gripper-pointing ONNX model (`--model`).
    Model,
    /// Fit the third-view camera to pointed or imported pixels, then project.
    Fit,
}

/// Units of imported points.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ImportScaleArg {
    /// Pixels of the stored image.
    Px,
    /// Normalised by image width and height (0..1).
    Norm,
}

/// Arguments of `tracekit annotate`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// How to find the gripper pixel in each frame.
    #[arg(long, value_enum, default_value_t = MethodArg::Projection)]
    pub method: MethodArg,
    /// The pointing model (ONNX) for `--method model` (and `--method fit` without imported points).
    #[arg(long, value_name = "PATH")]
    pub model: Option<PathBuf>,
    /// The model card (TOML); default: beside the model, or the model's ONNX metadata.
    #[arg(long, value_name = "PATH")]
    pub card: Option<PathBuf>,
    /// Frames per inference batch of the pointing model.
    #[arg(long, value_name = "N")]
    pub batch: Option<usize>,
    /// Worker threads (episodes in parallel; model intra-op threads).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Points computed elsewhere (CSV, JSONL or raw Molmo answers) instead of a model.
    #[arg(long, value_name = "FILE")]
    pub import_points: Option<PathBuf>,
    /// Units of `--import-points` coordinates given as x, y numbers.
    #[arg(long, value_enum, default_value_t = ImportScaleArg::Px)]
    pub import_scale: ImportScaleArg,
    /// Frames used to fit the camera (`--method fit`).
    #[arg(long, value_name = "N")]
    pub fit_frames: Option<usize>,
    /// Intrinsics for `--method fit` (JSON: a camera as in dataset.json `cameras[].calibration`),
    /// instead of the dataset's; only the camera pose is then fitted.
    #[arg(long, value_name = "FILE")]
    pub intrinsics: Option<PathBuf>,
    /// `--method fit`: ignore known intrinsics and fit the full camera (DLT).
    #[arg(long, conflicts_with = "intrinsics")]
    pub no_intrinsics: bool,
    /// `--method fit`: most cameras (groups of consecutive episodes) for a camera that moved
    /// between recording days; 1 = one camera for the whole dataset.
    #[arg(long, value_name = "N", default_value_t = 8)]
    pub max_cameras: usize,
    /// Tool point in the end-effector frame, metres (projection): `x,y,z`.
    #[arg(long, value_name = "X,Y,Z", allow_hyphen_values = true)]
    pub tool_offset: Option<String>,
    /// Points per trace (K).
    #[arg(long, value_name = "K", default_value_t = 5)]
    pub points: usize,
    /// Episodes to annotate, e.g. `0..10,12,20..=25` (default: all).
    #[arg(long, value_name = "LIST")]
    pub episodes: Option<String>,
    /// Annotate only shard I of N (0-based), into disjoint files that `--merge` combines.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Combine the outputs of a sharded run into the annotation files.
    #[arg(long, conflicts_with = "shard")]
    pub merge: bool,
    /// The camera to annotate (default: the dataset's first third-view camera).
    #[arg(long, value_name = "NAME")]
    pub camera: Option<String>,
    /// Longest run of missing frames filled by interpolation (0: never fill).
    #[arg(long, value_name = "FRAMES", default_value_t = 3)]
    pub max_gap: usize,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// The error with the command line's advice: the flag an option error is about, or what to
/// run or pass instead. Library errors name no flags; this is where they are added.
pub fn hint(error: Error) -> anyhow::Error {
    let option = match &error {
        Error::TooFewTracePoints { .. } | Error::TooManyTracePoints { .. } => Some("--points"),
        Error::ToolOffsetNumber { .. }
        | Error::ToolOffsetShape { .. }
        | Error::ToolOffsetNotFinite { .. } => Some("--tool-offset"),
        Error::ThreadPool { .. } => Some("--threads"),
        _ => None,
    };
    if let Some(option) = option {
        return anyhow::anyhow!("invalid option {option}: {}", chain(&error));
    }
    let advice = match &error {
        Error::MissingCalibration { .. } => Some(
            "use --method model (a pointing model) or --method fit (fit the camera from \
             pointed pixels) instead"
                .to_string(),
        ),
        Error::MissingExtrinsic { .. } => Some("use --method model or --method fit".to_string()),
        Error::NoThirdView { .. } => Some("name one with --camera".to_string()),
        Error::Merge {
            problem: MergeProblem::NoShards,
            ..
        } => Some("run `tracekit annotate --shard I/N` first".to_string()),
        Error::Merge {
            problem: MergeProblem::MixedCounts { .. },
            ..
        } => Some("remove the stale ones".to_string()),
        Error::ShardUnfinished { index, count, .. } => {
            Some(format!("run it (again) with --shard {index}/{count}"))
        }
        Error::OutputNotEmpty { .. } => Some("choose a new --out folder".to_string()),
        Error::Schema(source) => super::hint::schema(source),
        Error::ZeroFrames => {
            return anyhow::anyhow!("--per-episode and --every must be at least 1");
        }
        _ => None,
    };
    match advice {
        Some(advice) => anyhow::anyhow!("{}; {advice}", chain(&error)),
        None => anyhow::Error::new(error),
    }
}

/// A pointer error with the command line's advice.
fn pointer_hint(error: PointerError) -> anyhow::Error {
    match &error {
        PointerError::NoCard { .. } => {
            anyhow::anyhow!("{}; or give one with --card", chain(&error))
        }
        _ => anyhow::Error::new(error),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let reader = DatasetReader::open(&args.dataset)
        .with_context(|| format!("opening dataset {}", args.dataset.display()))?;
    let bar = super::Bar(super::progress(0, "annotate", args.json));
    if args.merge {
        let summary = tracekit_annotate::merge(&reader, &bar)
            .map_err(hint)
            .with_context(|| format!("merging the shards of {}", args.dataset.display()))?;
        bar.0.finish_and_clear();
        report(&summary, None, None, started, args.json)?;
        return Ok(ExitCode::SUCCESS);
    }

    let mut options = StageOptions::new()
        .points(args.points)
        .quality(QualityOptions::new().max_gap(args.max_gap));
    if let Some(camera) = &args.camera {
        options = options.camera(camera.clone());
    }
    if let Some(list) = &args.episodes {
        options = options.episodes(super::episode_list(&args.dataset, list)?);
    }
    if let Some(shard) = &args.shard {
        options = options.shard(Shard::parse(shard)?);
    }
    if let Some(threads) = args.threads {
        options = options.threads(threads);
    }

    let (method, import_report, fit) = build_method(&args, &reader)?;
    let summary = tracekit_annotate::annotate(&reader, method.as_ref(), &options, &bar)
        .map_err(hint)
        .with_context(|| format!("annotating {}", args.dataset.display()))?;
    bar.0.finish_and_clear();
    if let Some(fit) = &fit
        && !args.json
    {
        report_fit(fit);
    }
    report(
        &summary,
        import_report.as_ref(),
        fit.as_ref(),
        started,
        args.json,
    )?;
    Ok(ExitCode::SUCCESS)
}

/// The method, the import's matching report and the camera fit's report.
type Built = (
    Box<dyn PointMethod>,
    Option<ImportReport>,
    Option<FitReport>,
);

fn build_method(args: &Args, reader: &DatasetReader) -> anyhow::Result<Built> {
    if args.method != MethodArg::Fit && (args.intrinsics.is_some() || args.no_intrinsics) {
        bail!("--intrinsics and --no-intrinsics apply to --method fit only");
    }
    if args.tool_offset.is_some() && args.method != MethodArg::Projection {
        bail!("--tool-offset applies to --method projection only");
    }
    let imported = match &args.import_points {
        Some(file) => {
            let units = match args.import_scale {
                ImportScaleArg::Px => PointUnits::Pixels,
                ImportScaleArg::Norm => PointUnits::Normalized,
            };
            let points = ImportedPoints::load(file, &ImportOptions::new().units(units))
                .map_err(hint)
                .with_context(|| format!("reading points {}", file.display()))?;
            let report = points
                .report(reader)
                .map_err(hint)
                .with_context(|| format!("matching {} to the dataset", file.display()))?;
            report
                .check(file, reader.dir())
                .map_err(hint)
                .context("importing points")?;
            if report.unmatched() > 0 {
                tracing::warn!(
                    file = %file.display(),
                    "{}",
                    report.describe()
                );
            }
            Some((points, report))
        }
        None => None,
    };
    let pointer = || -> anyhow::Result<PointerMethod> {
        let Some(model) = &args.model else {
            bail!(
                "--method {} needs --model POINTER.onnx (or --import-points FILE)",
                if args.method == MethodArg::Fit {
                    "fit"
                } else {
                    "model"
                }
            );
        };
        let mut opts = PointerOptions::new().card(args.card.clone());
        if let Some(batch) = args.batch {
            opts = opts.batch(batch);
        }
        if let Some(threads) = args.threads {
            opts = opts.threads(threads);
        }
        PointerMethod::load(model, &opts)
            .map_err(pointer_hint)
            .with_context(|| format!("loading model {}", model.display()))
    };
    Ok(match args.method {
        MethodArg::Projection => match imported {
            Some((points, report)) => (Box::new(points), Some(report), None),
            None => {
                let camera =
                    tracekit_annotate::camera_of(reader, args.camera.as_deref()).map_err(hint)?;
                let mut opts = ProjectionOptions::new();
                if let Some(offset) = &args.tool_offset {
                    opts = opts.tool_offset(parse_tool_offset(offset).map_err(hint)?);
                }
                (
                    Box::new(Projection::new(reader.dir(), camera, &opts).map_err(hint)?),
                    None,
                    None,
                )
            }
        },
        MethodArg::Model => {
            if imported.is_some() {
                bail!("--import-points and --method model are two sources of points: choose one");
            }
            (Box::new(pointer()?), None, None)
        }
        MethodArg::Fit => {
            let mut opts = FitOptions::new()
                .use_intrinsics(!args.no_intrinsics)
                .max_cameras(args.max_cameras);
            if let Some(frames) = args.fit_frames {
                opts = opts.frames(frames);
            }
            if let Some(file) = &args.intrinsics {
                opts = opts.intrinsics(Some(read_intrinsics(file)?));
            }
            let (fit, report) = match imported {
                Some((points, report)) => (
                    FitMethod::prepare(reader, &points, &opts)
                        .map_err(hint)
                        .context("fitting the camera")?,
                    Some(report),
                ),
                None => {
                    let inner = pointer()?;
                    (
                        FitMethod::prepare(reader, &inner, &opts)
                            .map_err(hint)
                            .context("fitting the camera")?,
                        None,
                    )
                }
            };
            let fit_report = fit.report().clone();
            (Box::new(fit), report, Some(fit_report))
        }
    })
}

/// A camera (intrinsics, optional distortion and flip) from a JSON file.
fn read_intrinsics(file: &std::path::Path) -> anyhow::Result<tracekit_schema::Camera> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("reading intrinsics {}", file.display()))?;
    let camera: tracekit_schema::Camera = serde_json::from_str(&text).with_context(|| {
        format!(
            "intrinsics {}: expected a camera as in dataset.json cameras[].calibration \
             ({{\"width\", \"height\", \"intrinsics\": {{\"fx\", \"fy\", \"cx\", \"cy\"}}, \
             optional \"distortion\" and \"flip\"}})",
            file.display()
        )
    })?;
    camera
        .check()
        .with_context(|| format!("intrinsics {}", file.display()))?;
    Ok(camera)
}

/// One line per fitted camera, on stderr beside the log.
fn report_fit(fit: &FitReport) {
    for (i, g) in fit.cameras.iter().enumerate() {
        tracing::info!(
            "camera {i} ({:?}{}) for episodes {}..={} ({} projected): {} of {} points inliers, RMS {:.2} px{}",
            g.model,
            if g.focal_scale != 1.0 {
                format!(", focal x{:.3}", g.focal_scale)
            } else {
                String::new()
            },
            g.first_episode,
            g.last_episode,
            g.episodes.len(),
            g.inliers,
            g.correspondences,
            g.rmse_px,
            if g.good {
                ""
            } else {
                ": poor, raw points kept"
            }
        );
    }
    // Episodes of a poor group are said by the group's line; the others one by one.
    let placed: Vec<_> = fit
        .episodes
        .iter()
        .filter(|e| e.fallback && e.camera.is_some_and(|g| fit.cameras[g].good))
        .collect();
    for e in placed.iter().take(10) {
        tracing::warn!(
            "episode {} keeps the raw points: {}",
            e.episode,
            e.reason.as_deref().unwrap_or("")
        );
    }
    if placed.len() > 10 {
        tracing::warn!(
            "{} more episodes keep the raw points (annotation.json method_info.episodes)",
            placed.len() - 10
        );
    }
}

fn report(
    summary: &Summary,
    import: Option<&ImportReport>,
    fit: Option<&FitReport>,
    started: Instant,
    json: bool,
) -> anyhow::Result<()> {
    let secs = started.elapsed().as_secs_f64();
    if json {
        let mut value = serde_json::to_value(summary)?;
        value["elapsed_secs"] = serde_json::json!(secs);
        value["frames_per_sec"] = serde_json::json!(summary.frames as f64 / secs.max(1e-9));
        if let Some(import) = import {
            value["import"] = serde_json::to_value(import)?;
        }
        if let Some(fit) = fit {
            value["fit"] = serde_json::json!({
                "intrinsics_known": fit.intrinsics_known,
                "cameras": fit.cameras.iter().map(|g| serde_json::json!({
                    "model": g.model,
                    "first_episode": g.first_episode,
                    "last_episode": g.last_episode,
                    "episodes": g.episodes,
                    "correspondences": g.correspondences,
                    "inliers": g.inliers,
                    "rmse_px": g.rmse_px,
                    "focal_scale": g.focal_scale,
                    "good": g.good,
                })).collect::<Vec<_>>(),
                "fallback_episodes": fit.fallback_episodes(),
                "fit_secs": fit.fit_secs,
            });
        }
        super::say(serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    let what = match summary.shard {
        Some(s) => format!("shard {}/{}: ", s.index, s.count),
        None => String::new(),
    };
    let resumed = if summary.resumed_episodes > 0 {
        format!(" ({} resumed)", summary.resumed_episodes)
    } else {
        String::new()
    };
    let flagged = if summary.flagged.is_empty() {
        "no episode flagged".to_string()
    } else {
        let first: Vec<String> = summary
            .flagged
            .keys()
            .take(8)
            .map(|e| e.to_string())
            .collect();
        format!(
            "{} episodes flagged ({}{})",
            summary.flagged.len(),
            first.join(", "),
            if summary.flagged.len() > 8 {
                ", .."
            } else {
                ""
            }
        )
    };
    let unmatched = match import {
        Some(r) if r.unmatched() > 0 => {
            format!(", {} imported rows matched no frame", r.unmatched())
        }
        _ => String::new(),
    };
    let fitted = match fit {
        Some(f) => format!(
            ", {} of {} camera{} fitted ({}) to {} of {} points, RMS {:.2} px in {:.2} s",
            f.cameras.iter().filter(|g| g.good).count(),
            f.cameras.len(),
            if f.cameras.len() == 1 { "" } else { "s" },
            if f.intrinsics_known {
                "pose, intrinsics known"
            } else {
                "full camera"
            },
            f.inliers,
            f.correspondences,
            f.rmse_px,
            f.fit_secs
        ),
        None => String::new(),
    };
    super::say(format!(
        "{what}annotated {} episodes{resumed}, {} frames with {} (K = {}) in {:.1} s: {:.1}% valid, {} filled, {}{unmatched}{fitted} -> {}",
        summary.episodes,
        summary.frames,
        summary.method,
        summary.k,
        secs,
        100.0 * summary.valid_fraction,
        summary.filled_frames,
        flagged,
        summary.output.display()
    ));
    Ok(())
}
