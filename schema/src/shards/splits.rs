//! `splits.json`: which tasks are seen and unseen, which episodes train and validate, and the
//! deterministic rules that made the choice (drawn from [`crate::rng::Rng`]).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{SHARDS_VERSION, check_format};
use crate::data::{EpisodeRecord, TaskRecord};
use crate::error::{SplitProblem, SplitsProblem};
use crate::format;
use crate::fsio::{load_json, save_json};
use crate::rng::Rng;
use crate::{Error, Result};

/// `splits.json`'s `format` value.
pub const SPLITS_FORMAT: &str = "tracekit-splits";

/// The splits a step can belong to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplitName {
    /// Episodes of seen tasks the model trains on.
    Train,
    /// Held-out episodes of seen tasks.
    Val,
    /// Every episode of the held-out (unseen) tasks.
    Unseen,
}

impl SplitName {
    /// Every split, in shard-folder order.
    pub const ALL: [SplitName; 3] = [SplitName::Train, SplitName::Val, SplitName::Unseen];

    /// `train`, `val`, `unseen`: also the folder of the split's shards.
    pub fn as_str(self) -> &'static str {
        match self {
            SplitName::Train => "train",
            SplitName::Val => "val",
            SplitName::Unseen => "unseen",
        }
    }
}

impl std::fmt::Display for SplitName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How the unseen tasks are chosen.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule", content = "value")]
pub enum UnseenRule {
    /// No unseen tasks: every eligible task is seen.
    #[default]
    None,
    /// This many tasks.
    Count(usize),
    /// This fraction of the eligible tasks (rounded to the nearest task count).
    Fraction(f64),
    /// These task labels.
    Tasks(Vec<String>),
}

/// How many episodes of each seen task are held out for validation.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "rule", content = "value")]
pub enum ValRule {
    /// No validation episodes.
    #[default]
    None,
    /// This many episodes per task.
    Episodes(usize),
    /// This fraction of each task's episodes (rounded).
    Fraction(f64),
}

/// The rules a split was made with (recorded in `splits.json`, so a split can be re-made).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitOptions {
    /// Seed of the random choices (unseen tasks, validation episodes).
    pub seed: u64,
    /// Tasks with fewer successful episodes are left out of every split.
    pub min_demos: usize,
    /// Which tasks are held out.
    pub unseen: UnseenRule,
    /// Choose unseen tasks per task group, in proportion to the group's size.
    pub by_group: bool,
    /// How many episodes of each seen task go to validation.
    pub val: ValRule,
    /// Only successful episodes are used (always true in format version 1; recorded for readers).
    pub successful_only: bool,
}

impl Default for SplitOptions {
    fn default() -> Self {
        SplitOptions {
            seed: 0,
            min_demos: 2,
            unseen: UnseenRule::None,
            by_group: false,
            val: ValRule::None,
            successful_only: true,
        }
    }
}

impl SplitOptions {
    /// Seed 0, at least 2 demos, no unseen tasks, no validation episodes.
    pub fn new() -> Self {
        Self::default()
    }
    /// Sets the seed.
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Sets the fewest successful episodes a task needs to be in a split.
    pub fn min_demos(mut self, n: usize) -> Self {
        self.min_demos = n;
        self
    }
    /// Sets how the unseen tasks are chosen.
    pub fn unseen(mut self, rule: UnseenRule) -> Self {
        self.unseen = rule;
        self
    }
    /// Chooses unseen tasks per group when `by_group` is true.
    pub fn by_group(mut self, by_group: bool) -> Self {
        self.by_group = by_group;
        self
    }
    /// Sets how validation episodes are held out.
    pub fn val(mut self, rule: ValRule) -> Self {
        self.val = rule;
        self
    }
}

/// One task of a split and its episodes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitTask {
    /// The dataset's task index.
    pub task_index: i64,
    /// The language label.
    pub task: String,
    /// The task's group (e.g. the scene).
    pub group: String,
    /// Successful episodes used for training (seen tasks) or evaluation (unseen tasks).
    pub episodes: Vec<i64>,
    /// Held-out validation episodes (seen tasks only).
    #[serde(default)]
    pub val_episodes: Vec<i64>,
}

/// A task left out because it has too few successful demonstrations.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExcludedTask {
    /// The dataset's task index.
    pub task_index: i64,
    /// The language label.
    pub task: String,
    /// The task's group (e.g. the scene).
    pub group: String,
    /// Successful episodes it has.
    pub demos: usize,
    /// Its successful episodes (in no split).
    pub episodes: Vec<i64>,
}

/// The contents of `splits.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Splits {
    /// [`SPLITS_FORMAT`].
    pub format: String,
    /// Format version of `splits.json`.
    pub version: u32,
    /// The seed used (also in `rules`).
    pub seed: u64,
    /// The rules the split was made with.
    pub rules: SplitOptions,
    /// Tasks trained on, by task index.
    pub seen_tasks: Vec<SplitTask>,
    /// Tasks held out entirely, by task index.
    pub unseen_tasks: Vec<SplitTask>,
    /// Tasks with fewer than `rules.min_demos` successful episodes.
    pub too_few_demos: Vec<ExcludedTask>,
    /// Episodes not used because they failed.
    pub failed_episodes: Vec<i64>,
    /// Flat episode lists per split (sorted), for readers that do not need the tasks.
    pub train_episodes: Vec<i64>,
    /// Validation episodes of the seen tasks.
    pub val_episodes: Vec<i64>,
    /// Episodes of the unseen tasks.
    pub unseen_episodes: Vec<i64>,
}

impl Splits {
    /// Splits a dataset's tasks and episodes by `options` (deterministic for a seed).
    pub fn compute(
        tasks: &[TaskRecord],
        episodes: &[EpisodeRecord],
        options: &SplitOptions,
    ) -> Result<Splits> {
        split::compute(tasks, episodes, options)
    }

    /// Reads `DATASET/splits.json`.
    pub fn load(dataset_dir: &Path) -> Result<Splits> {
        let path = dataset_dir.join(format::SPLITS_JSON);
        let splits: Splits = load_json(&path)?;
        check_format(&path, &splits.format, splits.version, SPLITS_FORMAT)?;
        splits
            .check()
            .map_err(|problem| Error::Splits { path, problem })?;
        Ok(splits)
    }

    /// Writes `DATASET/splits.json` atomically.
    pub fn save(&self, dataset_dir: &Path) -> Result<()> {
        save_json(&dataset_dir.join(format::SPLITS_JSON), self)
    }

    /// The split an episode belongs to (`None`: failed, too-small task, or unknown).
    pub fn split_of(&self, episode_index: i64) -> Option<SplitName> {
        [
            (SplitName::Train, &self.train_episodes),
            (SplitName::Val, &self.val_episodes),
            (SplitName::Unseen, &self.unseen_episodes),
        ]
        .into_iter()
        .find(|(_, list)| list.binary_search(&episode_index).is_ok())
        .map(|(name, _)| name)
    }

    /// The sorted episodes of one split.
    pub fn episodes(&self, split: SplitName) -> &[i64] {
        match split {
            SplitName::Train => &self.train_episodes,
            SplitName::Val => &self.val_episodes,
            SplitName::Unseen => &self.unseen_episodes,
        }
    }

    /// Whether a task (by index) is unseen.
    pub fn is_unseen(&self, task_index: i64) -> bool {
        self.unseen_tasks.iter().any(|t| t.task_index == task_index)
    }

    /// Internal consistency: no task both seen and unseen, no episode in two splits, the flat
    /// lists sorted and equal to the per-task lists.
    pub fn check(&self) -> std::result::Result<(), SplitsProblem> {
        let seen: BTreeSet<i64> = self.seen_tasks.iter().map(|t| t.task_index).collect();
        if let Some(t) = self
            .unseen_tasks
            .iter()
            .find(|t| seen.contains(&t.task_index))
        {
            return Err(SplitsProblem::SeenAndUnseen {
                task: t.task.clone(),
            });
        }
        let mut all = BTreeSet::new();
        for (name, list) in [
            ("train", &self.train_episodes),
            ("val", &self.val_episodes),
            ("unseen", &self.unseen_episodes),
        ] {
            if !list.windows(2).all(|w| w[0] < w[1]) {
                return Err(SplitsProblem::NotSorted { list: name });
            }
            for e in list.iter() {
                if !all.insert(*e) {
                    return Err(SplitsProblem::InSeveralSplits { episode: *e });
                }
            }
        }
        let flat = |it: &mut dyn Iterator<Item = i64>| {
            let mut v: Vec<i64> = it.collect();
            v.sort_unstable();
            v
        };
        let train = flat(&mut self.seen_tasks.iter().flat_map(|t| t.episodes.clone()));
        let val = flat(&mut self.seen_tasks.iter().flat_map(|t| t.val_episodes.clone()));
        let unseen = flat(&mut self.unseen_tasks.iter().flat_map(|t| t.episodes.clone()));
        if train != self.train_episodes
            || val != self.val_episodes
            || unseen != self.unseen_episodes
        {
            return Err(SplitsProblem::ListsDiffer);
        }
        Ok(())
    }
}

mod split {
    use super::*;

    const UNSEEN_STREAM: u64 = 1;
    const VAL_STREAM: u64 = 2;

    fn invalid(problem: SplitProblem) -> Error {
        Error::Split(problem)
    }

    /// Largest-remainder apportionment of `n` among groups of the given sizes (ties to the
    /// earlier group), never more than a group has.
    pub(super) fn apportion(n: usize, sizes: &[usize]) -> Vec<usize> {
        let total: usize = sizes.iter().sum();
        if total == 0 {
            return vec![0; sizes.len()];
        }
        let mut quota: Vec<usize> = sizes.iter().map(|s| n * s / total).collect();
        let mut rest: Vec<(usize, usize)> = sizes
            .iter()
            .enumerate()
            .map(|(i, s)| ((n * s) % total, i))
            .collect();
        // Larger remainder first; equal remainders keep group order.
        rest.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut left = n - quota.iter().sum::<usize>();
        for (_, i) in rest.iter().cycle().take(rest.len() * 2) {
            if left == 0 {
                break;
            }
            if quota[*i] < sizes[*i] {
                quota[*i] += 1;
                left -= 1;
            }
        }
        quota
    }

    pub(super) fn compute(
        tasks: &[TaskRecord],
        episodes: &[EpisodeRecord],
        options: &SplitOptions,
    ) -> Result<Splits> {
        let mut by_task: BTreeMap<i64, Vec<i64>> = BTreeMap::new();
        let mut task_list: Vec<&TaskRecord> = tasks.iter().collect();
        task_list.sort_by_key(|t| t.task_index);
        for t in &task_list {
            if by_task.insert(t.task_index, Vec::new()).is_some() {
                return Err(invalid(SplitProblem::TaskTwice {
                    task_index: t.task_index,
                }));
            }
        }
        let mut failed = Vec::new();
        for e in episodes {
            let Some(list) = by_task.get_mut(&e.task_index) else {
                return Err(invalid(SplitProblem::UnknownTask {
                    episode: e.episode_index,
                    task_index: e.task_index,
                }));
            };
            if e.success {
                list.push(e.episode_index);
            } else {
                failed.push(e.episode_index);
            }
        }
        for list in by_task.values_mut() {
            list.sort_unstable();
        }
        failed.sort_unstable();

        let demos = |t: &TaskRecord| by_task.get(&t.task_index).map_or(0, Vec::len);
        let min_demos = options.min_demos.max(1);
        let (eligible, small): (Vec<&TaskRecord>, Vec<&TaskRecord>) =
            task_list.iter().partition(|t| demos(t) >= min_demos);

        let unseen: BTreeSet<i64> = match &options.unseen {
            UnseenRule::None => BTreeSet::new(),
            UnseenRule::Tasks(labels) => {
                let mut chosen = BTreeSet::new();
                for label in labels {
                    let label = label.trim();
                    let Some(t) = task_list.iter().find(|t| t.task == label) else {
                        return Err(invalid(SplitProblem::UnknownUnseenTask {
                            label: label.to_string(),
                        }));
                    };
                    if demos(t) < min_demos {
                        return Err(Error::UnseenTaskTooSmall {
                            task: label.to_string(),
                            demos: demos(t),
                            min_demos,
                        });
                    }
                    chosen.insert(t.task_index);
                }
                chosen
            }
            UnseenRule::Count(_) | UnseenRule::Fraction(_) => {
                let n = match options.unseen {
                    UnseenRule::Count(n) => n,
                    UnseenRule::Fraction(f) => {
                        if !(0.0..1.0).contains(&f) {
                            return Err(invalid(SplitProblem::UnseenFraction { fraction: f }));
                        }
                        (f * eligible.len() as f64).round() as usize
                    }
                    _ => 0,
                };
                if n > 0 && n >= eligible.len() {
                    return Err(invalid(SplitProblem::TooManyUnseen {
                        asked: n,
                        eligible: eligible.len(),
                        min_demos,
                    }));
                }
                let mut rng = Rng::with_stream(options.seed, UNSEEN_STREAM);
                let mut chosen = BTreeSet::new();
                if options.by_group {
                    let mut groups: BTreeMap<&str, Vec<i64>> = BTreeMap::new();
                    for t in &eligible {
                        groups
                            .entry(t.group.as_str())
                            .or_default()
                            .push(t.task_index);
                    }
                    let sizes: Vec<usize> = groups.values().map(Vec::len).collect();
                    let quota = apportion(n, &sizes);
                    for (members, q) in groups.values_mut().zip(quota) {
                        rng.shuffle(members);
                        chosen.extend(members.iter().take(q));
                    }
                } else {
                    let mut order: Vec<i64> = eligible.iter().map(|t| t.task_index).collect();
                    rng.shuffle(&mut order);
                    chosen.extend(order.into_iter().take(n));
                }
                chosen
            }
        };

        let mut seen_tasks = Vec::new();
        let mut unseen_tasks = Vec::new();
        for t in &eligible {
            let mut eps = by_task.get(&t.task_index).cloned().unwrap_or_default();
            let mut val = Vec::new();
            if !unseen.contains(&t.task_index) {
                let spare = eps.len().saturating_sub(min_demos);
                let want = match options.val {
                    ValRule::None => 0,
                    ValRule::Episodes(n) => n,
                    ValRule::Fraction(f) => {
                        if !(0.0..1.0).contains(&f) {
                            return Err(invalid(SplitProblem::ValFraction { fraction: f }));
                        }
                        (f * eps.len() as f64).round() as usize
                    }
                };
                let hold = want.min(spare);
                if hold > 0 {
                    let mut rng = Rng::with_stream(options.seed ^ VAL_STREAM, t.task_index as u64);
                    let mut order = eps.clone();
                    rng.shuffle(&mut order);
                    val = order[..hold].to_vec();
                    val.sort_unstable();
                    eps.retain(|e| val.binary_search(e).is_err());
                }
            }
            let task = SplitTask {
                task_index: t.task_index,
                task: t.task.clone(),
                group: t.group.clone(),
                episodes: eps,
                val_episodes: val,
            };
            if unseen.contains(&t.task_index) {
                unseen_tasks.push(task);
            } else {
                seen_tasks.push(task);
            }
        }
        let too_few_demos = small
            .iter()
            .map(|t| ExcludedTask {
                task_index: t.task_index,
                task: t.task.clone(),
                group: t.group.clone(),
                demos: demos(t),
                episodes: by_task.get(&t.task_index).cloned().unwrap_or_default(),
            })
            .collect();
        let flat = |tasks: &[SplitTask], val: bool| {
            let mut v: Vec<i64> = tasks
                .iter()
                .flat_map(|t| {
                    if val {
                        t.val_episodes.clone()
                    } else {
                        t.episodes.clone()
                    }
                })
                .collect();
            v.sort_unstable();
            v
        };
        let splits = Splits {
            format: SPLITS_FORMAT.to_string(),
            version: SHARDS_VERSION,
            seed: options.seed,
            rules: SplitOptions {
                min_demos,
                successful_only: true,
                ..options.clone()
            },
            train_episodes: flat(&seen_tasks, false),
            val_episodes: flat(&seen_tasks, true),
            unseen_episodes: flat(&unseen_tasks, false),
            seen_tasks,
            unseen_tasks,
            too_few_demos,
            failed_episodes: failed,
        };
        splits
            .check()
            .map_err(|p| invalid(SplitProblem::Inconsistent(p)))?;
        Ok(splits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shards::{
        MANIFEST_JSON, Manifest, ManifestTask, SHARDS_FORMAT, ShardEpisode, ShardRecord, shard_file,
    };

    fn dataset(groups: &[(&str, usize)], per_task: usize) -> (Vec<TaskRecord>, Vec<EpisodeRecord>) {
        let mut tasks = Vec::new();
        let mut episodes = Vec::new();
        for (group, n) in groups {
            for _ in 0..*n {
                let task_index = tasks.len() as i64;
                tasks.push(TaskRecord {
                    task_index,
                    task: format!("task {task_index}"),
                    group: group.to_string(),
                });
                for j in 0..per_task {
                    episodes.push(EpisodeRecord {
                        episode_index: episodes.len() as i64,
                        task_index,
                        length: 10,
                        success: j != 0,
                        source: String::new(),
                        start_time_ns: 0,
                        steps_file: String::new(),
                    });
                }
            }
        }
        (tasks, episodes)
    }

    #[test]
    fn same_seed_same_split_and_no_task_both_ways() {
        let (tasks, episodes) = dataset(&[("kitchen", 6), ("study", 4)], 5);
        let opts = SplitOptions::new()
            .seed(7)
            .unseen(UnseenRule::Count(3))
            .val(ValRule::Episodes(1));
        let a = Splits::compute(&tasks, &episodes, &opts).unwrap();
        let b = Splits::compute(&tasks, &episodes, &opts).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.unseen_tasks.len(), 3);
        assert_eq!(a.seen_tasks.len(), 7);
        // Failed episodes are in no split.
        assert_eq!(a.failed_episodes.len(), 10);
        for e in &a.failed_episodes {
            assert_eq!(a.split_of(*e), None);
        }
        for t in &a.seen_tasks {
            assert_eq!((t.episodes.len(), t.val_episodes.len()), (3, 1));
        }
        a.check().unwrap();
        let other = Splits::compute(&tasks, &episodes, &opts.clone().seed(8)).unwrap();
        let sets: Vec<Vec<i64>> = (0..20)
            .map(|s| {
                Splits::compute(&tasks, &episodes, &opts.clone().seed(s))
                    .unwrap()
                    .unseen_tasks
                    .iter()
                    .map(|t| t.task_index)
                    .collect()
            })
            .collect();
        assert!(
            sets.iter().any(|s| *s != sets[0]),
            "the seed changes the split"
        );
        other.check().unwrap();
    }

    #[test]
    fn by_group_holds_out_in_proportion() {
        let (tasks, episodes) = dataset(&[("kitchen", 10), ("living", 6), ("study", 4)], 3);
        for seed in 0..10 {
            let s = Splits::compute(
                &tasks,
                &episodes,
                &SplitOptions::new()
                    .seed(seed)
                    .unseen(UnseenRule::Fraction(0.25))
                    .by_group(true),
            )
            .unwrap();
            let count = |g: &str| s.unseen_tasks.iter().filter(|t| t.group == g).count();
            assert_eq!(
                (count("kitchen"), count("living"), count("study")),
                (3, 1, 1)
            );
        }
        assert_eq!(split::apportion(5, &[10, 6, 4]), vec![3, 1, 1]);
        assert_eq!(split::apportion(3, &[1, 1, 1]), vec![1, 1, 1]);
        assert_eq!(split::apportion(2, &[5, 5, 5]), vec![1, 1, 0]);
    }

    #[test]
    fn small_tasks_are_reported_and_named_tasks_checked() {
        let (mut tasks, mut episodes) = dataset(&[("a", 3)], 3);
        tasks.push(TaskRecord {
            task_index: 3,
            task: "lonely".into(),
            group: "a".into(),
        });
        episodes.push(EpisodeRecord {
            episode_index: 100,
            task_index: 3,
            length: 4,
            success: true,
            source: String::new(),
            start_time_ns: 0,
            steps_file: String::new(),
        });
        let s = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Tasks(vec!["task 1".into()])),
        )
        .unwrap();
        assert_eq!(s.too_few_demos.len(), 1);
        assert_eq!(s.too_few_demos[0].demos, 1);
        assert_eq!(s.split_of(100), None);
        assert_eq!(s.unseen_tasks[0].task, "task 1");
        assert!(s.is_unseen(1));
        let err = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Tasks(vec!["lonely".into()])),
        )
        .unwrap_err();
        assert!(
            matches!(
                &err,
                Error::UnseenTaskTooSmall { task, demos: 1, min_demos: 2 } if task == "lonely"
            ),
            "{err}"
        );
        let err = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Tasks(vec!["nope".into()])),
        )
        .unwrap_err();
        assert!(err.to_string().contains("not in"), "{err}");
        assert!(
            Splits::compute(
                &tasks,
                &episodes,
                &SplitOptions::new().unseen(UnseenRule::Count(3))
            )
            .is_err()
        );
    }

    #[test]
    fn files_round_trip_and_bad_manifests_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (tasks, episodes) = dataset(&[("a", 4)], 4);
        let s = Splits::compute(
            &tasks,
            &episodes,
            &SplitOptions::new().unseen(UnseenRule::Count(1)),
        )
        .unwrap();
        s.save(dir.path()).unwrap();
        assert_eq!(Splits::load(dir.path()).unwrap(), s);
        let mut m = Manifest {
            format: SHARDS_FORMAT.into(),
            version: SHARDS_VERSION,
            k: 5,
            trace_camera: Some("third_view".into()),
            fps: 30.0,
            cameras: vec![],
            state_names: vec![],
            action_names: vec![],
            source: "d".into(),
            split_seed: 0,
            tasks: vec![ManifestTask {
                task_index: 0,
                task: "t".into(),
                group: String::new(),
                unseen: false,
            }],
            shards: vec![ShardRecord {
                file: shard_file(SplitName::Train, 0),
                split: SplitName::Train,
                rows: 7,
                bytes: 1,
                episodes: vec![
                    ShardEpisode {
                        episode_index: 1,
                        task_index: 0,
                        row_start: 0,
                        row_count: 3,
                    },
                    ShardEpisode {
                        episode_index: 2,
                        task_index: 0,
                        row_start: 3,
                        row_count: 4,
                    },
                ],
            }],
        };
        m.save(dir.path()).unwrap();
        let back = Manifest::load(dir.path()).unwrap();
        assert_eq!(back, m);
        assert_eq!(back.episodes_of_task(0, SplitName::Train).len(), 2);
        assert_eq!(back.rows(SplitName::Train), 7);
        assert_eq!(back.find_episode(2).unwrap().1.row_start, 3);
        m.shards[0].rows = 8;
        m.save(dir.path()).unwrap();
        assert!(
            Manifest::load(dir.path())
                .unwrap_err()
                .to_string()
                .contains("cover 7")
        );
        let text = std::fs::read_to_string(dir.path().join(MANIFEST_JSON)).unwrap();
        assert!(text.contains("\"split\": \"train\""));
    }
}
