//! Episode selections: the one grammar of every `--episodes` option.
//!
//! A selection is a comma-separated list of items, each an episode index or a range of them:
//!
//! | item | episodes |
//! |---|---|
//! | `3` | episode 3 |
//! | `0..4` | 0, 1, 2, 3 (end excluded, as in Rust) |
//! | `0..=3` | 0, 1, 2, 3 (end included) |
//! | `..4` | from the first episode to 3 |
//! | `5..` | from 5 to the last episode |
//!
//! Indices start at 0. An empty item, a negative index or an empty range (`4..4`, `5..=3`)
//! is an error. Against a dataset, [`EpisodeRanges::resolve`] lists the selected episodes and
//! refuses an index the dataset does not have (a single index, or the last index of a closed
//! range); an open range stops at the last episode.
//!
//! ```
//! use tracekit_schema::EpisodeRanges;
//! let sel: EpisodeRanges = "1,4..=5,8..".parse()?;
//! assert_eq!(sel.resolve(10)?, [1, 4, 5, 8, 9]);
//! assert!(sel.contains(9) && !sel.contains(2));
//! assert!(sel.resolve(5).is_err()); // no episode 5
//! # Ok::<(), tracekit_schema::Error>(())
//! ```

use std::collections::BTreeSet;
use std::fmt;
use std::str::FromStr;

use crate::error::EpisodeSpecProblem;
use crate::{Error, Result};

/// A set of episode indices written as ranges (see the [module](self) for the grammar).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EpisodeRanges {
    items: Vec<Item>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Item {
    One(i64),
    /// `[start, end)`; `end` `None` means open to the last episode.
    Range {
        start: i64,
        end: Option<i64>,
    },
}

impl EpisodeRanges {
    /// Whether `episode` is selected.
    pub fn contains(&self, episode: i64) -> bool {
        self.items.iter().any(|item| match *item {
            Item::One(e) => e == episode,
            Item::Range { start, end } => episode >= start && end.is_none_or(|end| episode < end),
        })
    }

    /// The selected episodes of a dataset of `count` episodes, ascending and without
    /// repeats. Fails with [`Error::EpisodeOutOfRange`] for a single index, or a closed
    /// range's last index, that is not below `count`.
    pub fn resolve(&self, count: usize) -> Result<Vec<i64>> {
        let count = i64::try_from(count).unwrap_or(i64::MAX);
        let mut out = BTreeSet::new();
        for item in &self.items {
            match *item {
                Item::One(e) => {
                    check(e, count)?;
                    out.insert(e);
                }
                Item::Range { start, end } => {
                    let stop = match end {
                        Some(end) => {
                            check(end - 1, count)?;
                            end
                        }
                        None => count,
                    };
                    out.extend(start..stop);
                }
            }
        }
        Ok(out.into_iter().collect())
    }
}

fn check(episode: i64, count: i64) -> Result<()> {
    if episode >= count {
        return Err(Error::EpisodeOutOfRange {
            episode,
            count: count as u64,
        });
    }
    Ok(())
}

impl FromStr for EpisodeRanges {
    type Err = Error;

    fn from_str(spec: &str) -> Result<Self> {
        let bad = |problem: EpisodeSpecProblem| Error::EpisodeSpec {
            spec: spec.to_string(),
            problem,
        };
        let number = |text: &str| -> Result<i64> {
            let text = text.trim();
            let n: i64 = text.parse().map_err(|_| {
                bad(EpisodeSpecProblem::NotAnIndex {
                    text: text.to_string(),
                })
            })?;
            if n < 0 {
                return Err(bad(EpisodeSpecProblem::Negative));
            }
            Ok(n)
        };
        let mut items = Vec::new();
        for part in spec.split(',') {
            let part = part.trim();
            if part.is_empty() {
                return Err(bad(EpisodeSpecProblem::EmptyItem));
            }
            let Some((start, end)) = part.split_once("..") else {
                items.push(Item::One(number(part)?));
                continue;
            };
            let start = if start.trim().is_empty() {
                0
            } else {
                number(start)?
            };
            let end = end.trim();
            let end = if let Some(inclusive) = end.strip_prefix('=') {
                Some(number(inclusive)?.saturating_add(1))
            } else if end.is_empty() {
                None
            } else {
                Some(number(end)?)
            };
            if let Some(end) = end
                && end <= start
            {
                return Err(bad(EpisodeSpecProblem::EmptyRange {
                    range: part.to_string(),
                }));
            }
            items.push(Item::Range { start, end });
        }
        Ok(EpisodeRanges { items })
    }
}

impl fmt::Display for EpisodeRanges {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, item) in self.items.iter().enumerate() {
            if i > 0 {
                f.write_str(",")?;
            }
            match *item {
                Item::One(e) => write!(f, "{e}")?,
                Item::Range { start, end: None } => write!(f, "{start}..")?,
                Item::Range {
                    start,
                    end: Some(end),
                } => write!(f, "{start}..{end}")?,
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn resolve(spec: &str, count: usize) -> Result<Vec<i64>> {
        spec.parse::<EpisodeRanges>()?.resolve(count)
    }

    #[test]
    fn every_form_of_the_grammar() {
        assert_eq!(resolve("3", 10).unwrap(), [3]);
        assert_eq!(resolve("0..4", 10).unwrap(), [0, 1, 2, 3]);
        assert_eq!(resolve("0..=3", 10).unwrap(), [0, 1, 2, 3]);
        assert_eq!(resolve("..4", 10).unwrap(), [0, 1, 2, 3]);
        assert_eq!(resolve("7..", 10).unwrap(), [7, 8, 9]);
        assert_eq!(resolve(" 9, 1..3 ,2..=2", 10).unwrap(), [1, 2, 9]);
        assert_eq!(resolve("..", 3).unwrap(), [0, 1, 2]);
        assert_eq!(resolve("12..", 10).unwrap(), Vec::<i64>::new());
        let sel: EpisodeRanges = "1,4..=5,8..".parse().unwrap();
        assert_eq!(sel.to_string(), "1,4..6,8..");
        assert_eq!(sel.to_string().parse::<EpisodeRanges>().unwrap(), sel);
        assert!(sel.contains(100) && sel.contains(5) && !sel.contains(6));
    }

    #[test]
    fn bad_text_and_missing_episodes_are_clear_errors() {
        for (spec, says) in [
            ("", "empty item"),
            ("1,,2", "empty item"),
            ("x", "\"x\" is not an episode index"),
            ("-1", "start at 0"),
            ("4..4", "is empty"),
            ("5..=3", "is empty"),
            ("1..b", "\"b\" is not"),
        ] {
            let err = spec.parse::<EpisodeRanges>().unwrap_err().to_string();
            assert!(err.contains(says) && err.contains(spec), "{spec}: {err}");
        }
        let err = resolve("2,10", 10).unwrap_err().to_string();
        assert_eq!(err, "no episode 10 (the dataset has 10 episodes: 0..10)");
        assert!(resolve("0..=10", 10).is_err());
        assert!(resolve("0..10", 10).is_ok());
    }
}
