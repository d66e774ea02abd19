//! `manifest.json` and the shard files it lists: cameras, tasks, shards with the row range of
//! every episode, and the Arrow schema of a shard.

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use serde::{Deserialize, Serialize};

use super::{SplitName, check_format};
use crate::error::ShardsProblem;
use crate::format::{self, ACTION_DIM, STATE_DIM};
use crate::fsio::{load_json, save_json};
use crate::{Error, Result};

/// `manifest.json`'s `format` value.
pub const SHARDS_FORMAT: &str = "tracekit-shards";
/// The manifest's file name inside a shards folder.
pub const MANIFEST_JSON: &str = "manifest.json";

/// A camera's images as stored in the shards.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardCamera {
    /// The camera's name in `dataset.json`.
    pub name: String,
    /// `third_view`, `wrist` or `other` (as in `dataset.json`).
    pub role: String,
    /// Size of the images in the shards.
    pub width: u32,
    /// Height of the images in the shards.
    pub height: u32,
    /// `jpeg` or `png`.
    pub encoding: String,
    /// Size of the images in the dataset.
    pub source_width: u32,
    /// Height of the images in the dataset.
    pub source_height: u32,
    /// The centre crop taken from the dataset image before resizing, `[x0, y0, width, height]`
    /// in dataset pixels; `None` when the images are copied unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop: Option<[u32; 4]>,
}

/// A task as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ManifestTask {
    /// The dataset's task index.
    pub task_index: i64,
    /// The language label.
    pub task: String,
    /// The task's group (e.g. the scene).
    pub group: String,
    /// Whether the task is held out (its episodes are in `unseen` shards only).
    pub unseen: bool,
}

/// One episode inside a shard: rows `row_start..row_start + row_count` of the shard file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardEpisode {
    /// The dataset's episode index.
    pub episode_index: i64,
    /// Its task index.
    pub task_index: i64,
    /// First row of the episode in the shard file.
    pub row_start: u64,
    /// Rows (steps) of the episode.
    pub row_count: u64,
}

/// One shard file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardRecord {
    /// Path relative to the shards folder, e.g. `train/shard-00000.parquet`.
    pub file: String,
    /// The split the shard belongs to.
    pub split: SplitName,
    /// Rows of the file.
    pub rows: u64,
    /// Size of the file in bytes.
    pub bytes: u64,
    /// In row order.
    pub episodes: Vec<ShardEpisode>,
}

/// The contents of `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// `"tracekit-shards"`.
    pub format: String,
    /// Format version of the shards.
    pub version: u32,
    /// Trace points per step; 0 when exported without traces (no trace columns).
    pub k: usize,
    /// The camera the traces refer to (their pixels are in its shard images).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trace_camera: Option<String>,
    /// Steps per second.
    pub fps: f64,
    /// In the order of the image columns.
    pub cameras: Vec<ShardCamera>,
    /// Names of `observation.state`'s components.
    pub state_names: Vec<String>,
    /// Names of `action`'s components.
    pub action_names: Vec<String>,
    /// The dataset exported, and the split seed used.
    pub source: String,
    /// The seed of the split (`splits.json`).
    pub split_seed: u64,
    /// Every task with episodes in the shards, by task index.
    pub tasks: Vec<ManifestTask>,
    /// Every shard file, by split and in order.
    pub shards: Vec<ShardRecord>,
}

impl Manifest {
    /// Reads `SHARDS/manifest.json` and checks that every row range lies inside its shard.
    pub fn load(shards_dir: &Path) -> Result<Manifest> {
        let path = shards_dir.join(MANIFEST_JSON);
        let manifest: Manifest = load_json(&path)?;
        check_format(&path, &manifest.format, manifest.version, SHARDS_FORMAT)?;
        for shard in &manifest.shards {
            let mut next = 0u64;
            for e in &shard.episodes {
                if e.row_start != next {
                    return Err(Error::Shards {
                        path,
                        problem: ShardsProblem::RowStart {
                            file: shard.file.clone(),
                            episode: e.episode_index,
                            row_start: e.row_start,
                            expected: next,
                        },
                    });
                }
                next += e.row_count;
            }
            if next != shard.rows {
                return Err(Error::Shards {
                    path,
                    problem: ShardsProblem::Rows {
                        file: shard.file.clone(),
                        rows: shard.rows,
                        covered: next,
                    },
                });
            }
        }
        Ok(manifest)
    }

    /// Writes `SHARDS/manifest.json` atomically.
    pub fn save(&self, shards_dir: &Path) -> Result<()> {
        save_json(&shards_dir.join(MANIFEST_JSON), self)
    }

    /// The shards of one split.
    pub fn shards_of(&self, split: SplitName) -> impl Iterator<Item = &ShardRecord> {
        self.shards.iter().filter(move |s| s.split == split)
    }

    /// The tasks with at least one episode in `split`.
    pub fn tasks_in(&self, split: SplitName) -> Vec<&ManifestTask> {
        let present: BTreeSet<i64> = self
            .shards_of(split)
            .flat_map(|s| s.episodes.iter().map(|e| e.task_index))
            .collect();
        self.tasks
            .iter()
            .filter(|t| present.contains(&t.task_index))
            .collect()
    }

    /// A task's episodes in `split`, each with its shard.
    pub fn episodes_of_task(
        &self,
        task_index: i64,
        split: SplitName,
    ) -> Vec<(&ShardRecord, &ShardEpisode)> {
        self.shards_of(split)
            .flat_map(|s| s.episodes.iter().map(move |e| (s, e)))
            .filter(|(_, e)| e.task_index == task_index)
            .collect()
    }

    /// Where an episode is.
    pub fn find_episode(&self, episode_index: i64) -> Option<(&ShardRecord, &ShardEpisode)> {
        self.shards
            .iter()
            .flat_map(|s| s.episodes.iter().map(move |e| (s, e)))
            .find(|(_, e)| e.episode_index == episode_index)
    }

    /// Rows (steps) in a split.
    pub fn rows(&self, split: SplitName) -> u64 {
        self.shards_of(split).map(|s| s.rows).sum()
    }

    /// The camera the traces refer to.
    pub fn trace_camera(&self) -> Option<&ShardCamera> {
        let name = self.trace_camera.as_deref()?;
        self.cameras.iter().find(|c| c.name == name)
    }
}

/// The columns of a shard file: `episode_index`, `frame_index`, `task_index`, `timestamp`,
/// one `observation.images.<camera>` struct{bytes, path} per camera, `observation.state`,
/// `action`, and with traces (`k > 0`) `trace_px`, `trace_norm` (FixedSizeList<f32, 2K>,
/// pixels of the shard image and the same divided by its width/height) and `trace_valid`
/// (FixedSizeList<bool, K>).
pub fn shard_schema(cameras: &[String], k: usize) -> SchemaRef {
    let mut fields = vec![
        Field::new(format::EPISODE_INDEX, DataType::Int64, false),
        Field::new(format::FRAME_INDEX, DataType::Int64, false),
        Field::new(format::TASK_INDEX, DataType::Int64, false),
        Field::new(format::TIMESTAMP, DataType::Float64, false),
    ];
    for c in cameras {
        fields.push(Field::new(
            format::image_column(c),
            format::image_struct(),
            false,
        ));
    }
    fields.push(Field::new(
        format::STATE,
        format::fixed_list(DataType::Float32, STATE_DIM),
        false,
    ));
    fields.push(Field::new(
        format::ACTION,
        format::fixed_list(DataType::Float32, ACTION_DIM),
        false,
    ));
    if k > 0 {
        fields.push(Field::new(
            format::TRACE_PX,
            format::fixed_list(DataType::Float32, 2 * k),
            false,
        ));
        fields.push(Field::new(
            format::TRACE_NORM,
            format::fixed_list(DataType::Float32, 2 * k),
            false,
        ));
        fields.push(Field::new(
            format::TRACE_VALID,
            format::fixed_list(DataType::Boolean, k),
            false,
        ));
    }
    Arc::new(Schema::new(fields))
}

/// The file name of shard `n` of a split: `<split>/shard-NNNNN.parquet`.
pub fn shard_file(split: SplitName, n: usize) -> String {
    format!("{}/shard-{n:05}.parquet", split.as_str())
}
