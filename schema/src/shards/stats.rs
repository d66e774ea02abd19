//! `stats.json`: per-feature statistics of the training episodes, for normalisation.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::ShardsProblem;
use crate::fsio::{load_json, save_json};
use crate::{Error, Result};

/// The statistics' file name inside a shards folder.
pub const STATS_JSON: &str = "stats.json";

/// Statistics of one feature, per component (over training episodes only). Trace features
/// count valid points only, so `count` differs between components.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureStats {
    /// Values counted.
    pub count: Vec<u64>,
    /// Mean.
    pub mean: Vec<f64>,
    /// Population standard deviation (numpy's default, ddof = 0).
    pub std: Vec<f64>,
    /// Smallest value.
    pub min: Vec<f64>,
    /// Largest value.
    pub max: Vec<f64>,
    /// 1 % and 99 % quantiles, linear interpolation between order statistics (numpy's default).
    pub q01: Vec<f64>,
    /// 99 % quantile.
    pub q99: Vec<f64>,
}

impl FeatureStats {
    /// Number of components.
    pub fn len(&self) -> usize {
        self.mean.len()
    }
    /// Whether the feature has no components.
    pub fn is_empty(&self) -> bool {
        self.mean.is_empty()
    }
}

/// The contents of `stats.json`: feature name (`observation.state`, `action`, `trace_px`,
/// `trace_norm`) to its statistics.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Stats {
    /// Feature name to its statistics.
    pub features: BTreeMap<String, FeatureStats>,
}

impl Stats {
    /// Reads `SHARDS/stats.json`.
    pub fn load(shards_dir: &Path) -> Result<Stats> {
        let path = shards_dir.join(STATS_JSON);
        let stats: Stats = load_json(&path)?;
        for (name, f) in &stats.features {
            let n = f.mean.len();
            if [&f.std, &f.min, &f.max, &f.q01, &f.q99]
                .iter()
                .any(|v| v.len() != n)
                || f.count.len() != n
            {
                return Err(Error::Shards {
                    path,
                    problem: ShardsProblem::StatLengths {
                        feature: name.clone(),
                    },
                });
            }
        }
        Ok(stats)
    }

    /// Writes `SHARDS/stats.json` atomically.
    pub fn save(&self, shards_dir: &Path) -> Result<()> {
        save_json(&shards_dir.join(STATS_JSON), self)
    }

    /// The statistics of `feature`, if exported.
    pub fn get(&self, feature: &str) -> Option<&FeatureStats> {
        self.features.get(feature)
    }
}
