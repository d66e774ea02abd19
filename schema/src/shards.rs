//! Task splits (`splits.json`), training-shard manifests (`manifest.json`) and feature
//! statistics (`stats.json`), shared by `tracekit split`, `tracekit export` and the trainer.
//!
//! ```text
//! DATASET/splits.json                 Splits: seed, rules, seen / unseen / too-small tasks, episode lists
//! SHARDS/manifest.json                Manifest: K, cameras and image sizes, tasks, shards with row ranges
//! SHARDS/stats.json                   Stats: per feature count, mean, std, min, max, q01, q99
//! SHARDS/<split>/shard-NNNNN.parquet  one row per step (see [`shard_schema`])
//! ```
//!
//! A loader draws same-task episodes from the manifest alone:
//!
//! ```no_run
//! # fn main() -> tracekit_schema::Result<()> {
//! use tracekit_schema::shards::{Manifest, SplitName};
//! let manifest = Manifest::load(std::path::Path::new("shards"))?;
//! for task in manifest.tasks_in(SplitName::Train) {
//!     let episodes = manifest.episodes_of_task(task.task_index, SplitName::Train);
//!     println!("{}: {} episodes", task.task, episodes.len());
//! }
//! # Ok(()) }
//! ```
//!
//! One module per file: `splits` (the split rules and `splits.json`), `manifest`
//! (`manifest.json` and the shard schema), `stats` (`stats.json`); their types are re-exported
//! here. The shards themselves are written by `tracekit-export`.

use std::path::Path;

use crate::{Error, Result};

mod manifest;
mod splits;
mod stats;

pub use manifest::{
    MANIFEST_JSON, Manifest, ManifestTask, SHARDS_FORMAT, ShardCamera, ShardEpisode, ShardRecord,
    shard_file, shard_schema,
};
pub use splits::{
    ExcludedTask, SPLITS_FORMAT, SplitName, SplitOptions, SplitTask, Splits, UnseenRule, ValRule,
};
pub use stats::{FeatureStats, STATS_JSON, Stats};

/// The version of `splits.json`, `manifest.json` and `stats.json` this crate reads and writes.
pub const SHARDS_VERSION: u32 = 1;

fn check_format(path: &Path, found: &str, version: u32, expected: &'static str) -> Result<()> {
    if found != expected || version != SHARDS_VERSION {
        return Err(Error::UnsupportedFormat {
            path: path.to_path_buf(),
            found: found.to_string(),
            version,
            expected,
            expected_version: SHARDS_VERSION,
        });
    }
    Ok(())
}
