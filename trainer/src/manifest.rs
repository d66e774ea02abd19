//! Reading `manifest.json` and `stats.json` of a shard directory (the training-shard
//! contract of `tracekit export`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::{Error, Result};

/// Which split a shard belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    Train,
    Val,
    Unseen,
}

#[derive(Clone, Debug, Deserialize)]
pub struct ManifestTask {
    pub task_index: i64,
    pub task: String,
}

#[derive(Clone, Debug, Deserialize)]
pub struct ManifestEpisode {
    pub episode_index: i64,
    pub task_index: i64,
    pub row_start: usize,
    pub row_count: usize,
}

#[derive(Clone, Debug, Deserialize)]
pub struct ManifestShard {
    pub file: String,
    pub split: Split,
    pub rows: usize,
    pub episodes: Vec<ManifestEpisode>,
}

/// `manifest.json`.
#[derive(Clone, Debug)]
pub struct Manifest {
    pub k: usize,
    pub cameras: Vec<String>,
    /// (width, height) per camera, in the order of `cameras`, when the manifest gives it.
    pub image_sizes: Vec<Option<(u32, u32)>>,
    pub tasks: Vec<ManifestTask>,
    pub shards: Vec<ManifestShard>,
}

#[derive(Deserialize)]
struct RawManifest {
    format: String,
    version: u32,
    #[serde(alias = "K", alias = "trace_points")]
    k: usize,
    cameras: Vec<serde_json::Value>,
    #[serde(default)]
    image_sizes: Option<serde_json::Value>,
    tasks: Vec<ManifestTask>,
    shards: Vec<ManifestShard>,
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })
}

fn size_of(v: &serde_json::Value) -> Option<(u32, u32)> {
    if let Some(a) = v.as_array() {
        let w = a.first()?.as_u64()?;
        let h = a.get(1)?.as_u64()?;
        return Some((u32::try_from(w).ok()?, u32::try_from(h).ok()?));
    }
    let w = v.get("width")?.as_u64()?;
    let h = v.get("height")?.as_u64()?;
    Some((u32::try_from(w).ok()?, u32::try_from(h).ok()?))
}

impl Manifest {
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("manifest.json");
        let value = read_json(&path)?;
        let bad = |message: String| Error::Manifest {
            path: path.clone(),
            message,
        };
        let raw: RawManifest = serde_json::from_value(value).map_err(|source| Error::Json {
            path: path.clone(),
            source,
        })?;
        if raw.format != "tracekit-shards" {
            return Err(bad(format!(
                "format is `{}`, expected `tracekit-shards`",
                raw.format
            )));
        }
        if raw.version != 1 {
            return Err(bad(format!(
                "version {} is not supported (this trainer reads version 1)",
                raw.version
            )));
        }
        if raw.k == 0 {
            return Err(bad("K (points per trace) is 0".into()));
        }
        // Cameras are names, or objects with a name and an image size.
        let mut cameras = Vec::new();
        let mut image_sizes = Vec::new();
        for c in &raw.cameras {
            if let Some(name) = c.as_str() {
                cameras.push(name.to_string());
                image_sizes.push(None);
            } else if let Some(name) = c.get("name").and_then(|n| n.as_str()) {
                cameras.push(name.to_string());
                image_sizes.push(size_of(c));
            } else {
                return Err(bad(format!("camera entry {c} has no name")));
            }
        }
        if let Some(sizes) = &raw.image_sizes {
            for (name, size) in cameras.iter().zip(image_sizes.iter_mut()) {
                if let Some(v) = sizes.get(name) {
                    *size = size_of(v);
                }
            }
        }
        if cameras.is_empty() {
            return Err(bad("no cameras listed".into()));
        }
        for shard in &raw.shards {
            let mut end = 0;
            for ep in &shard.episodes {
                if ep.row_start < end || ep.row_start + ep.row_count > shard.rows {
                    return Err(bad(format!(
                        "shard {}: episode {} has rows {}..{} outside the shard's {} rows or overlapping another episode",
                        shard.file,
                        ep.episode_index,
                        ep.row_start,
                        ep.row_start + ep.row_count,
                        shard.rows
                    )));
                }
                end = ep.row_start + ep.row_count;
            }
        }
        Ok(Self {
            k: raw.k,
            cameras,
            image_sizes,
            tasks: raw.tasks,
            shards: raw.shards,
        })
    }

    pub fn task_name(&self, task_index: i64) -> Option<&str> {
        self.tasks
            .iter()
            .find(|t| t.task_index == task_index)
            .map(|t| t.task.as_str())
    }
}

/// Per-component statistics of one feature.
#[derive(Clone, Debug, Deserialize)]
pub struct FeatureStats {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// `stats.json`: feature name -> statistics.
#[derive(Clone, Debug)]
pub struct Stats {
    pub path: PathBuf,
    pub features: BTreeMap<String, FeatureStats>,
}

impl Stats {
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join("stats.json");
        let value = read_json(&path)?;
        let map = value.get("features").cloned().unwrap_or(value);
        let obj = map.as_object().ok_or_else(|| Error::Stats {
            path: path.clone(),
            message: "expected an object of features".into(),
        })?;
        let mut features = BTreeMap::new();
        for (name, v) in obj {
            if let Ok(s) = serde_json::from_value::<FeatureStats>(v.clone()) {
                features.insert(name.clone(), s);
            }
        }
        Ok(Self { path, features })
    }

    /// Mean and std (floored, so constant components do not blow up) of `name`, checked to
    /// have `dim` components.
    pub fn normaliser(&self, name: &str, dim: usize) -> Result<Normaliser> {
        let s = self.features.get(name).ok_or_else(|| Error::Stats {
            path: self.path.clone(),
            message: format!("no statistics for `{name}`"),
        })?;
        if s.mean.len() != dim || s.std.len() != dim {
            return Err(Error::Stats {
                path: self.path.clone(),
                message: format!(
                    "`{name}` has {} means and {} stds, expected {dim}",
                    s.mean.len(),
                    s.std.len()
                ),
            });
        }
        if s.mean.iter().chain(&s.std).any(|v| !v.is_finite()) {
            return Err(Error::Stats {
                path: self.path.clone(),
                message: format!("`{name}` has a non-finite mean or std"),
            });
        }
        Ok(Normaliser {
            mean: s.mean.iter().map(|&v| v as f32).collect(),
            std: s.std.iter().map(|&v| (v as f32).max(1e-3)).collect(),
        })
    }
}

/// (x - mean) / std per component.
#[derive(Clone, Debug, PartialEq)]
pub struct Normaliser {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Normaliser {
    pub fn identity(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    /// Normalise a row-major [rows, dim] buffer in place.
    pub fn apply(&self, values: &mut [f32]) {
        let dim = self.mean.len();
        for row in values.chunks_exact_mut(dim) {
            for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *v = (*v - m) / s;
            }
        }
    }
}
