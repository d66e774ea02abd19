//! Errors of the pointer trainer: every variant names the dataset (and the episode, frame or
//! camera) a user has to look at and keeps the error it came from as its source. Messages
//! never name command-line flags; a command line adds its own hints by matching the variant.

use std::path::PathBuf;

/// What can go wrong loading the annotated frames or training a pointer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The dataset, its annotations or an episode's steps could not be read.
    #[error("dataset {}", dataset.display())]
    Dataset {
        /// The dataset folder.
        dataset: PathBuf,
        /// Why.
        #[source]
        source: tracekit_schema::Error,
    },
    /// The dataset has no `annotations/` to take labels from.
    #[error("dataset {} has no annotations to learn from", dataset.display())]
    NoAnnotations {
        /// The dataset folder.
        dataset: PathBuf,
    },
    /// The chosen camera is not one of the dataset's.
    #[error(
        "dataset {}: camera {camera:?} does not exist (cameras: {})",
        dataset.display(), known.join(", ")
    )]
    NoCamera {
        /// The dataset folder.
        dataset: PathBuf,
        /// The camera asked for.
        camera: String,
        /// The dataset's cameras.
        known: Vec<String>,
    },
    /// The annotations are points of another camera than the chosen one.
    #[error(
        "dataset {}: the annotations are points of camera {annotated:?}, not of {camera:?}",
        dataset.display()
    )]
    OtherCamera {
        /// The dataset folder.
        dataset: PathBuf,
        /// The camera asked for.
        camera: String,
        /// The camera of the annotations.
        annotated: String,
    },
    /// A chosen episode is not in the dataset.
    #[error("dataset {}: episode {episode} does not exist", dataset.display())]
    NoEpisode {
        /// The dataset folder.
        dataset: PathBuf,
        /// The episode asked for.
        episode: i64,
    },
    /// Too few annotated frames have a trustworthy point.
    #[error(
        "dataset {}: only {valid} valid annotated frames ({left_out} frames have no point or a flagged one); training needs at least {needed}",
        dataset.display()
    )]
    TooFewFrames {
        /// The dataset folder.
        dataset: PathBuf,
        /// Frames with a trustworthy point.
        valid: usize,
        /// Fewest frames a training run accepts.
        needed: usize,
        /// Annotated frames left out (no point, filled, rejected, outside, jump).
        left_out: usize,
    },
    /// Too few frames are left for training once the held-out episodes are set aside.
    #[error(
        "dataset {}: only {valid} valid annotated frames (after holding out episodes {held_out:?}); training needs at least {needed}",
        dataset.display()
    )]
    TooFewTrainingFrames {
        /// The dataset folder.
        dataset: PathBuf,
        /// Frames of the training episodes.
        valid: usize,
        /// Fewest frames a training run accepts.
        needed: usize,
        /// The held-out episodes.
        held_out: Vec<i64>,
    },
    /// An annotated frame's image could not be decoded.
    #[error(
        "dataset {}: episode {episode} frame {frame}: the image does not decode",
        dataset.display()
    )]
    Image {
        /// The dataset folder.
        dataset: PathBuf,
        /// The episode.
        episode: i64,
        /// The frame within the episode.
        frame: usize,
        /// The decoder's error.
        #[source]
        source: Box<image::ImageError>,
    },
    /// The training crop does not fit the network: a multiple of the heatmap stride, at least
    /// 32 pixels and at most the input size.
    #[error("invalid option: crop {crop} must be a multiple of {stride} in 32..={input}")]
    Crop {
        /// Side of the training crops, in input pixels.
        crop: usize,
        /// The heatmap's stride.
        stride: usize,
        /// The network's input size.
        input: u32,
    },
    /// The optimiser steps or the batch are zero.
    #[error("invalid option: the steps and the batch must be at least 1")]
    NoSteps,
    /// The tensor library failed.
    #[error("training")]
    Tensor(#[from] candle_core::Error),
    /// The training loss became NaN or infinite.
    #[error("training diverged at step {step} (loss {loss})")]
    Diverged {
        /// The optimiser step (0-based).
        step: usize,
        /// The loss.
        loss: f32,
    },
}

/// `Result` with [`Error`] as the default error type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
