//! The shard directory's `manifest.json` and `stats.json` through the shared
//! `tracekit_schema::shards` types, and the normalisation the trainer derives from the stats.

use std::path::Path;

/// A split of the shards (`train`, `val`, `unseen`).
pub use tracekit_schema::shards::SplitName as Split;
pub(crate) use tracekit_schema::shards::{Manifest, Stats};

use crate::error::StatsProblem;
use crate::{Error, Result};

/// Mean and std (floored, so constant components do not blow up) of feature `name` of
/// `stats.json`, checked to have `dim` components.
pub(crate) fn normaliser(stats: &Stats, dir: &Path, name: &str, dim: usize) -> Result<Normaliser> {
    let path = dir.join(tracekit_schema::shards::STATS_JSON);
    let s = stats.get(name).ok_or_else(|| Error::Stats {
        path: path.clone(),
        problem: StatsProblem::Missing {
            feature: name.to_string(),
        },
    })?;
    if s.mean.len() != dim || s.std.len() != dim {
        return Err(Error::Stats {
            path,
            problem: StatsProblem::Components {
                feature: name.to_string(),
                means: s.mean.len(),
                stds: s.std.len(),
                expected: dim,
            },
        });
    }
    if s.mean.iter().chain(&s.std).any(|v| !v.is_finite()) {
        return Err(Error::Stats {
            path,
            problem: StatsProblem::NotFinite {
                feature: name.to_string(),
            },
        });
    }
    Ok(Normaliser {
        mean: s.mean.iter().map(|&v| v as f32).collect(),
        std: s.std.iter().map(|&v| (v as f32).max(1e-3)).collect(),
    })
}

/// (x - mean) / std per component, from the shards' `stats.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct Normaliser {
    /// Mean of each component.
    pub mean: Vec<f32>,
    /// Standard deviation of each component, at least 1e-3.
    pub std: Vec<f32>,
}

impl Normaliser {
    /// The normaliser of `dim` components that changes nothing (mean 0, std 1).
    pub fn identity(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    /// Undo [`Normaliser::apply`] on a row-major [rows, dim] buffer in place.
    pub(crate) fn invert(&self, values: &mut [f32]) {
        let dim = self.mean.len();
        for row in values.chunks_exact_mut(dim) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = *v * s + m;
            }
        }
    }

    /// Normalise a row-major [rows, dim] buffer in place.
    pub(crate) fn apply(&self, values: &mut [f32]) {
        let dim = self.mean.len();
        for row in values.chunks_exact_mut(dim) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }
}
