//! One shard of a convert split over a job array (`tracekit convert ... --shard I/N`).
//!
//! Every shard lists and sorts all the inputs the same way, takes its block
//! ([`Shard::share`]) and converts it with [`convert`] into its own complete dataset,
//! `DATASET/shards/convert-IIIII-of-NNNNN/` (resumable like any convert), beside a
//! `shard.json` that records the whole run's plan: every input, the options that shape the
//! output, the part size and the one-process command line. It is marked finished when the
//! shard's convert ends. `tracekit_schema::merge` joins the finished shards.
//!
//! ```no_run
//! # use tracekit_convert::{ConvertOptions, ShardRun};
//! # use tracekit_schema::Shard;
//! let options = ConvertOptions::new();
//! let run = ShardRun::prepare(&["rec".into()], "ds".as_ref(), Shard::parse("0/4")?, &options)?;
//! println!("{} of the inputs", run.files().len());
//! let summary = run.run(&options)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::{Path, PathBuf};

use serde::Serialize;
use tracekit_schema::{Shard, ShardPlan};
use tracekit_schema::{begin_shard, finish_shard};

use crate::error::{Error, Result};
use crate::pipeline::{ConvertOptions, ConvertSummary, convert, expand_inputs, source_name};

/// A shard's share of the inputs, planned (nothing written yet).
pub struct ShardRun {
    dataset: PathBuf,
    plan: ShardPlan,
    files: Vec<PathBuf>,
}

/// What a shard did.
#[derive(Debug, Clone, Serialize)]
pub struct ShardSummary {
    /// The shard, `I/N`.
    pub shard: String,
    /// The folder the shard wrote.
    pub dir: String,
    /// Inputs of the whole run, and this shard's share of them.
    pub inputs: usize,
    /// Inputs of this shard.
    pub share: usize,
    /// The shard's convert (absent when its share was empty or nothing in it converted).
    pub convert: Option<ConvertSummary>,
    /// Why nothing converted, when nothing did ([`Error::NothingConverted`]; its message in
    /// JSON).
    #[serde(serialize_with = "message")]
    pub nothing_converted: Option<std::sync::Arc<Error>>,
}

fn message<S: serde::Serializer>(
    error: &Option<std::sync::Arc<Error>>,
    s: S,
) -> std::result::Result<S::Ok, S::Error> {
    match error {
        Some(e) => s.serialize_some(&e.to_string()),
        None => s.serialize_none(),
    }
}

impl ShardRun {
    /// Lists the inputs as [`convert`] would and picks this shard's share.
    pub fn prepare(
        inputs: &[PathBuf],
        dataset: &Path,
        shard: Shard,
        options: &ConvertOptions,
    ) -> Result<Self> {
        let all = expand_inputs(inputs, options.readers())?;
        let names: Vec<String> = all.iter().map(|p| source_name(p)).collect();
        let plan = ShardPlan::new(
            shard,
            names,
            options.settings(),
            options.effective_part_size(),
            options.command_line().to_string(),
        )
        .map_err(|source| Error::Schema {
            path: dataset.to_path_buf(),
            source,
        })?;
        let files = plan.share().into_iter().map(|i| all[i].clone()).collect();
        Ok(Self {
            dataset: dataset.to_path_buf(),
            plan,
            files,
        })
    }

    /// This shard's inputs, in input order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Converts the share into the shard's folder and marks the shard finished. A share in
    /// which nothing converts (every input failed or was left out) is a finished shard
    /// without episodes: the run as a whole may still have some.
    pub fn run(self, options: &ConvertOptions) -> Result<ShardSummary> {
        let schema_err = |source| Error::Schema {
            path: self.dataset.clone(),
            source,
        };
        let dir = begin_shard(&self.dataset, &self.plan).map_err(schema_err)?;
        let mut summary = ShardSummary {
            shard: self.plan.shard.to_string(),
            dir: dir.display().to_string(),
            inputs: self.plan.inputs.len(),
            share: self.files.len(),
            convert: None,
            nothing_converted: None,
        };
        let mut failures = Vec::new();
        if !self.files.is_empty() {
            match convert(&self.files, &dir, options) {
                Ok(s) => {
                    failures = s
                        .failures
                        .iter()
                        .map(|f| format!("{}: {}", f.path, f.error))
                        .collect();
                    summary.convert = Some(s);
                }
                Err(e @ Error::NothingConverted { .. }) => {
                    failures.push(e.to_string());
                    summary.nothing_converted = Some(std::sync::Arc::new(e));
                }
                Err(e) => return Err(e),
            }
        }
        finish_shard(&self.dataset, &self.plan, failures).map_err(schema_err)?;
        Ok(summary)
    }
}
