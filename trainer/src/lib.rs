//! tracekit-trainer: a small CPU implementation of the ICLR policy (a causal transformer over
//! state, reasoning and action tokens of prompt and target episodes) that trains on the shards
//! `tracekit export` writes and checks that the data trains.
//!
//! ```no_run
//! use tracekit_trainer::{RunOptions, TrainOptions, Variant, run};
//! let options = RunOptions::new("shards", "shards/runs/ours")
//!     .variants(vec![Variant::Ours])
//!     .train_options(TrainOptions::new().steps(300))
//!     .check(true);
//! let summary = run(&options, &())?;
//! assert!(summary.passed);
//! # Ok::<(), tracekit_trainer::Error>(())
//! ```
//!
//! The surface is the re-exports below: [`run`] / [`run_with`] and their options and
//! summaries (what `tracekit train` uses), [`train()`] and [`evaluate`] on in-memory
//! [`TrainingData`] (what the benchmark uses), [`load_checkpoint`], the closed-loop [`Environments`] a simulator
//! implements, and [`Error`]. Every module is implementation, to be reached through these
//! root paths: `batch` (sequences and
//! batches), `checkpoint` (safetensors), `closed_loop` (rollouts), `data` (loading shards),
//! `encoder` (the frozen patch encoder), `error`, `eval` (offline errors), `manifest` (shard
//! metadata and normalisation), `model` (the policy), `nn` (layers), `run` (a whole run) and
//! `train` (the training loop).

#![warn(missing_docs)]

mod batch;
mod checkpoint;
mod closed_loop;
mod data;
mod encoder;
mod error;
mod eval;
#[cfg(test)]
pub(crate) mod fixture;
mod manifest;
mod model;
mod nn;
mod run;
mod train;

pub use batch::{SequencePlan, SequenceShape};
pub use checkpoint::load as load_checkpoint;
pub use closed_loop::{
    ClosedLoopOptions, ClosedLoopRun, Environment, Environments, Observation, Outcome,
    RolloutResult, Row,
};
pub use data::{ACTION_DIM, EpisodeData, STATE_DIM, TrainingData};
pub use encoder::PatchEncoder;
pub use error::{
    CheckpointProblem, ColumnProblem, EnvironmentError, EpisodeProblem, Error, ObservationProblem,
    OptionsProblem, Result, StatsProblem,
};
pub use eval::{Errors, evaluate};
pub use manifest::{Normaliser, Split};
pub use model::{ModelConfig, Policy, Variant};
pub use nn::Params;
pub use run::{
    Checks, HeldOutCheck, InContextCheck, ModelSummary, RunOptions, RunSummary, TRAIN_LOSS_RATIO,
    TrainLossCheck, run, run_with,
};
pub use train::{StepMetrics, TrainOptions, Trained, train};
