//! Joining the shards of a sharded convert into one dataset, byte-identical to a one-process
//! convert of the same inputs.
//!
//! ```text
//! DATASET/
//!   shards/convert-00000-of-00004/   shard 0 of 4: a complete dataset of its own + shard.json
//!   shards/convert-00001-of-00004/   ...
//!   .merge-staging/                  while a merge builds the dataset (removed after)
//!   dataset.json tasks.parquet episodes.parquet steps/   the merged dataset
//! ```
//!
//! [`Merge::plan`] checks everything before writing anything: every shard of the run is there
//! and finished, their plans ([`ShardPlan`]) agree, every episode belongs to an input of its
//! shard, the shards' step schemas agree, and `DATASET` holds no dataset yet. [`Merge::run`]
//! then streams the episodes in input order through one [`DatasetWriter`], the writer a
//! convert uses, so episode numbering, task unification (by label, in order of first
//! appearance), part boundaries, `episodes.parquet`, `tasks.parquet` and `dataset.json`
//! come from the same code. The step rows carry global indices (episode, task, step), so a
//! part is rewritten row group by row group with those renumbered, except where its bytes
//! would not change (its indices already are the merged ones and the writer would close a
//! part after the same episode): such a part is linked into place whole. The merged dataset
//! is built in `.merge-staging/` and moved into `DATASET` with `dataset.json` last; the shard
//! folders are removed only then, so an interrupted merge changes nothing and can be re-run.
//!
//! `dataset.json`: the description of the shard holding the first episode (in input order;
//! a convert takes fps, cameras and names from its first episode), continued by the others
//! in input order through [`DatasetMeta::absorb`] (the combination a resumed convert uses),
//! with the whole run's inputs as `sources` and the one-process command line.

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::file::statistics::Statistics;
use serde::Serialize;

use crate::annotations::{AnnotationMeta, Annotations, AnnotationsWriter, EpisodeIter, META_NAME};
use crate::error::{ColumnProblem, MergeProblem};
use crate::format::{self, ANNOTATIONS_DIR, DATASET_JSON, EPISODES_FILE, STEPS_DIR, TASKS_FILE};
use crate::meta::DatasetMeta;
use crate::progress::Progress;
use crate::read::DatasetReader;
use crate::sharding::{SHARD_JSON, Shard, ShardPlan};
use crate::write::{DatasetWriter, EpisodeInfo, WriterOptions};
use crate::{Error, Result};

/// The folder of a dataset that holds its shards while a sharded convert runs.
pub const SHARDS_DIR: &str = "shards";
/// The prefix of a convert shard's folder name: `convert-IIIII-of-NNNNN`.
pub const CONVERT_PREFIX: &str = "convert";
const STAGING_DIR: &str = ".merge-staging";
/// In the staging folder while its files are moved into the dataset.
const COMMITTING: &str = ".committing";

/// Where shard `shard` of a sharded convert into `dataset` writes.
pub fn shard_dir(dataset: &Path, shard: Shard) -> PathBuf {
    dataset
        .join(SHARDS_DIR)
        .join(shard.dir_name(CONVERT_PREFIX))
}

/// Starts (or resumes) shard `plan.shard` of a sharded convert into `dataset`: checks that
/// `dataset` holds no dataset yet and that a shard folder already there was made by the same
/// plan, then records the plan as unfinished. Returns the folder the shard converts into.
pub fn begin_shard(dataset: &Path, plan: &ShardPlan) -> Result<PathBuf> {
    let dir = shard_dir(dataset, plan.shard);
    if dataset.join(DATASET_JSON).exists() {
        return Err(Error::DatasetExists {
            path: dataset.to_path_buf(),
        });
    }
    if dir.join(SHARD_JSON).exists() {
        let before = ShardPlan::load(&dir)?;
        if let Some(diff) = before.differs_from(plan) {
            return Err(Error::ShardPlanChanged { dir, diff });
        }
    }
    std::fs::create_dir_all(&dir).map_err(|e| Error::io("creating", &dir, e))?;
    let mut plan = plan.clone();
    plan.finished = false;
    plan.save(&dir)?;
    Ok(dir)
}

/// Marks shard `plan.shard` of `dataset` finished, with the inputs it skipped.
pub fn finish_shard(dataset: &Path, plan: &ShardPlan, failures: Vec<String>) -> Result<()> {
    let mut plan = plan.clone();
    plan.finished = true;
    plan.failures = failures;
    plan.save(&shard_dir(dataset, plan.shard))
}

/// What a merge did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct MergeSummary {
    /// The merged dataset's folder.
    pub dataset: String,
    /// Shards merged.
    pub shards: usize,
    /// Episodes of the merged dataset.
    pub episodes: usize,
    /// Steps of the merged dataset.
    pub steps: u64,
    /// Tasks of the merged dataset.
    pub tasks: usize,
    /// Part files of the merged dataset.
    pub parts: usize,
    /// Of those, taken whole from a shard (linked, not rewritten), and their bytes.
    pub parts_moved: usize,
    /// Bytes of the parts taken whole.
    pub bytes_moved: u64,
    /// Bytes of the parts written anew (renumbered rows).
    pub bytes_rewritten: u64,
    /// Inputs the shards skipped (`path: error`).
    pub failures: Vec<String>,
    /// The merge found a previous one interrupted after it had built the dataset, and only
    /// completed moving it into place.
    pub completed_earlier_merge: bool,
}

/// One shard, checked.
struct ShardData {
    shard: Shard,
    dir: PathBuf,
    /// `None` for a shard that wrote no episode.
    reader: Option<DatasetReader>,
    /// Per episode (position in `reader.episodes()`), the global index of its first step.
    first_step: Vec<i64>,
    /// Per part file, its episodes (positions), in order.
    parts: HashMap<String, Vec<usize>>,
    /// Inputs the shard skipped.
    failures: Vec<String>,
    /// The shard's own annotations (`annotate` run on the shard's dataset), carried over.
    annotations: Option<Annotations>,
}

/// An episode in merged order: (shard, position in its `episodes()`).
type Item = (usize, usize);

/// A merge, checked and ready to run; see the module docs.
pub struct Merge {
    dataset: PathBuf,
    /// `None` when a previous merge was only completed.
    plan: Option<(ShardPlan, DatasetMeta)>,
    /// The settings of the shards' own annotations, when every shard was annotated.
    annotations: Option<AnnotationMeta>,
    shards: Vec<ShardData>,
    order: Vec<Item>,
}

impl Merge {
    /// Checks the shards of `dataset` and plans the merge; writes nothing (but completes a
    /// previous merge that was interrupted while moving its finished dataset into place).
    pub fn plan(dataset: &Path) -> Result<Merge> {
        let err = |problem: MergeProblem| Error::Merge {
            dir: dataset.to_path_buf(),
            problem: Box::new(problem),
        };
        let staging = dataset.join(STAGING_DIR);
        if staging.join(COMMITTING).exists() {
            commit(dataset, &staging)?;
            return Ok(Merge {
                dataset: dataset.to_path_buf(),
                plan: None,
                annotations: None,
                shards: Vec::new(),
                order: Vec::new(),
            });
        }
        if dataset.join(DATASET_JSON).exists() {
            let episodes = DatasetReader::open(dataset)
                .map(|r| r.episodes().len())
                .ok();
            return Err(err(MergeProblem::HoldsDataset { episodes }));
        }
        for leftover in [STEPS_DIR, ANNOTATIONS_DIR] {
            if dataset.join(leftover).exists() {
                return Err(err(MergeProblem::Leftover {
                    path: dataset.join(leftover),
                }));
            }
        }
        let found = list_shards(dataset)?;
        let count = match found
            .keys()
            .map(|s| s.count)
            .collect::<std::collections::BTreeSet<_>>()
        {
            counts if counts.is_empty() => {
                return Err(err(MergeProblem::NoShardFolders));
            }
            counts if counts.len() > 1 => {
                return Err(err(MergeProblem::MixedCounts { counts }));
            }
            counts => counts.into_iter().next().unwrap_or(1),
        };
        let missing: Vec<Shard> = (0..count)
            .map(|index| Shard { index, count })
            .filter(|s| !found.contains_key(s))
            .collect();
        if !missing.is_empty() {
            return Err(err(MergeProblem::MissingShards {
                shards: missing,
                count,
            }));
        }
        let mut plan: Option<ShardPlan> = None;
        let mut shards = Vec::new();
        for index in 0..count {
            let shard = Shard { index, count };
            let dir = found[&shard].clone();
            if !dir.join(SHARD_JSON).exists() {
                return Err(err(MergeProblem::NoPlan {
                    shard,
                    shard_dir: dir,
                }));
            }
            let this = ShardPlan::load(&dir)?;
            if this.shard != shard {
                return Err(err(MergeProblem::WrongShard {
                    path: dir.join(SHARD_JSON),
                    found: this.shard,
                }));
            }
            if !this.finished {
                return Err(Error::ShardNotFinished {
                    dir: dataset.to_path_buf(),
                    shard,
                    shard_dir: dir,
                });
            }
            if let Some(first) = &plan
                && let Some(diff) = first.differs_from(&this)
            {
                return Err(err(MergeProblem::DifferentPlans {
                    shard,
                    diff,
                    first: first.shard,
                }));
            }
            let mut data = ShardData::open(shard, dir, dataset)?;
            if let Some(reader) = &data.reader
                && let Some(torn) =
                    crate::write::first_part_not_whole(&data.dir, reader.episodes())?
            {
                return Err(err(MergeProblem::PartNotWhole {
                    shard,
                    shard_dir: data.dir,
                    file: torn.file,
                    problem: torn.problem,
                }));
            }
            data.failures = this.failures.clone();
            shards.push(data);
            plan.get_or_insert(this);
        }
        let Some(plan) = plan else {
            return Err(err(MergeProblem::NoShardFolders));
        };
        let order = merged_order(&plan, &shards, dataset)?;
        if order.is_empty() {
            return Err(err(MergeProblem::NoEpisodes));
        }
        let meta = merged_meta(&plan, &shards, &order, dataset)?;
        let annotations = shard_annotations(&mut shards, dataset)?;
        Ok(Merge {
            dataset: dataset.to_path_buf(),
            plan: Some((plan, meta)),
            annotations,
            shards,
            order,
        })
    }

    /// Episodes the merged dataset will hold.
    pub fn episodes(&self) -> usize {
        self.order.len()
    }

    /// Builds the merged dataset, moves it into place and removes the shard folders.
    /// `progress` advances by one after each episode (its total is [`episodes`](Self::episodes)).
    pub fn run(self, progress: &dyn Progress) -> Result<MergeSummary> {
        let Some((plan, meta)) = &self.plan else {
            return finished_summary(&self.dataset, 0, 0, 0, Vec::new(), true);
        };
        let staging = self.dataset.join(STAGING_DIR);
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| Error::io("removing", &staging, e))?;
        }
        let built = self.build(&staging, plan, meta.clone(), progress);
        let (moved, bytes_moved) = match built {
            Ok(m) => m,
            Err(e) => {
                let _ = std::fs::remove_dir_all(&staging);
                return Err(e);
            }
        };
        crate::fsio::write_bytes_atomic(&staging.join(COMMITTING), b"")?;
        commit(&self.dataset, &staging)?;
        let failures = self
            .shards
            .iter()
            .flat_map(|s| s.failures.clone())
            .collect();
        finished_summary(
            &self.dataset,
            self.shards.len(),
            moved,
            bytes_moved,
            failures,
            false,
        )
    }

    /// Writes the merged dataset into `staging`; returns the parts moved and their bytes.
    fn build(
        &self,
        staging: &Path,
        plan: &ShardPlan,
        meta: DatasetMeta,
        progress: &dyn Progress,
    ) -> Result<(usize, u64)> {
        // Synced: the shards, the only other copy of these steps, are removed after.
        let options = WriterOptions::new()
            .part_size_bytes(plan.part_size_bytes)
            .sync(true);
        let mut writer = DatasetWriter::create(staging, meta, options)?;
        let mut carried = match &self.annotations {
            Some(head) => Some(CarriedAnnotations {
                writer: AnnotationsWriter::create(&staging.join(ANNOTATIONS_DIR), head.clone())?,
                streams: self
                    .shards
                    .iter()
                    .map(|s| {
                        s.annotations
                            .as_ref()
                            .map(Annotations::iter_episodes)
                            .transpose()
                    })
                    .collect::<Result<_>>()?,
            }),
            None => None,
        };
        let mut parts: HashMap<(usize, String), PartIndex> = HashMap::new();
        let (mut moved, mut bytes_moved) = (0, 0);
        let mut i = 0;
        while i < self.order.len() {
            let (s, local) = self.order[i];
            let shard = &self.shards[s];
            let Some(reader) = &shard.reader else {
                return Err(Error::misuse("merge: an episode of an empty shard"));
            };
            let record = &reader.episodes()[local];
            let key = (s, record.steps_file.clone());
            if !parts.contains_key(&key) {
                parts.insert(
                    key.clone(),
                    PartIndex::open(&shard.dir.join(&record.steps_file))?,
                );
            }
            let part = &parts[&key];
            if let Some(n) = self.movable(&writer, i, part) {
                let infos = (i..i + n)
                    .map(|j| {
                        let local = self.order[j].1;
                        (info(reader, local), reader.episodes()[local].length)
                    })
                    .collect();
                writer.adopt_part(&part.path, infos)?;
                if let Some(c) = carried.as_mut() {
                    for j in i..i + n {
                        c.carry(j, self.order[j], &shard.dir)?;
                    }
                }
                moved += 1;
                bytes_moved += std::fs::metadata(&part.path).map(|m| m.len()).unwrap_or(0);
                for _ in 0..n {
                    progress.advance(1);
                }
                i += n;
                continue;
            }
            let groups = part.row_groups(record.episode_index, &record.source)?;
            let rows: usize = groups.iter().map(|&g| part.rows(g)).sum();
            if rows as i64 != record.length {
                return Err(Error::Merge {
                    dir: shard.dir.clone(),
                    problem: Box::new(MergeProblem::Length {
                        episode: record.episode_index,
                        episode_source: record.source.clone(),
                        length: record.length,
                        rows,
                        steps_file: record.steps_file.clone(),
                    }),
                });
            }
            writer.copy_episode(
                info(reader, local),
                groups.iter().map(|&g| part.read_row_group(g)),
            )?;
            if let Some(c) = carried.as_mut() {
                c.carry(i, self.order[i], &shard.dir)?;
            }
            progress.advance(1);
            i += 1;
        }
        writer.finish()?;
        if let Some(c) = carried {
            c.writer.finish()?;
        }
        Ok((moved, bytes_moved))
    }

    /// How many episodes from position `i` on can be taken as `part` whole: all of the
    /// part's, when they come next in merged order, keep their indices, and the writer would
    /// close a part after the last of them (its size bound reached, or the dataset's end).
    fn movable(&self, writer: &DatasetWriter, i: usize, part: &PartIndex) -> Option<usize> {
        if !writer.between_parts() {
            return None;
        }
        let (s, first) = self.order[i];
        let shard = &self.shards[s];
        let reader = shard.reader.as_ref()?;
        let members = shard.parts.get(&reader.episodes()[first].steps_file)?;
        if members.first() != Some(&first) || i + members.len() > self.order.len() {
            return None;
        }
        let mut new_tasks: Vec<&str> = Vec::new();
        let mut global = writer.next_global_index();
        for (j, &local) in members.iter().enumerate() {
            if self.order[i + j] != (s, local) {
                return None;
            }
            let e = &reader.episodes()[local];
            let label = reader.task(e.task_index)?.task.as_str();
            let task_index = writer.known_task(label).unwrap_or_else(|| {
                let k = new_tasks
                    .iter()
                    .position(|t| *t == label)
                    .unwrap_or_else(|| {
                        new_tasks.push(label);
                        new_tasks.len() - 1
                    });
                (writer.task_count() + k) as i64
            });
            if e.episode_index != writer.next_episode_index() + j as i64
                || e.task_index != task_index
                || shard.first_step[local] != global
            {
                return None;
            }
            global += e.length;
        }
        let last = reader.episodes()[*members.last()?].episode_index;
        let closes = part.size_after(last)? >= writer.part_size_bytes();
        (closes || i + members.len() == self.order.len()).then_some(members.len())
    }
}

/// The shards' annotations being streamed into the merged dataset's.
struct CarriedAnnotations<'a> {
    writer: AnnotationsWriter,
    streams: Vec<Option<EpisodeIter<'a>>>,
}

impl CarriedAnnotations<'_> {
    /// Writes the annotations of the shard episode `(s, local)` as merged episode `merged`.
    fn carry(&mut self, merged: usize, (s, local): Item, dir: &Path) -> Result<()> {
        let err = |problem: MergeProblem| Error::Merge {
            dir: dir.join(ANNOTATIONS_DIR),
            problem: Box::new(problem),
        };
        let next = self
            .streams
            .get_mut(s)
            .and_then(|stream| stream.as_mut()?.next());
        let (mut points, mut traces, mut quality) =
            next.ok_or_else(|| err(MergeProblem::NoAnnotations { episode: local }))??;
        if points.episode_index != local as i64 {
            return Err(err(MergeProblem::AnnotationOrder {
                found: points.episode_index,
                expected: local,
            }));
        }
        let merged = merged as i64;
        points.episode_index = merged;
        traces.episode_index = merged;
        quality.episode_index = merged;
        self.writer.write_episode(&points, &traces, quality)
    }
}

/// When the shards' datasets were annotated (each by `tracekit annotate` on the shard's
/// folder): checks that every shard with episodes was, completely and with the same
/// settings, and returns those settings; `None` when none was.
fn shard_annotations(shards: &mut [ShardData], dataset: &Path) -> Result<Option<AnnotationMeta>> {
    let err = |problem: MergeProblem| Error::Merge {
        dir: dataset.to_path_buf(),
        problem: Box::new(problem),
    };
    let with_episodes: Vec<usize> = (0..shards.len())
        .filter(|&i| shards[i].reader.is_some())
        .collect();
    let annotated: Vec<usize> = with_episodes
        .iter()
        .copied()
        .filter(|&i| shards[i].dir.join(ANNOTATIONS_DIR).join(META_NAME).exists())
        .collect();
    if annotated.is_empty() {
        return Ok(None);
    }
    if let Some(&bare) = with_episodes.iter().find(|i| !annotated.contains(i)) {
        return Err(err(MergeProblem::PartlyAnnotatedRun {
            bare: shards[bare].shard,
            annotated: shards[annotated[0]].shard,
        }));
    }
    let mut head: Option<(Shard, AnnotationMeta)> = None;
    for &i in &annotated {
        let shard = &mut shards[i];
        let ann = Annotations::open_dir(&shard.dir.join(ANNOTATIONS_DIR)).map_err(|e| {
            err(MergeProblem::UnreadableAnnotations {
                shard: shard.shard,
                error: Box::new(e),
            })
        })?;
        let episodes = shard.reader.as_ref().map_or(0, |r| r.episodes().len());
        let covered: Vec<i64> = ann
            .meta()
            .episodes
            .iter()
            .map(|q| q.episode_index)
            .collect();
        if covered != (0..episodes as i64).collect::<Vec<_>>() {
            return Err(err(MergeProblem::PartlyAnnotatedShard {
                shard: shard.shard,
                covered: covered.len(),
                episodes,
            }));
        }
        let mut this = ann.meta().clone();
        this.episodes.clear();
        this.files.clear();
        match &head {
            None => head = Some((shard.shard, this)),
            Some((first, h)) if *h != this => {
                return Err(err(MergeProblem::AnnotationSettings {
                    first: *first,
                    shard: shard.shard,
                }));
            }
            Some(_) => {}
        }
        shard.annotations = Some(ann);
    }
    Ok(head.map(|(_, h)| h))
}

/// What the writer records about a shard's episode (its task was checked to exist).
fn info(reader: &DatasetReader, local: usize) -> EpisodeInfo {
    let e = &reader.episodes()[local];
    let (task, group) = reader
        .task(e.task_index)
        .map(|t| (t.task.clone(), t.group.clone()))
        .unwrap_or_default();
    EpisodeInfo {
        task,
        group,
        success: e.success,
        source: e.source.clone(),
        start_time_ns: e.start_time_ns,
    }
}

impl ShardData {
    fn open(shard: Shard, dir: PathBuf, dataset: &Path) -> Result<Self> {
        let reader = if dir.join(DATASET_JSON).exists() {
            Some(DatasetReader::open(&dir)?)
        } else {
            None
        };
        let mut first_step = Vec::new();
        let mut parts: HashMap<String, Vec<usize>> = HashMap::new();
        if let Some(r) = &reader {
            let mut global = 0;
            for (i, e) in r.episodes().iter().enumerate() {
                if e.episode_index != i as i64 {
                    return Err(Error::Merge {
                        dir: dataset.to_path_buf(),
                        problem: Box::new(MergeProblem::Numbering {
                            shard,
                            episodes: r.episodes().len(),
                        }),
                    });
                }
                if r.task(e.task_index).is_none() {
                    return Err(Error::Merge {
                        dir: dataset.to_path_buf(),
                        problem: Box::new(MergeProblem::UnknownTask {
                            shard,
                            episode: i,
                            task_index: e.task_index,
                        }),
                    });
                }
                first_step.push(global);
                global += e.length;
                parts.entry(e.steps_file.clone()).or_default().push(i);
            }
        }
        Ok(Self {
            shard,
            dir,
            reader,
            first_step,
            parts,
            failures: Vec::new(),
            annotations: None,
        })
    }
}

/// The shard folders under `dataset/shards/`.
fn list_shards(dataset: &Path) -> Result<HashMap<Shard, PathBuf>> {
    let dir = dataset.join(SHARDS_DIR);
    let mut found = HashMap::new();
    if !dir.is_dir() {
        return Ok(found);
    }
    for entry in std::fs::read_dir(&dir).map_err(|e| Error::io("listing", &dir, e))? {
        let entry = entry.map_err(|e| Error::io("listing", &dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(shard) = Shard::from_dir_name(CONVERT_PREFIX, &name) {
            found.insert(shard, entry.path());
        }
    }
    Ok(found)
}

/// Every episode of every shard, in input order (an input's episodes in their order).
fn merged_order(plan: &ShardPlan, shards: &[ShardData], dataset: &Path) -> Result<Vec<Item>> {
    let position: HashMap<&str, usize> = plan
        .inputs
        .iter()
        .enumerate()
        .map(|(i, s)| (s.as_str(), i))
        .collect();
    let mut keyed = Vec::new();
    for (s, shard) in shards.iter().enumerate() {
        let Some(reader) = &shard.reader else {
            continue;
        };
        let share = shard.shard.share(&plan.inputs);
        for (local, e) in reader.episodes().iter().enumerate() {
            let input = input_of(&e.source, &position).ok_or_else(|| Error::Merge {
                dir: dataset.to_path_buf(),
                problem: Box::new(MergeProblem::NotAnInput {
                    shard: shard.shard,
                    episode: e.episode_index,
                    episode_source: e.source.clone(),
                }),
            })?;
            if share.binary_search(&input).is_err() {
                return Err(Error::Merge {
                    dir: dataset.to_path_buf(),
                    problem: Box::new(MergeProblem::OtherShardsInput {
                        shard: shard.shard,
                        episode: e.episode_index,
                        episode_source: e.source.clone(),
                    }),
                });
            }
            keyed.push((input, local, s));
        }
    }
    keyed.sort_unstable();
    Ok(keyed.into_iter().map(|(_, local, s)| (s, local)).collect())
}

/// The input an episode's `source` names: the input's own name, or the name followed by
/// `#` and the episode's part of it (a demo of an HDF5 file), either with the converter's notes
/// (a salvaged recording's truncation) after it.
fn input_of(source: &str, position: &HashMap<&str, usize>) -> Option<usize> {
    crate::format::input_names(source).find_map(|name| position.get(name).copied())
}

/// `dataset.json` of the merged dataset; see the module docs.
fn merged_meta(
    plan: &ShardPlan,
    shards: &[ShardData],
    order: &[Item],
    dataset: &Path,
) -> Result<DatasetMeta> {
    let mut seen = Vec::new();
    for &(s, _) in order {
        if !seen.contains(&s) {
            seen.push(s);
        }
    }
    let metas: Vec<(&ShardData, &DatasetMeta)> = seen
        .iter()
        .filter_map(|&s| shards[s].reader.as_ref().map(|r| (&shards[s], r.meta())))
        .collect();
    let Some(&(first_shard, first)) = metas.first() else {
        return Err(Error::misuse("merge: no episodes"));
    };
    let layout = |m: &DatasetMeta| {
        (
            m.cameras
                .iter()
                .map(|c| (c.name.clone(), c.role))
                .collect::<Vec<_>>(),
            m.joint_names.clone(),
        )
    };
    let mut meta = first.clone();
    for &(shard, other) in &metas[1..] {
        if layout(other) != layout(first) {
            return Err(Error::Merge {
                dir: dataset.to_path_buf(),
                problem: Box::new(MergeProblem::DifferentRigs {
                    shard: shard.shard,
                    cameras: other.camera_names(),
                    joints: other.joint_names.as_ref().map(|j| j.len()),
                    first: first_shard.shard,
                    first_cameras: first.camera_names(),
                    first_joints: first.joint_names.as_ref().map(|j| j.len()),
                }),
            });
        }
        meta = meta.absorb(other);
    }
    meta.provenance.sources = plan.inputs.clone();
    meta.provenance.command = plan.command.clone();
    Ok(meta)
}

/// Moves the finished dataset from `staging` into `dataset` (`dataset.json` last), then
/// removes the shard folders and `staging`. Safe to repeat after an interruption.
fn commit(dataset: &Path, staging: &Path) -> Result<()> {
    let steps = dataset.join(STEPS_DIR);
    std::fs::create_dir_all(&steps).map_err(|e| Error::io("creating", &steps, e))?;
    let staged_steps = staging.join(STEPS_DIR);
    if staged_steps.is_dir() {
        for entry in
            std::fs::read_dir(&staged_steps).map_err(|e| Error::io("listing", &staged_steps, e))?
        {
            let entry = entry.map_err(|e| Error::io("listing", &staged_steps, e))?;
            let to = steps.join(entry.file_name());
            std::fs::rename(entry.path(), &to).map_err(|e| Error::io("renaming", &to, e))?;
        }
    }
    let staged_annotations = staging.join(ANNOTATIONS_DIR);
    if staged_annotations.is_dir() {
        let to = dataset.join(ANNOTATIONS_DIR);
        std::fs::rename(&staged_annotations, &to).map_err(|e| Error::io("renaming", &to, e))?;
    }
    for name in [TASKS_FILE, EPISODES_FILE, DATASET_JSON] {
        let from = staging.join(name);
        if from.exists() {
            let to = dataset.join(name);
            std::fs::rename(&from, &to).map_err(|e| Error::io("renaming", &to, e))?;
        }
    }
    let shards = dataset.join(SHARDS_DIR);
    for (_, dir) in list_shards(dataset)? {
        std::fs::remove_dir_all(&dir).map_err(|e| Error::io("removing", &dir, e))?;
    }
    if std::fs::read_dir(&shards).is_ok_and(|mut d| d.next().is_none()) {
        let _ = std::fs::remove_dir(&shards);
    }
    std::fs::remove_dir_all(staging).map_err(|e| Error::io("removing", staging, e))
}

fn finished_summary(
    dataset: &Path,
    shards: usize,
    parts_moved: usize,
    bytes_moved: u64,
    failures: Vec<String>,
    completed_earlier_merge: bool,
) -> Result<MergeSummary> {
    let reader = DatasetReader::open(dataset)?;
    let mut files: Vec<&str> = reader
        .episodes()
        .iter()
        .map(|e| e.steps_file.as_str())
        .collect();
    files.dedup();
    let bytes: u64 = files
        .iter()
        .map(|f| {
            std::fs::metadata(dataset.join(f))
                .map(|m| m.len())
                .unwrap_or(0)
        })
        .sum();
    Ok(MergeSummary {
        dataset: dataset.display().to_string(),
        shards,
        episodes: reader.episodes().len(),
        steps: reader.episodes().iter().map(|e| e.length as u64).sum(),
        tasks: reader.tasks().len(),
        parts: files.len(),
        parts_moved,
        bytes_moved,
        bytes_rewritten: bytes.saturating_sub(bytes_moved),
        failures,
        completed_earlier_merge,
    })
}

/// A shard's part file: its footer, which row groups hold which episode, and the file's
/// size after each of them.
struct PartIndex {
    path: PathBuf,
    metadata: ArrowReaderMetadata,
    /// Per episode index: its row groups, in order.
    groups: HashMap<i64, Vec<usize>>,
    /// Per episode index: the bytes written when its last row group was flushed.
    size_after: HashMap<i64, u64>,
}

impl PartIndex {
    fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|e| Error::io("opening", path, e))?;
        let metadata = ArrowReaderMetadata::load(&file, ArrowReaderOptions::default())
            .map_err(|e| Error::parquet(path, e))?;
        let column = metadata
            .schema()
            .index_of(format::EPISODE_INDEX)
            .map_err(|e| Error::arrow(path, e))?;
        let mut groups: HashMap<i64, Vec<usize>> = HashMap::new();
        let mut size_after = HashMap::new();
        // The magic number, then the row groups back to back (page indexes and the footer
        // come at the end), as the writer counts its bytes.
        let mut written = 4u64;
        for (i, rg) in metadata.metadata().row_groups().iter().enumerate() {
            let episode = match rg.columns().get(column).and_then(|c| c.statistics()) {
                Some(Statistics::Int64(s))
                    if s.min_opt().is_some() && s.min_opt() == s.max_opt() =>
                {
                    s.min_opt().copied().unwrap_or_default()
                }
                _ => {
                    return Err(Error::column(
                        path,
                        format::EPISODE_INDEX,
                        ColumnProblem::GroupNotOneEpisode { group: i },
                    ));
                }
            };
            written += rg.compressed_size() as u64;
            groups.entry(episode).or_default().push(i);
            size_after.insert(episode, written);
        }
        Ok(Self {
            path: path.to_path_buf(),
            metadata,
            groups,
            size_after,
        })
    }

    fn row_groups(&self, episode: i64, source: &str) -> Result<Vec<usize>> {
        self.groups.get(&episode).cloned().ok_or_else(|| {
            Error::column(
                &self.path,
                format::EPISODE_INDEX,
                ColumnProblem::NoRowsOfEpisode {
                    episode,
                    episode_source: source.to_string(),
                },
            )
        })
    }

    fn rows(&self, group: usize) -> usize {
        self.metadata.metadata().row_group(group).num_rows() as usize
    }

    fn size_after(&self, episode: i64) -> Option<u64> {
        self.size_after.get(&episode).copied()
    }

    /// One row group as one batch, every column.
    fn read_row_group(&self, group: usize) -> Result<RecordBatch> {
        let file = File::open(&self.path).map_err(|e| Error::io("opening", &self.path, e))?;
        let rows = self.rows(group);
        let mut reader =
            ParquetRecordBatchReaderBuilder::new_with_metadata(file, self.metadata.clone())
                .with_row_groups(vec![group])
                .with_batch_size(rows.max(1))
                .build()
                .map_err(|e| Error::parquet(&self.path, e))?;
        let batch = reader
            .next()
            .transpose()
            .map_err(|e| Error::arrow(&self.path, e))?
            .ok_or_else(|| {
                Error::column(
                    &self.path,
                    format::EPISODE_INDEX,
                    ColumnProblem::EmptyRowGroup { group },
                )
            })?;
        if batch.num_rows() != rows {
            return Err(Error::column(
                &self.path,
                format::EPISODE_INDEX,
                ColumnProblem::ShortRowGroup {
                    group,
                    read: batch.num_rows(),
                    rows,
                },
            ));
        }
        Ok(batch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_episode_names_its_input_or_a_part_of_it() {
        let inputs = ["/r/a.mcap", "/r/b#1.hdf5", "/r/c_demo.hdf5"];
        let position: HashMap<&str, usize> =
            inputs.iter().enumerate().map(|(i, s)| (*s, i)).collect();
        assert_eq!(input_of("/r/a.mcap", &position), Some(0));
        assert_eq!(input_of("/r/b#1.hdf5", &position), Some(1));
        assert_eq!(input_of("/r/b#1.hdf5#demo_3", &position), Some(1));
        assert_eq!(input_of("/r/c_demo.hdf5#demo_0", &position), Some(2));
        assert_eq!(input_of("/r/d.mcap", &position), None);
        assert_eq!(input_of("/r/a.mcap.old", &position), None);
        // A salvaged recording's source carries the converter's truncation note.
        assert_eq!(
            input_of(
                "/r/a.mcap (truncated at 4.002 s: the last whole message is at 7 ns)",
                &position
            ),
            Some(0)
        );
    }

    #[test]
    fn a_merge_stopped_while_moving_its_files_is_completed() {
        let tmp = tempfile::tempdir().unwrap();
        let dataset = tmp.path().join("ds");
        let shard = shard_dir(&dataset, Shard { index: 0, count: 1 });
        std::fs::create_dir_all(&shard).unwrap();
        let staging = dataset.join(STAGING_DIR);
        let writer = DatasetWriter::create(
            &staging,
            DatasetMeta::new(30.0, Vec::new()),
            WriterOptions::new(),
        )
        .unwrap();
        writer.finish().unwrap();
        crate::fsio::write_bytes_atomic(&staging.join(COMMITTING), b"").unwrap();
        // Stopped after the tables moved, before dataset.json did.
        for name in [TASKS_FILE, EPISODES_FILE] {
            std::fs::rename(staging.join(name), dataset.join(name)).unwrap();
        }
        let merge = Merge::plan(&dataset).unwrap();
        let summary = merge.run(&()).unwrap();
        assert!(summary.completed_earlier_merge);
        assert!(dataset.join(DATASET_JSON).exists());
        assert!(!staging.exists() && !dataset.join(SHARDS_DIR).exists());
        // Now it is a dataset: another merge is refused.
        let err = Merge::plan(&dataset).err().unwrap().to_string();
        assert!(
            err.contains("already holds a dataset (0 episodes)"),
            "{err}"
        );
    }
}
