//! `tracekit split`: task subsets, unseen-task hold-out and validation episodes, written to
//! `DATASET/splits.json` (the logic is `tracekit_schema::shards::Splits::compute`).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use tracekit_schema::DatasetReader;
use tracekit_schema::format::SPLITS_JSON;
use tracekit_schema::shards::{SplitOptions, Splits, UnseenRule, ValRule};

/// Arguments of `tracekit split`.
#[derive(clap::Args)]
pub struct Args {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// Hold out this many tasks as unseen.
    #[arg(long, value_name = "N", group = "unseen_rule")]
    pub unseen: Option<usize>,
    /// Hold out this fraction of the tasks as unseen (rounded to a task count).
    #[arg(long, value_name = "F", group = "unseen_rule")]
    pub unseen_fraction: Option<f64>,
    /// Hold out these tasks (language labels, comma-separated).
    #[arg(long, value_name = "LABELS", group = "unseen_rule")]
    pub unseen_tasks: Option<String>,
    /// Choose unseen tasks per task group (tasks.parquet `group`), in proportion to its size.
    #[arg(long)]
    pub by_group: bool,
    /// Tasks with fewer successful episodes are reported and left out.
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub min_demos: usize,
    /// Hold out this many episodes of every seen task for validation.
    #[arg(long, value_name = "N", conflicts_with = "val_fraction")]
    pub val_episodes: Option<usize>,
    /// Hold out this fraction of every seen task's episodes for validation.
    #[arg(long, value_name = "F")]
    pub val_fraction: Option<f64>,
    /// Seed of the random choices (same seed, same split).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print the existing splits.json as a table instead of making a new one.
    #[arg(long)]
    pub show: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let dir = &args.dataset;
    if args.show {
        let splits = Splits::load(dir)
            .map_err(super::hint::schema_error)
            .with_context(|| format!("reading {}", dir.join(SPLITS_JSON).display()))?;
        if args.json {
            super::say(serde_json::to_string_pretty(&splits)?);
        } else {
            super::say(table(&splits).trim_end());
        }
        return Ok(ExitCode::SUCCESS);
    }
    let reader = DatasetReader::open(dir)
        .map_err(super::hint::schema_error)
        .with_context(|| format!("opening dataset {}", dir.display()))?;
    let unseen = match (&args.unseen, &args.unseen_fraction, &args.unseen_tasks) {
        (Some(n), _, _) => UnseenRule::Count(*n),
        (_, Some(f), _) => UnseenRule::Fraction(*f),
        (_, _, Some(labels)) => UnseenRule::Tasks(
            labels
                .split(',')
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty())
                .collect(),
        ),
        _ => UnseenRule::None,
    };
    let val = match (args.val_episodes, args.val_fraction) {
        (Some(n), _) => ValRule::Episodes(n),
        (_, Some(f)) => ValRule::Fraction(f),
        _ => ValRule::None,
    };
    let options = SplitOptions::new()
        .seed(args.seed)
        .min_demos(args.min_demos)
        .unseen(unseen)
        .by_group(args.by_group)
        .val(val);
    let splits = Splits::compute(reader.tasks(), reader.episodes(), &options)
        .map_err(super::hint::schema_error)
        .with_context(|| format!("splitting {}", dir.display()))?;
    splits
        .save(dir)
        .map_err(super::hint::schema_error)
        .with_context(|| format!("writing {}", dir.join(SPLITS_JSON).display()))?;
    for t in &splits.too_few_demos {
        tracing::warn!(
            "task {:?} has {} successful episodes (fewer than --min-demos {}): left out",
            t.task,
            t.demos,
            splits.rules.min_demos
        );
    }
    if args.json {
        super::say(serde_json::to_string_pretty(&summary(&splits))?);
    } else {
        super::say(format!(
            "{}: {} seen tasks ({} train + {} val episodes), {} unseen tasks ({} episodes), {} tasks with too few demos, {} failed episodes left out (seed {})",
            dir.join(SPLITS_JSON).display(),
            splits.seen_tasks.len(),
            splits.train_episodes.len(),
            splits.val_episodes.len(),
            splits.unseen_tasks.len(),
            splits.unseen_episodes.len(),
            splits.too_few_demos.len(),
            splits.failed_episodes.len(),
            splits.seed
        ));
    }
    Ok(ExitCode::SUCCESS)
}

fn summary(s: &Splits) -> serde_json::Value {
    serde_json::json!({
        "seed": s.seed,
        "seen_tasks": s.seen_tasks.len(),
        "unseen_tasks": s.unseen_tasks.len(),
        "too_few_demos": s.too_few_demos.iter().map(|t| &t.task).collect::<Vec<_>>(),
        "train_episodes": s.train_episodes.len(),
        "val_episodes": s.val_episodes.len(),
        "unseen_episodes": s.unseen_episodes.len(),
        "failed_episodes": s.failed_episodes.len(),
    })
}

/// One line per task: index, split, group, episode counts, label.
pub fn table(s: &Splits) -> String {
    let mut rows: Vec<(i64, &str, &str, usize, usize, &str)> = Vec::new();
    for t in &s.seen_tasks {
        rows.push((
            t.task_index,
            "seen",
            &t.group,
            t.episodes.len(),
            t.val_episodes.len(),
            &t.task,
        ));
    }
    for t in &s.unseen_tasks {
        rows.push((
            t.task_index,
            "unseen",
            &t.group,
            t.episodes.len(),
            0,
            &t.task,
        ));
    }
    for t in &s.too_few_demos {
        rows.push((t.task_index, "too-few", &t.group, t.demos, 0, &t.task));
    }
    rows.sort_by_key(|r| r.0);
    let gw = rows.iter().map(|r| r.2.len()).max().unwrap_or(0).max(5);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>5}  {:<7}  {:<gw$}  {:>8}  {:>4}  task",
        "index", "split", "group", "episodes", "val"
    );
    for (i, split, group, n, v, task) in &rows {
        let _ = writeln!(
            out,
            "{i:>5}  {split:<7}  {group:<gw$}  {n:>8}  {v:>4}  {task}"
        );
    }
    let r = &s.rules;
    let _ = writeln!(
        out,
        "seed {}, min demos {}, unseen {:?}{}, validation {:?}; successful episodes only ({} failed left out)",
        s.seed,
        r.min_demos,
        r.unseen,
        if r.by_group { " by group" } else { "" },
        r.val,
        s.failed_episodes.len()
    );
    let _ = writeln!(
        out,
        "episodes: {} train, {} val, {} unseen",
        s.train_episodes.len(),
        s.val_episodes.len(),
        s.unseen_episodes.len()
    );
    out
}
