//! `tracekit convert --shard I/N` and `tracekit convert --merge DATASET`: a convert split over
//! a job array (see docs/scale.md). The work is in `tracekit_convert::ShardRun` and
//! `tracekit_schema::merge`; this parses, shows progress and prints.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use tracekit_convert::{ConvertOptions, ShardRun};
use tracekit_schema::Merge;
use tracekit_schema::Shard;

/// The command line as a one-process run would have it: without `--shard I/N`, so that every
/// shard records the same command and the merged `dataset.json` matches a one-process run.
pub fn one_process_command(args: impl Iterator<Item = String>) -> String {
    let mut out = Vec::new();
    let mut skip_value = false;
    for arg in args {
        if skip_value {
            skip_value = false;
        } else if arg == "--shard" {
            skip_value = true;
        } else if !arg.starts_with("--shard=") {
            out.push(arg);
        }
    }
    out.join(" ")
}

/// `tracekit convert RECORDINGS... --out DATASET --shard I/N`.
pub fn shard(
    recordings: &[PathBuf],
    out: &Path,
    spec: &str,
    options: ConvertOptions,
    json: bool,
) -> anyhow::Result<ExitCode> {
    let shard = Shard::parse(spec).context("--shard")?;
    let started = std::time::Instant::now();
    let run = ShardRun::prepare(recordings, out, shard, &options)
        .with_context(|| format!("planning shard {shard} of {}", out.display()))?;
    let bar = super::super::progress(run.files().len() as u64, "convert", json);
    let options = options.on_progress(std::sync::Arc::new(super::super::Bar(bar.clone())));
    let result = run.run(&options);
    bar.finish_and_clear();
    let mut summary = result
        .map_err(super::with_hint)
        .with_context(|| format!("converting shard {shard} of {}", out.display()))?;
    if let Some(c) = &mut summary.convert {
        super::add_hints(&mut c.failures);
    }
    let nothing_converted = summary
        .nothing_converted
        .as_deref()
        .map(|e| match super::hint(e) {
            Some(h) => format!("{e}; {h}"),
            None => e.to_string(),
        });
    let secs = started.elapsed().as_secs_f64();
    if json {
        super::super::say(serde_json::to_string_pretty(&serde_json::json!({
            "shard": summary,
            "seconds": secs,
        }))?);
        return Ok(ExitCode::SUCCESS);
    }
    let converted = summary.convert.as_ref();
    for f in converted.iter().flat_map(|c| &c.failures) {
        super::super::say(format!("skipped {}: {}", f.path, f.error));
    }
    let episodes = converted.map_or(0, |c| c.episodes_written);
    let existing = converted.map_or(0, |c| c.skipped_existing);
    super::super::say(format!(
        "shard {}: {} of {} recordings into {}: {episodes} episodes written, {existing} already there{} in {secs:.1} s; merge with `tracekit convert --merge {}` when every shard is done",
        summary.shard,
        summary.share,
        summary.inputs,
        summary.dir,
        nothing_converted
            .map(|w| format!(" ({w})"))
            .unwrap_or_default(),
        out.display(),
    ));
    Ok(ExitCode::SUCCESS)
}

/// `tracekit convert --merge DATASET`.
pub fn merge(dataset: &Path, json: bool) -> anyhow::Result<ExitCode> {
    let started = std::time::Instant::now();
    let merge = Merge::plan(dataset)
        .map_err(super::super::hint::schema_error)
        .with_context(|| format!("merging the shards of {}", dataset.display()))?;
    let bar = super::super::progress(merge.episodes() as u64, "merge", json);
    let result = merge.run(&super::super::Bar(bar.clone()));
    bar.finish_and_clear();
    let summary = result
        .map_err(super::super::hint::schema_error)
        .with_context(|| format!("merging the shards of {}", dataset.display()))?;
    let secs = started.elapsed().as_secs_f64();
    if json {
        super::super::say(serde_json::to_string_pretty(&serde_json::json!({
            "merge": summary,
            "seconds": secs,
        }))?);
        return Ok(ExitCode::SUCCESS);
    }
    for f in &summary.failures {
        super::super::say(format!("skipped {f}"));
    }
    if summary.completed_earlier_merge {
        super::super::say(format!(
            "{}: completed a merge that had been interrupted while moving its files: {} episodes",
            summary.dataset, summary.episodes
        ));
        return Ok(ExitCode::SUCCESS);
    }
    let mib = |b: u64| b as f64 / (1024.0 * 1024.0);
    super::super::say(format!(
        "{}: {} shards merged into {} episodes ({} steps, {} tasks) in {secs:.1} s; {} of {} parts moved whole ({:.1} MiB), {:.1} MiB rewritten",
        summary.dataset,
        summary.shards,
        summary.episodes,
        summary.steps,
        summary.tasks,
        summary.parts_moved,
        summary.parts,
        mib(summary.bytes_moved),
        mib(summary.bytes_rewritten),
    ));
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shard_flag_leaves_the_command() {
        let args = |s: &str| {
            s.split(' ')
                .map(String::from)
                .collect::<Vec<_>>()
                .into_iter()
        };
        assert_eq!(
            one_process_command(args("tk convert r --shard 1/4 --out d")),
            "tk convert r --out d"
        );
        assert_eq!(
            one_process_command(args("tk convert r --out d --shard=1/4")),
            "tk convert r --out d"
        );
    }
}
