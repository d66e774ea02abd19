//! Which episodes to show: `--episodes 0..20`, `--task LABEL`, `--flagged`, a limit.
//!
//! Selection works on `episodes.parquet`, `tasks.parquet` and `annotations/annotation.json`
//! only, so choosing ten episodes of a dataset of thousands reads no step data.

use std::collections::BTreeSet;
use std::path::Path;

pub use tracekit_schema::EpisodeRanges;
use tracekit_schema::{EpisodeRecord, TaskRecord};

use crate::error::{Error, Result};

/// What `tracekit view` shows: every filter given must hold; `limit` caps how many of the
/// matching episodes are logged (in index order).
#[derive(Debug, Clone, Default)]
pub struct Selection {
    /// Only these episode indices (`None`: all).
    pub episodes: Option<EpisodeRanges>,
    /// Only episodes of the task with this language label.
    pub task: Option<String>,
    /// Only episodes annotation flagged for a look (needs annotations).
    pub flagged: bool,
    /// At most this many of the matching episodes, the lowest indices first.
    pub limit: Option<usize>,
}

impl Selection {
    /// A selection of every episode.
    pub fn new() -> Self {
        Self::default()
    }

    /// Keeps only the episodes in `ranges`.
    pub fn episodes(mut self, ranges: EpisodeRanges) -> Self {
        self.episodes = Some(ranges);
        self
    }

    /// Keeps only the episodes of the task labelled `task`.
    pub fn task(mut self, task: impl Into<String>) -> Self {
        self.task = Some(task.into());
        self
    }

    /// Keeps only flagged episodes when `flagged` is true.
    pub fn flagged(mut self, flagged: bool) -> Self {
        self.flagged = flagged;
        self
    }

    /// Logs at most `limit` episodes.
    pub fn limit(mut self, limit: usize) -> Self {
        self.limit = Some(limit);
        self
    }

    /// The indices of the selected episodes, ascending. `flagged_episodes` is the set
    /// annotation marked (`None`: the dataset has no annotations).
    pub(crate) fn apply(
        &self,
        dataset: &Path,
        episodes: &[EpisodeRecord],
        tasks: &[TaskRecord],
        flagged_episodes: Option<&BTreeSet<i64>>,
    ) -> Result<Vec<i64>> {
        if let Some(ranges) = &self.episodes {
            // Indices are 0..count without gaps (format v1), so the count decides.
            ranges.resolve(episodes.len()).map_err(|e| match e {
                tracekit_schema::Error::EpisodeOutOfRange { episode, .. } => Error::NoSuchEpisode {
                    path: dataset.to_path_buf(),
                    episode,
                    count: episodes.len(),
                },
                other => Error::Dataset(other),
            })?;
        }
        let task_index = match &self.task {
            None => None,
            Some(task) => {
                let wanted = task.trim();
                let found = tasks
                    .iter()
                    .find(|t| t.task == wanted)
                    .or_else(|| tasks.iter().find(|t| t.task.eq_ignore_ascii_case(wanted)));
                match found {
                    Some(t) => Some(t.task_index),
                    None => {
                        let known = tasks
                            .iter()
                            .map(|t| format!("{:?}", t.task))
                            .collect::<Vec<_>>()
                            .join(", ");
                        return Err(Error::NoSuchTask {
                            path: dataset.to_path_buf(),
                            task: task.clone(),
                            known,
                        });
                    }
                }
            }
        };
        let flagged = if self.flagged {
            match flagged_episodes {
                Some(set) => Some(set),
                None => {
                    return Err(Error::NoAnnotations {
                        path: dataset.to_path_buf(),
                    });
                }
            }
        } else {
            None
        };
        let mut selected: Vec<i64> = episodes
            .iter()
            .filter(|e| {
                self.episodes
                    .as_ref()
                    .is_none_or(|r| r.contains(e.episode_index))
            })
            .filter(|e| task_index.is_none_or(|t| e.task_index == t))
            .filter(|e| flagged.is_none_or(|set| set.contains(&e.episode_index)))
            .map(|e| e.episode_index)
            .collect();
        selected.sort_unstable();
        selected.dedup();
        if selected.is_empty() {
            return Err(Error::NothingSelected {
                path: dataset.to_path_buf(),
                what: self.describe(),
            });
        }
        if let Some(limit) = self.limit {
            selected.truncate(limit);
        }
        Ok(selected)
    }

    /// The filters in words, for messages.
    pub(crate) fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(r) = &self.episodes {
            parts.push(format!("episodes {}", r));
        }
        if let Some(t) = &self.task {
            parts.push(format!("task {t:?}"));
        }
        if self.flagged {
            parts.push("flagged by annotation".to_string());
        }
        if parts.is_empty() {
            "all episodes".to_string()
        } else {
            parts.join(", ")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(episode_index: i64, task_index: i64) -> EpisodeRecord {
        EpisodeRecord {
            episode_index,
            task_index,
            length: 10,
            success: true,
            source: format!("ep{episode_index}"),
            start_time_ns: 0,
            steps_file: "steps/part-00000.parquet".into(),
        }
    }

    fn task(task_index: i64, task: &str) -> TaskRecord {
        TaskRecord {
            task_index,
            task: task.into(),
            group: "kitchen".into(),
        }
    }

    #[test]
    fn parses_ranges() {
        let r: EpisodeRanges = "0..3, 7, 10..=11, 20..".parse().unwrap();
        let picked: Vec<i64> = (0..25).filter(|&i| r.contains(i)).collect();
        assert_eq!(picked, [0, 1, 2, 7, 10, 11, 20, 21, 22, 23, 24]);
        let open: EpisodeRanges = "..2".parse().unwrap();
        assert!(open.contains(1) && !open.contains(2));
    }

    #[test]
    fn rejects_bad_ranges() {
        for bad in ["", "a", "3..1", "2..2", "-1", "1,,2", "0..x"] {
            assert!(bad.parse::<EpisodeRanges>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn selects_by_task_flag_and_limit() {
        let episodes: Vec<_> = (0..6).map(|i| record(i, i % 2)).collect();
        let tasks = [
            task(0, "pick the cube"),
            task(1, "put the tomato in the grey bowl"),
        ];
        let dir = Path::new("/data/ds");
        let by_task = Selection::new()
            .task("put the tomato in the grey bowl")
            .apply(dir, &episodes, &tasks, None)
            .unwrap();
        assert_eq!(by_task, [1, 3, 5]);
        let flags: BTreeSet<i64> = [2, 3].into();
        let flagged = Selection::new()
            .flagged(true)
            .apply(dir, &episodes, &tasks, Some(&flags))
            .unwrap();
        assert_eq!(flagged, [2, 3]);
        let both = Selection::new()
            .flagged(true)
            .task("pick the cube")
            .apply(dir, &episodes, &tasks, Some(&flags))
            .unwrap();
        assert_eq!(both, [2]);
        let limited = Selection::new()
            .episodes("1..".parse().unwrap())
            .limit(2)
            .apply(dir, &episodes, &tasks, None)
            .unwrap();
        assert_eq!(limited, [1, 2]);
    }

    #[test]
    fn selection_errors_name_the_problem() {
        let episodes: Vec<_> = (0..3).map(|i| record(i, 0)).collect();
        let tasks = [task(0, "pick the cube")];
        let dir = Path::new("/data/ds");
        let err = Selection::new()
            .task("stack the cups")
            .apply(dir, &episodes, &tasks, None)
            .unwrap_err();
        assert!(err.to_string().contains("pick the cube"), "{err}");
        let err = Selection::new()
            .episodes("9".parse().unwrap())
            .apply(dir, &episodes, &tasks, None)
            .unwrap_err();
        assert!(
            matches!(err, Error::NoSuchEpisode { episode: 9, .. }),
            "{err}"
        );
        let err = Selection::new()
            .flagged(true)
            .apply(dir, &episodes, &tasks, None)
            .unwrap_err();
        assert!(matches!(err, Error::NoAnnotations { .. }), "{err}");
        let none: BTreeSet<i64> = BTreeSet::new();
        let err = Selection::new()
            .flagged(true)
            .apply(dir, &episodes, &tasks, Some(&none))
            .unwrap_err();
        assert!(matches!(err, Error::NothingSelected { .. }), "{err}");
    }
}
