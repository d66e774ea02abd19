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
//! let summary = run(&options, &mut |_, _| {})?;
//! assert!(summary.passed);
//! # Ok::<(), tracekit_trainer::Error>(())
//! ```

pub mod batch;
pub mod checkpoint;
pub mod closed_loop;
pub mod data;
pub mod encoder;
pub mod error;
pub mod eval;
#[cfg(test)]
pub(crate) mod fixture;
pub mod manifest;
pub mod model;
pub mod nn;
// The path `crate::rng` that `closed_loop` uses: the generator is the schema crate's.
use tracekit_schema::rng;
pub mod run;
pub mod train;

pub use closed_loop::{ClosedLoopOptions, Environment, Environments, Observation, Outcome};
pub use error::{Error, Result};
pub use model::{ModelConfig, Policy, Variant};
pub use run::{RunOptions, RunSummary, run, run_with};
pub use train::{StepMetrics, TrainOptions};
