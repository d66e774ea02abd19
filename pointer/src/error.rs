//! Errors of the pointer trainer.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("dataset {dataset}: {source}")]
    Dataset {
        dataset: PathBuf,
        #[source]
        source: tracekit_schema::Error,
    },
    #[error(
        "dataset {dataset} has no annotations to learn from (run `tracekit annotate` with --method projection, fit or --import-points first)"
    )]
    NoAnnotations { dataset: PathBuf },
    #[error("dataset {dataset}: camera {camera:?} does not exist (cameras: {known})")]
    NoCamera {
        dataset: PathBuf,
        camera: String,
        known: String,
    },
    #[error(
        "dataset {dataset}: the annotations are points of camera {annotated:?}, not of {camera:?}"
    )]
    OtherCamera {
        dataset: PathBuf,
        camera: String,
        annotated: String,
    },
    #[error("dataset {dataset}: episode {episode} does not exist")]
    NoEpisode { dataset: PathBuf, episode: i64 },
    #[error(
        "dataset {dataset}: only {valid} valid annotated frames ({why}); training needs at least {needed}"
    )]
    TooFewFrames {
        dataset: PathBuf,
        valid: usize,
        needed: usize,
        why: String,
    },
    #[error(
        "dataset {dataset}: episode {episode} frame {frame}: the image does not decode: {message}"
    )]
    Image {
        dataset: PathBuf,
        episode: i64,
        frame: usize,
        message: String,
    },
    #[error("invalid option: {0}")]
    Option(String),
    #[error("training: {0}")]
    Tensor(#[from] candle_core::Error),
    #[error("training diverged at step {step} (loss {loss})")]
    Diverged { step: usize, loss: f32 },
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
