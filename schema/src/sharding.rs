//! Splitting one run over a job array: [`Shard`] (`--shard I/N`), which inputs a shard takes
//! ([`Shard::share`]), and the [`ShardPlan`] every shard of a sharded convert records, so that
//! the merge ([`crate::merge`]) can check that the shards belong to one run.
//!
//! ```
//! # use tracekit_schema::Shard;
//! let shard = Shard::parse("1/3")?;
//! let inputs = ["/rec/c.mcap", "/rec/a.mcap", "/rec/b.mcap", "/rec/d.mcap"].map(String::from);
//! // A block of the sorted inputs, returned in input order: b.mcap only.
//! assert_eq!(shard.share(&inputs), vec![2]);
//! assert_eq!(shard.dir_name("convert"), "convert-00001-of-00003");
//! # Ok::<(), tracekit_schema::Error>(())
//! ```

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::ShardSpecProblem;
use crate::{Error, Result};

/// One of N parts of a run (0-based).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Shard {
    /// This shard, `0..count`.
    pub index: usize,
    /// Shards of the run.
    pub count: usize,
}

impl Shard {
    /// Parses `I/N` (0 <= I < N).
    pub fn parse(text: &str) -> Result<Self> {
        let bad = |problem: ShardSpecProblem| Error::ShardSpec {
            spec: text.to_string(),
            problem,
        };
        let (i, n) = text
            .split_once('/')
            .ok_or_else(|| bad(ShardSpecProblem::NoSlash))?;
        let index: usize = i.trim().parse().map_err(|_| {
            bad(ShardSpecProblem::NotAnIndex {
                text: i.to_string(),
            })
        })?;
        let count: usize = n.trim().parse().map_err(|_| {
            bad(ShardSpecProblem::NotACount {
                text: n.to_string(),
            })
        })?;
        if count == 0 {
            return Err(bad(ShardSpecProblem::ZeroCount));
        }
        if index >= count {
            return Err(bad(ShardSpecProblem::IndexTooLarge { count }));
        }
        Ok(Self { index, count })
    }

    /// The folder name of this shard's output: `PREFIX-IIIII-of-NNNNN`.
    pub fn dir_name(&self, prefix: &str) -> String {
        format!("{prefix}-{:05}-of-{:05}", self.index, self.count)
    }

    /// The shard a folder named by [`Self::dir_name`] holds.
    pub fn from_dir_name(prefix: &str, name: &str) -> Option<Self> {
        let rest = name.strip_prefix(prefix)?.strip_prefix('-')?;
        let (i, n) = rest.split_once("-of-")?;
        let shard = Self {
            index: i.parse().ok()?,
            count: n.parse().ok()?,
        };
        (shard.index < shard.count).then_some(shard)
    }

    /// The positions of `inputs` this shard takes, in input order: the inputs are sorted by
    /// name and cut into `count` contiguous blocks of sizes differing by at most one; shard
    /// `index` takes block `index`. The assignment depends only on the set of names, so every
    /// shard of every re-run agrees whatever order the inputs were listed in, and with inputs
    /// listed in sorted order (a folder) a shard's inputs are consecutive.
    pub fn share(&self, inputs: &[String]) -> Vec<usize> {
        let mut sorted: Vec<usize> = (0..inputs.len()).collect();
        sorted.sort_by(|&a, &b| inputs[a].cmp(&inputs[b]).then(a.cmp(&b)));
        let n = inputs.len();
        let (start, end) = (
            self.index * n / self.count,
            (self.index + 1) * n / self.count,
        );
        let mut mine = sorted[start..end].to_vec();
        mine.sort_unstable();
        mine
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// The file in a shard's folder that records its plan.
pub const SHARD_JSON: &str = "shard.json";
/// `format` of [`ShardPlan`].
pub const SHARD_PLAN_FORMAT: &str = "tracekit-convert-shard";

/// What a shard of a sharded convert records about the whole run (`shard.json`): every
/// shard of one run records the same inputs, settings and layout; the merge compares them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShardPlan {
    /// [`SHARD_PLAN_FORMAT`].
    pub format: String,
    /// Format version of `shard.json`.
    pub version: u32,
    /// The shard that wrote it.
    pub shard: Shard,
    /// Every input of the run (all shards), as episodes name their `source`, in input order.
    pub inputs: Vec<String>,
    /// The options that shape the output, as the converter describes them.
    pub settings: serde_json::Value,
    /// Size bound of the step part files.
    pub part_size_bytes: u64,
    /// The command line of the equivalent one-process run (recorded in `dataset.json`).
    pub command: String,
    /// Set when the shard's run ended; cleared while it runs.
    pub finished: bool,
    /// Inputs that failed and were skipped (`path: error`).
    #[serde(default)]
    pub failures: Vec<String>,
}

impl ShardPlan {
    /// The plan of `shard` in a run over `inputs` (refused when an input is given twice),
    /// not finished.
    pub fn new(
        shard: Shard,
        inputs: Vec<String>,
        settings: serde_json::Value,
        part_size_bytes: u64,
        command: String,
    ) -> Result<Self> {
        let mut seen = std::collections::HashSet::new();
        if let Some(twice) = inputs.iter().find(|i| !seen.insert(i.as_str())) {
            return Err(Error::DuplicateInput {
                input: twice.clone(),
            });
        }
        Ok(Self {
            format: SHARD_PLAN_FORMAT.to_string(),
            version: 1,
            shard,
            inputs,
            settings,
            part_size_bytes,
            command,
            finished: false,
            failures: Vec::new(),
        })
    }

    /// The positions in [`Self::inputs`] of this shard's inputs.
    pub fn share(&self) -> Vec<usize> {
        self.shard.share(&self.inputs)
    }

    /// Reads `DIR/shard.json`.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(SHARD_JSON);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io("reading", &path, e))?;
        let plan: Self = serde_json::from_str(&text).map_err(|source| Error::Json {
            path: path.clone(),
            source,
        })?;
        if plan.format != SHARD_PLAN_FORMAT || plan.version != 1 {
            return Err(Error::UnsupportedFormat {
                path,
                found: plan.format,
                version: plan.version,
                expected: SHARD_PLAN_FORMAT,
                expected_version: 1,
            });
        }
        Ok(plan)
    }

    /// Writes `DIR/shard.json` atomically.
    pub fn save(&self, dir: &Path) -> Result<()> {
        crate::fsio::save_json_without_newline(&dir.join(SHARD_JSON), self)
    }

    /// `None` when `other` is a shard of the same run (same shard count, inputs, settings
    /// and layout), otherwise what differs.
    pub fn differs_from(&self, other: &ShardPlan) -> Option<PlanDiff> {
        if self.shard.count != other.shard.count {
            return Some(PlanDiff::ShardCount {
                found: other.shard.count,
                expected: self.shard.count,
            });
        }
        if self.inputs != other.inputs {
            let only = |a: &[String], b: &[String]| a.iter().filter(|x| !b.contains(x)).count();
            let (extra, missing) = (
                only(&other.inputs, &self.inputs),
                only(&self.inputs, &other.inputs),
            );
            return Some(if extra == 0 && missing == 0 {
                PlanDiff::InputOrder
            } else {
                PlanDiff::Inputs {
                    found: other.inputs.len(),
                    expected: self.inputs.len(),
                    extra,
                    missing,
                }
            });
        }
        if self.settings != other.settings {
            return Some(PlanDiff::Options {
                keys: differing_keys(&self.settings, &other.settings),
            });
        }
        if self.part_size_bytes != other.part_size_bytes {
            return Some(PlanDiff::PartSize {
                found: other.part_size_bytes,
                expected: self.part_size_bytes,
            });
        }
        None
    }
}

/// How one shard plan differs from another ([`ShardPlan::differs_from`]); its message reads
/// after "made with".
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanDiff {
    /// Another shard count.
    #[error("{found} shards instead of {expected}")]
    ShardCount {
        /// The other plan's count.
        found: usize,
        /// This plan's count.
        expected: usize,
    },
    /// The same inputs in another order.
    #[error("the same inputs in another order")]
    InputOrder,
    /// Other inputs.
    #[error(
        "other inputs ({found} instead of {expected}: {extra} not in the other, {missing} missing)"
    )]
    Inputs {
        /// The other plan's inputs.
        found: usize,
        /// This plan's inputs.
        expected: usize,
        /// Inputs of the other plan that this one lacks.
        extra: usize,
        /// Inputs of this plan that the other lacks.
        missing: usize,
    },
    /// Other options.
    #[error("other options ({})", keys.join(", "))]
    Options {
        /// The settings whose values differ.
        keys: Vec<String>,
    },
    /// Another part size.
    #[error("another part size ({found} instead of {expected} bytes)")]
    PartSize {
        /// The other plan's part size, bytes.
        found: u64,
        /// This plan's part size, bytes.
        expected: u64,
    },
}

/// The top-level keys whose values differ (or `settings` when they are not both objects).
fn differing_keys(a: &serde_json::Value, b: &serde_json::Value) -> Vec<String> {
    match (a.as_object(), b.as_object()) {
        (Some(a), Some(b)) => {
            let mut keys: Vec<String> = a
                .keys()
                .chain(b.keys())
                .filter(|k| a.get(*k) != b.get(*k))
                .cloned()
                .collect();
            keys.sort();
            keys.dedup();
            keys
        }
        _ => vec!["settings".to_string()],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parsing_and_names() {
        assert_eq!(Shard::parse("1/3").unwrap(), Shard { index: 1, count: 3 });
        for bad in ["3/3", "4/4", "0/0", "a/3", "2", "-1/3"] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        let err = Shard::parse("4/4").unwrap_err().to_string();
        assert!(err.contains("4/4") && err.contains("0/4..3/4"), "{err}");
        let s = Shard {
            index: 2,
            count: 10,
        };
        assert_eq!(s.dir_name("shard"), "shard-00002-of-00010");
        assert_eq!(Shard::from_dir_name("shard", &s.dir_name("shard")), Some(s));
        assert_eq!(Shard::from_dir_name("convert", &s.dir_name("shard")), None);
        assert_eq!(Shard::from_dir_name("shard", "shard-00003-of-00003"), None);
    }

    #[test]
    fn shares_cover_every_input_once_whatever_the_order() {
        let names: Vec<String> = (0..11)
            .map(|i| format!("/r/{:02}.mcap", (i * 7) % 11))
            .collect();
        let mut reversed = names.clone();
        reversed.reverse();
        for count in 1..=13 {
            let mut all = Vec::new();
            let mut sizes = Vec::new();
            for index in 0..count {
                let shard = Shard { index, count };
                let mine = shard.share(&names);
                assert!(mine.windows(2).all(|w| w[0] < w[1]), "in input order");
                let by_name: Vec<&String> = mine.iter().map(|&i| &names[i]).collect();
                let again: Vec<&String> = shard
                    .share(&reversed)
                    .iter()
                    .map(|&i| &reversed[i])
                    .collect();
                let (mut a, mut b) = (by_name.clone(), again);
                a.sort();
                b.sort();
                assert_eq!(a, b, "the same names whatever the order");
                sizes.push(mine.len());
                all.extend(by_name);
            }
            all.sort();
            let mut expected: Vec<&String> = names.iter().collect();
            expected.sort();
            assert_eq!(all, expected);
            let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
            assert!(hi - lo <= 1, "{sizes:?}");
        }
    }

    #[test]
    fn plans_compare() {
        let plan = |inputs: &[&str], keep: bool| {
            ShardPlan::new(
                Shard { index: 0, count: 2 },
                inputs.iter().map(|s| s.to_string()).collect(),
                serde_json::json!({ "keep_noops": keep, "codec": "png" }),
                1 << 20,
                "tracekit convert r --out d".into(),
            )
            .unwrap()
        };
        let a = plan(&["a", "b"], false);
        let mut other_shard = a.clone();
        other_shard.shard.index = 1;
        other_shard.finished = true;
        assert_eq!(a.differs_from(&other_shard), None);
        assert!(
            a.differs_from(&plan(&["a", "c"], false))
                .unwrap()
                .to_string()
                .contains("other inputs")
        );
        assert_eq!(
            a.differs_from(&plan(&["b", "a"], false)),
            Some(PlanDiff::InputOrder)
        );
        assert_eq!(
            a.differs_from(&plan(&["a", "b"], true))
                .unwrap()
                .to_string(),
            "other options (keep_noops)"
        );
        assert!(
            ShardPlan::new(
                a.shard,
                vec!["a".into(), "a".into()],
                serde_json::Value::Null,
                1,
                String::new()
            )
            .is_err()
        );
    }
}
