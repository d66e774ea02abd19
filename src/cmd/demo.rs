//! `tracekit demo`: synthetic recordings -> every pipeline stage -> a short report.
//!
//! Each stage runs as its own process (`std::env::current_exe()` with the stage's documented
//! command line), exactly as a user would type it, so the demo exercises the real CLI and no
//! crate depends on another stage's argument structs. A stage that exits with code 2 ("not
//! implemented yet") is reported as not built; stages that need its output are skipped.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::Instant;

use anyhow::Context;

/// Arguments of `tracekit demo`.
#[derive(clap::Args)]
pub struct Args {
    /// Working directory for the recordings, dataset, shards and viewer file. Created; a
    /// directory left by an earlier demo is cleared first, any other must not exist or be empty.
    #[arg(long, default_value = "tracekit-demo")]
    pub out: PathBuf,
    /// Episodes to synthesise.
    #[arg(long, default_value_t = 16)]
    pub episodes: usize,
    /// Distinct tasks among them (one is held out as unseen).
    #[arg(long, default_value_t = 4)]
    pub tasks: usize,
    /// Seed of the synthetic recordings.
    #[arg(long, default_value_t = 5)]
    pub seed: u64,
    /// Image size of the synthetic cameras, WIDTHxHEIGHT.
    #[arg(long, default_value = "160x120")]
    pub size: String,
    /// Fraction of synthetic demos that fail (and that convert leaves out).
    #[arg(long, default_value_t = 0.0)]
    pub fail_rate: f64,
    /// Optimiser steps of the training check.
    #[arg(long, default_value_t = 200)]
    pub train_steps: usize,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Marks a directory as the demo's own, so a re-run may clear it.
const MARKER: &str = ".tracekit-demo";

/// How a stage ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
enum Outcome {
    Ok,
    NotBuilt,
    Failed,
    Skipped,
}

#[derive(Debug, serde::Serialize)]
struct StageReport {
    stage: &'static str,
    outcome: Outcome,
    seconds: f64,
    command: String,
    /// The stage's own summary line, or why it failed / was skipped.
    summary: String,
    output: Option<PathBuf>,
}

struct Stage {
    name: &'static str,
    args: Vec<String>,
    /// Stages whose success this one needs.
    needs: &'static [&'static str],
    output: Option<PathBuf>,
}

fn arg(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

fn prepare(out: &Path) -> anyhow::Result<()> {
    if out.join(MARKER).exists() {
        for sub in ["recordings", "dataset", "shards", "view.rrd", "report.json"] {
            let p = out.join(sub);
            if p.is_dir() {
                std::fs::remove_dir_all(&p).with_context(|| format!("clearing {}", p.display()))?;
            } else if p.exists() {
                std::fs::remove_file(&p).with_context(|| format!("clearing {}", p.display()))?;
            }
        }
    } else if out.exists() {
        let empty = std::fs::read_dir(out)
            .with_context(|| format!("reading {}", out.display()))?
            .next()
            .is_none();
        anyhow::ensure!(
            empty,
            "{} exists and was not made by `tracekit demo`: choose another --out",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::write(out.join(MARKER), "made by tracekit demo\n")
        .with_context(|| format!("writing {}", out.join(MARKER).display()))?;
    Ok(())
}

fn stages(args: &Args) -> Vec<Stage> {
    let out = &args.out;
    let rec = out.join("recordings");
    let data = out.join("dataset");
    let shards = out.join("shards");
    let rrd = out.join("view.rrd");
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    vec![
        Stage {
            name: "synth",
            args: [
                s(&["synth", "--out"]),
                vec![arg(&rec)],
                s(&[
                    "--episodes",
                    &args.episodes.to_string(),
                    "--tasks",
                    &args.tasks.to_string(),
                ]),
                s(&[
                    "--seed",
                    &args.seed.to_string(),
                    "--size",
                    &args.size,
                    "--fail-rate",
                    &args.fail_rate.to_string(),
                ]),
            ]
            .concat(),
            needs: &[],
            output: Some(rec.clone()),
        },
        Stage {
            name: "convert",
            args: [
                s(&["convert"]),
                vec![arg(&rec)],
                s(&["--out"]),
                vec![arg(&data)],
            ]
            .concat(),
            needs: &["synth"],
            output: Some(data.clone()),
        },
        Stage {
            name: "annotate",
            args: [
                s(&["annotate"]),
                vec![arg(&data)],
                s(&["--method", "projection"]),
            ]
            .concat(),
            needs: &["convert"],
            output: Some(data.join("annotations")),
        },
        Stage {
            name: "validate",
            args: [s(&["validate"]), vec![arg(&data)]].concat(),
            needs: &["convert"],
            output: None,
        },
        Stage {
            name: "split",
            args: [
                s(&["split"]),
                vec![arg(&data)],
                s(&["--unseen", "1", "--val-episodes", "1", "--seed", "1"]),
            ]
            .concat(),
            needs: &["convert"],
            output: Some(data.join("splits.json")),
        },
        Stage {
            name: "view",
            args: [
                s(&["view"]),
                vec![arg(&data)],
                s(&["--save"]),
                vec![arg(&rrd)],
            ]
            .concat(),
            needs: &["convert"],
            output: Some(rrd.clone()),
        },
        Stage {
            name: "export",
            args: [
                s(&["export"]),
                vec![arg(&data)],
                s(&["--out"]),
                vec![arg(&shards)],
            ]
            .concat(),
            needs: &["annotate", "split"],
            output: Some(shards.clone()),
        },
        Stage {
            name: "train",
            args: [
                s(&["train"]),
                vec![arg(&shards)],
                s(&["--check", "--steps", &args.train_steps.to_string()]),
                // A small closed-loop table (ours and the scripted oracle).
                s(&["--closed-loop"]),
                vec![arg(&rec)],
                s(&["--rollouts", "2"]),
            ]
            .concat(),
            needs: &["export"],
            output: Some(shards.join("runs")),
        },
    ]
}

/// The last non-empty line of a stage's output: its one-line summary.
fn last_line(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes)
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
        .to_string()
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let exe = std::env::current_exe().context("finding the tracekit executable")?;
    prepare(&args.out)?;
    let mut reports: Vec<StageReport> = Vec::new();
    for stage in stages(&args) {
        let command = format!("tracekit {}", stage.args.join(" "));
        let missing: Vec<&str> = stage
            .needs
            .iter()
            .copied()
            .filter(|n| {
                !reports
                    .iter()
                    .any(|r| r.stage == *n && r.outcome == Outcome::Ok)
            })
            .collect();
        if !missing.is_empty() {
            let report = StageReport {
                stage: stage.name,
                outcome: Outcome::Skipped,
                seconds: 0.0,
                command,
                summary: format!("needs {}", missing.join(", ")),
                output: None,
            };
            print_stage(&report, args.json);
            reports.push(report);
            continue;
        }
        let t = Instant::now();
        let result = Command::new(&exe)
            .args(&stage.args)
            .output()
            .with_context(|| format!("running {command}"))?;
        let seconds = t.elapsed().as_secs_f64();
        let (outcome, summary) = match result.status.code() {
            Some(0) => (Outcome::Ok, last_line(&result.stdout)),
            Some(2) if String::from_utf8_lossy(&result.stderr).contains("not implemented yet") => {
                (Outcome::NotBuilt, "not built yet".to_string())
            }
            _ => (Outcome::Failed, {
                let err = last_line(&result.stderr);
                let out = last_line(&result.stdout);
                if err.is_empty() { out } else { err }
            }),
        };
        let report = StageReport {
            stage: stage.name,
            outcome,
            seconds,
            command,
            summary,
            output: if outcome == Outcome::Ok {
                stage.output
            } else {
                None
            },
        };
        print_stage(&report, args.json);
        reports.push(report);
    }
    let total = started.elapsed().as_secs_f64();
    let failed = reports
        .iter()
        .filter(|r| r.outcome == Outcome::Failed)
        .count();
    let report_path = args.out.join("report.json");
    let json = serde_json::json!({ "seconds": total, "stages": reports });
    std::fs::write(&report_path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", report_path.display()))?;
    if args.json {
        super::say(serde_json::to_string_pretty(&json)?);
    } else {
        let count = |o: Outcome| reports.iter().filter(|r| r.outcome == o).count();
        super::say(format!(
            "demo: {} stages ok, {} not built yet, {} failed, {} skipped in {:.1} s; report in {}",
            count(Outcome::Ok),
            count(Outcome::NotBuilt),
            failed,
            count(Outcome::Skipped),
            total,
            report_path.display()
        ));
        if reports
            .iter()
            .any(|r| r.stage == "view" && r.outcome == Outcome::Ok)
        {
            let rrd = args.out.join("view.rrd");
            super::say(match super::view::find_rerun() {
                Some(rerun) => format!(
                    "open the traces with: {} {}",
                    rerun.display(),
                    rrd.display()
                ),
                None => format!(
                    "open the traces with: rerun {}  (pip install rerun-sdk==0.36.3)",
                    rrd.display()
                ),
            });
        }
    }
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn print_stage(r: &StageReport, json: bool) {
    if json {
        return;
    }
    let tag = match r.outcome {
        Outcome::Ok => "ok",
        Outcome::NotBuilt => "not built",
        Outcome::Failed => "FAILED",
        Outcome::Skipped => "skipped",
    };
    let place = r
        .output
        .as_ref()
        .map(|p| format!(" -> {}", p.display()))
        .unwrap_or_default();
    super::say(format!(
        "{:<9} {:<9} {:>6.1} s  {}{}",
        r.stage, tag, r.seconds, r.summary, place
    ));
}
