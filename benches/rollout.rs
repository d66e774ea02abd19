//! Closed-loop rollout speed: makes a small synthetic set through the whole pipeline (synth ->
//! convert -> annotate -> split -> export; 16 episodes of 4 tasks, 160x120 cameras at 15 Hz,
//! the size of the set docs/train.md evaluates), then times
//!
//! - the environment alone: the synthetic tabletop stepped with the demonstrations' own plans
//!   (the oracle), both cameras rendered every `QUERY_EVERY` steps as a rollout renders them;
//! - rollouts with a policy: `tracekit train --closed-loop` for `icrt` (one transformer pass
//!   per policy step) and `ours` (two: the trace, then the action chunk), a few training steps
//!   only (speed does not depend on the weights, and an untrained policy runs every rollout to
//!   its step budget, so every run does the same work).
//!
//! It prints environment steps/s and policy steps/s, and what the full five-row table of
//! docs/train.md (30 rollouts per row and split) costs at these rates when every rollout runs
//! to its budget.
//!
//! `cargo bench --bench rollout --profile dev` (the dev profile optimises the hot crates).
//! `TRACEKIT_BENCH_ROLLOUTS=N` changes the rollouts per row and split (default 4).

#![allow(clippy::print_stdout, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use tracekit_synth::ScenesFile;
use tracekit_synth::{ROLLOUT_SCENE_BASE, TabletopEnv};

/// Environment steps per policy step of the set (the training spacing at 15 Hz).
const QUERY_EVERY: usize = 2;
/// Step budget of every rollout.
const BUDGET: usize = 120;

fn tracekit(exe: &Path, args: &[&str]) -> String {
    let out = Command::new(exe).args(args).output().unwrap();
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Environment steps/s of the oracle with rendering at every policy step, over `scenes`
/// scenes of every task of the set.
fn environment_rate(rec: &Path, scenes: u64) -> (usize, f64) {
    let set = ScenesFile::load(&rec.join("scenes.json")).unwrap();
    let tasks: Vec<tracekit_synth::Task> = set
        .tasks
        .iter()
        .map(|t| tracekit_synth::Task::parse(t).unwrap())
        .collect();
    let start = Instant::now();
    let mut steps = 0;
    for i in 0..scenes {
        for task in &tasks {
            let mut env = TabletopEnv::reset(&set, task, ROLLOUT_SCENE_BASE + i, BUDGET).unwrap();
            let mut k = 0;
            loop {
                if k % QUERY_EVERY == 0 {
                    std::hint::black_box(env.render());
                }
                let hold = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f64::from(env.state()[7])];
                let action = env.oracle_action(k).unwrap_or(hold);
                k += 1;
                if env.step(&action).unwrap().done {
                    break;
                }
            }
            steps += k;
        }
    }
    (steps, start.elapsed().as_secs_f64())
}

fn main() {
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_tracekit"));
    let rollouts: usize = std::env::var("TRACEKIT_BENCH_ROLLOUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4);
    let tmp = tempfile::tempdir().unwrap();
    let p = |s: &str| tmp.path().join(s).to_string_lossy().into_owned();
    let t = Instant::now();
    tracekit(
        &exe,
        &[
            "synth",
            "--out",
            &p("rec"),
            "--episodes",
            "16",
            "--tasks",
            "4",
            "--seed",
            "22",
            "--size",
            "160x120",
            "--fps",
            "15",
        ],
    );
    tracekit(&exe, &["convert", &p("rec"), "--out", &p("ds")]);
    tracekit(&exe, &["annotate", &p("ds")]);
    tracekit(&exe, &["split", &p("ds"), "--unseen", "1", "--seed", "1"]);
    tracekit(&exe, &["export", &p("ds"), "--out", &p("shards")]);
    println!("fixture built in {:.1} s", t.elapsed().as_secs_f64());

    let (steps, secs) = environment_rate(Path::new(&p("rec")), 3);
    let env_rate = steps as f64 / secs;
    println!(
        "environment (oracle, both 160x120 cameras rendered every {QUERY_EVERY} steps): {steps} steps in {secs:.2} s: {env_rate:.0} steps/s"
    );

    let mut table_secs = 0.0;
    for (variant, rows) in [("icrt", 1.0), ("ours", 4.0)] {
        let out = p(&format!("run-{variant}"));
        let budget = BUDGET.to_string();
        let n = rollouts.to_string();
        let stdout = tracekit(
            &exe,
            &[
                "train",
                &p("shards"),
                "--variant",
                variant,
                "--steps",
                "5",
                "--closed-loop",
                &p("rec"),
                "--rollouts",
                &n,
                "--step-budget",
                &budget,
                "--query-every",
                &QUERY_EVERY.to_string(),
                "--out",
                &out,
                "--json",
            ],
        );
        let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let run = &summary["closed_loop_run"];
        let env_steps = run["env_steps"].as_f64().unwrap();
        let policy_steps = run["policy_steps"].as_f64().unwrap();
        let secs = run["secs"].as_f64().unwrap();
        println!(
            "rollouts with {variant:<5} {} rollouts, {env_steps:.0} environment steps ({policy_steps:.0} policy steps) in {secs:.2} s: {:.0} environment steps/s, {:.1} policy steps/s",
            2 * rollouts,
            env_steps / secs,
            policy_steps / secs
        );
        // icrt stands for itself; ours for the four rows with reasoning tokens (to and ours
        // generate, the dropout rows make one pass: counting them at ours' rate is an upper
        // bound).
        table_secs += rows * 60.0 * BUDGET as f64 / (env_steps / secs);
    }
    println!(
        "the five-row table (30 rollouts per row and split, every rollout to its {BUDGET}-step budget): at most {:.0} s ({:.1} min)",
        table_secs,
        table_secs / 60.0
    );
}
