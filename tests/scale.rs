//! Tests: a convert split over a job array (`convert --shard I/N`, `convert --merge`), the
//! annotate array on the merged dataset, bad shard plans, and the documented sbatch scripts
//! on a real one-node SLURM (scripts/slurm/local-cluster.sh): every merged dataset is
//! compared byte for byte with a one-process run over the same recordings.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use crate::common;

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Runs `tracekit ARGS`; panics with stderr on failure; returns stdout.
fn run_ok(args: &[&str]) -> String {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}",
        stderr(&out)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Runs `tracekit ARGS`, expects a failure without a panic; returns stderr.
fn run_err(args: &[&str]) -> String {
    let out = common::run(args);
    let err = stderr(&out);
    assert!(!out.status.success(), "tracekit {args:?} should fail");
    assert!(!err.contains("panicked"), "{err}");
    err
}

/// Synthetic MCAP recordings.
fn synth(rec: &Path, episodes: usize, seed: u64) {
    run_ok(&[
        "synth",
        "--out",
        rec.to_str().unwrap(),
        "--episodes",
        &episodes.to_string(),
        "--tasks",
        "3",
        "--seed",
        &seed.to_string(),
    ]);
}

/// Every file under `dir` (relative path -> bytes).
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                walk(root, &path, out);
            } else {
                let rel = path.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&path).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

/// Panics naming the files that differ.
fn assert_same_files(got: &Path, want: &Path) {
    let (got, want) = (files(got), files(want));
    let names = |m: &BTreeMap<String, Vec<u8>>| m.keys().cloned().collect::<Vec<_>>();
    assert_eq!(names(&got), names(&want), "the same files");
    let differ: Vec<&String> = want.keys().filter(|k| got[*k] != want[*k]).collect();
    assert!(differ.is_empty(), "files with other bytes: {differ:?}");
}

fn strs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn shards_merge_into_the_bytes_of_one_process_convert() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    synth(&rec, 7, 3);
    // Listed out of sorted order: episodes follow the input order, shards the sorted names.
    let mut inputs: Vec<String> = std::fs::read_dir(&rec)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .map(|p| p.display().to_string())
        .collect();
    inputs.sort();
    inputs.rotate_left(3);
    inputs.swap(0, 5);
    let ds = tmp.path().join("ds");
    let with = |extra: &[&str]| {
        let mut all = vec!["convert"];
        all.extend(inputs.iter().map(String::as_str));
        all.extend(["--out", s(&ds), "--part-size-mb", "1"]);
        all.extend_from_slice(extra);
        all.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };

    // The one-process reference (moved aside: the merged dataset is written at the same path,
    // so that the recorded command lines agree), annotated by one process too.
    run_ok(&strs(&with(&[])));
    let reference = tmp.path().join("reference");
    std::fs::rename(&ds, &reference).unwrap();

    for bad in ["4/4", "0/0", "1", "a/4"] {
        let err = run_err(&strs(&with(&["--shard", bad])));
        assert!(err.contains(&format!("shard `{bad}`")), "{err}");
    }
    assert!(!ds.exists(), "a bad shard spec writes nothing");

    run_ok(&strs(&with(&["--shard", "2/4"])));
    run_ok(&strs(&with(&["--shard", "0/4"])));
    let err = run_err(&["convert", "--merge", s(&ds)]);
    assert!(err.contains("shard(s) 1/4, 3/4 missing"), "{err}");
    // A shard made with other options is named; a finished shard stays as it was.
    run_ok(&strs(&with(&["--shard", "1/4", "--keep-noops"])));
    run_ok(&strs(&with(&["--shard", "3/4"])));
    let before = files(&ds);
    let err = run_err(&["convert", "--merge", s(&ds)]);
    assert!(
        err.contains("shard 1/4 was made with other options (episode) than shard 0/4"),
        "{err}"
    );
    assert_eq!(files(&ds), before, "a refused merge changes nothing");
    // Re-running that shard with the right options is refused until its folder is removed.
    let err = run_err(&strs(&with(&["--shard", "1/4"])));
    assert!(
        err.contains("convert-00001-of-00004 was begun with other options"),
        "{err}"
    );
    std::fs::remove_dir_all(ds.join("shards/convert-00001-of-00004")).unwrap();
    run_ok(&strs(&with(&["--shard", "1/4"])));
    // Every shard is a complete dataset of its own; re-running one resumes (nothing to do).
    let shard0 = ds.join("shards/convert-00000-of-00004");
    let shard0_files = files(&shard0);
    let out = run_ok(&strs(&with(&["--shard", "0/4"])));
    assert!(out.contains("0 episodes written"), "{out}");
    assert_eq!(files(&shard0), shard0_files);
    run_ok(&["validate", s(&shard0)]);

    // An unfinished shard is named.
    let plan_path = ds.join("shards/convert-00003-of-00004/shard.json");
    let plan = std::fs::read_to_string(&plan_path).unwrap();
    std::fs::write(
        &plan_path,
        plan.replace("\"finished\": true", "\"finished\": false"),
    )
    .unwrap();
    let err = run_err(&["convert", "--merge", s(&ds)]);
    assert!(
        err.contains("shard 3/4")
            && err.contains("is not finished")
            && err.contains("run (or resume) it with --shard 3/4"),
        "{err}"
    );
    std::fs::write(&plan_path, &plan).unwrap();

    // A shard's part that a power cut left short (parts are not synced) is named; running the
    // shard again converts its episodes again.
    let part = ds.join("shards/convert-00003-of-00004/steps/part-00000.parquet");
    common::cut_short(&part, 2);
    let before = files(&ds);
    let err = run_err(&["convert", "--merge", s(&ds)]);
    assert!(
        err.contains("shard 3/4")
            && err.contains("steps/part-00000.parquet is not whole")
            && err.contains("run the shard again (--shard 3/4)"),
        "{err}"
    );
    assert_eq!(files(&ds), before, "a refused merge changes nothing");
    run_ok(&strs(&with(&["--shard", "3/4"])));

    let out = run_ok(&["convert", "--merge", s(&ds), "--json"]);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["merge"]["episodes"], 7, "{out}");
    assert_same_files(&ds, &reference);

    // A merge into a dataset that has episodes is refused and changes nothing.
    let before = files(&ds);
    let err = run_err(&["convert", "--merge", s(&ds)]);
    assert!(
        err.contains("already holds a dataset (7 episodes)"),
        "{err}"
    );
    assert_eq!(files(&ds), before);
    // So is a sharded convert into it.
    let err = run_err(&strs(&with(&["--shard", "0/4"])));
    assert!(err.contains("a dataset already exists"), "{err}");
    assert_eq!(files(&ds), before);

    // The merged dataset annotates in shards like any dataset, into the same bytes.
    run_ok(&["annotate", s(&reference)]);
    run_ok(&["annotate", s(&ds), "--shard", "1/2"]);
    run_ok(&["annotate", s(&ds), "--shard", "0/2"]);
    run_ok(&["annotate", s(&ds), "--merge"]);
    assert_same_files(&ds, &reference);
}

#[test]
fn shards_of_a_folder_move_the_parts_that_keep_their_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    // More shards than recordings: a shard with nothing to do is finished and empty.
    synth(&rec, 3, 4);
    let ds = tmp.path().join("ds");
    let args = |extra: &[&str]| {
        let mut all = vec!["convert", s(&rec), "--out", s(&ds), "--part-size-mb", "1"];
        all.extend_from_slice(extra);
        all.iter().map(|a| a.to_string()).collect::<Vec<_>>()
    };
    run_ok(&strs(&args(&[])));
    let reference = tmp.path().join("reference");
    std::fs::rename(&ds, &reference).unwrap();
    for i in 0..4 {
        let out = run_ok(&strs(&args(&["--shard", &format!("{i}/4")])));
        if i == 0 {
            assert!(out.contains("0 of 3 recordings"), "{out}");
        }
    }
    // Each shard's dataset annotated on its own: the merge carries the annotations over, but
    // only when every shard with episodes has them.
    run_ok(&["annotate", s(&reference)]);
    let shard = |i: usize| ds.join(format!("shards/convert-{i:05}-of-00004"));
    run_ok(&["annotate", s(&shard(1))]);
    run_ok(&["annotate", s(&shard(3))]);
    let err = run_err(&["convert", "--merge", s(&ds)]);
    assert!(
        err.contains("shard 2/4 has no (finished) annotations but shard 1/4 has"),
        "{err}"
    );
    run_ok(&["annotate", s(&shard(2))]);
    assert!(
        !shard(0).join("dataset.json").exists(),
        "the empty shard has no dataset"
    );
    let out = run_ok(&["convert", "--merge", s(&ds), "--json"]);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    let merge = &summary["merge"];
    // Each synthetic episode fills a 1 MiB part: the first (shard 1's; shard 0 is empty)
    // keeps its bytes and is moved, the others are renumbered.
    assert_eq!(merge["parts"], 3, "{out}");
    assert_eq!(merge["parts_moved"], 1, "{out}");
    assert!(merge["bytes_rewritten"].as_u64().unwrap() > 0, "{out}");
    assert_same_files(&ds, &reference);
    assert!(!ds.join("shards").exists() && !ds.join(".merge-staging").exists());
}

// ---------- a real SLURM ----------

/// The one-node SLURM of `scripts/slurm/local-cluster.sh`, stopped (by its PIDs) on drop.
struct Cluster {
    state: PathBuf,
    conf: PathBuf,
}

impl Cluster {
    fn start(state: &Path) -> Cluster {
        let script = common::repo().join("scripts/slurm/local-cluster.sh");
        let out = Command::new("bash")
            .arg(&script)
            .arg("start")
            .arg(state)
            .output()
            .expect("bash runs");
        let cluster = Cluster {
            state: state.to_path_buf(),
            conf: state.join("slurm.conf"),
        };
        assert!(
            out.status.success(),
            "the one-node SLURM did not start (scripts/setup.sh installs slurm-wlm and munge; the script needs root):\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            stderr(&out)
        );
        cluster
    }

    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    /// Waits (bounded) until none of `jobs` is pending or running; returns each job's (and
    /// array task's) final state.
    fn wait(&self, jobs: &[&str], timeout: Duration) -> Vec<(String, String)> {
        let started = Instant::now();
        loop {
            let out = self
                .command("squeue")
                .args(["-h", "-o", "%i %T", "-j", &jobs.join(",")])
                .output()
                .expect("squeue runs");
            let queued = String::from_utf8_lossy(&out.stdout).trim().to_string();
            if out.status.success() && queued.is_empty() {
                break;
            }
            assert!(
                started.elapsed() < timeout,
                "jobs still queued after {timeout:?}:\n{queued}\n{}",
                self.logs()
            );
            std::thread::sleep(Duration::from_millis(500));
        }
        let mut states = Vec::new();
        for job in jobs {
            let out = self
                .command("scontrol")
                .args(["show", "job", "-o", job])
                .output()
                .expect("scontrol runs");
            for line in String::from_utf8_lossy(&out.stdout).lines() {
                let field = |key: &str| {
                    line.split_whitespace()
                        .find_map(|f| f.strip_prefix(key))
                        .unwrap_or("?")
                        .to_string()
                };
                let id = match field("ArrayTaskId=").as_str() {
                    "?" => field("JobId="),
                    task => format!("{}_{task}", field("ArrayJobId=")),
                };
                states.push((id, field("JobState=")));
            }
        }
        states
    }

    fn logs(&self) -> String {
        let mut text = String::new();
        for dir in [self.state.clone(), self.state.join("logs")] {
            let Ok(entries) = std::fs::read_dir(&dir) else {
                continue;
            };
            for e in entries.flatten() {
                let p = e.path();
                if p.extension().is_some_and(|x| x == "log" || x == "out") {
                    let body = std::fs::read_to_string(&p).unwrap_or_default();
                    let tail: Vec<&str> = body.lines().rev().take(15).collect();
                    text += &format!("---- {}\n", p.display());
                    for l in tail.iter().rev() {
                        text += &format!("{l}\n");
                    }
                }
            }
        }
        text
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let script = common::repo().join("scripts/slurm/local-cluster.sh");
        let _ = Command::new("bash")
            .arg(script)
            .arg("stop")
            .arg(&self.state)
            .status();
    }
}

#[test]
#[allow(clippy::print_stderr)]
fn a_slurm_job_array_converts_and_annotates_like_one_process() {
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    synth(&rec, 8, 11);
    let ds = tmp.path().join("ds");
    let bin = env!("CARGO_BIN_EXE_tracekit");
    // What the array tasks of scripts/slurm/*.sbatch run (one CPU each), in one process.
    let started = Instant::now();
    run_ok(&[
        "convert",
        s(&rec),
        "--part-size-mb",
        "1",
        "--out",
        s(&ds),
        "--jobs",
        "1",
    ]);
    let one_process = started.elapsed();
    run_ok(&["annotate", s(&ds), "--threads", "1"]);
    let reference = tmp.path().join("reference");
    std::fs::rename(&ds, &reference).unwrap();

    let cluster = Cluster::start(&tmp.path().join("slurm"));
    let logs = cluster.state.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    let sbatch_options = format!("--cpus-per-task=1 --output={}/%x-%A_%a.out", logs.display());
    let slurm = common::repo().join("scripts/slurm");
    let check = |states: &[(String, String)], expected: usize| {
        assert_eq!(states.len(), expected, "{states:?}\n{}", cluster.logs());
        assert!(
            states.iter().all(|(_, state)| state == "COMPLETED"),
            "{states:?}\n{}",
            cluster.logs()
        );
    };

    // The whole chain of submit.sh: convert array -> merge -> annotate array -> annotate merge.
    let started = Instant::now();
    let out = cluster
        .command("bash")
        .arg(slurm.join("submit.sh"))
        .args(["4", s(&ds), s(&rec), "--part-size-mb", "1"])
        .env("TRACEKIT", bin)
        .env("TRACEKIT_SBATCH", &sbatch_options)
        .output()
        .expect("submit.sh runs");
    assert!(out.status.success(), "submit.sh failed:\n{}", stderr(&out));
    let ids: BTreeMap<String, String> = String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .filter_map(|kv| kv.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let jobs: Vec<&str> = ["convert", "merge", "annotate", "annotate_merge"]
        .iter()
        .map(|k| ids.get(*k).map(String::as_str).expect("a job id per stage"))
        .collect();
    let converted = cluster.wait(&jobs[..2], Duration::from_secs(600));
    let array_convert = started.elapsed();
    let annotated = cluster.wait(&jobs[2..], Duration::from_secs(600));
    let chain = started.elapsed();
    // 4 convert tasks and the merge; 4 annotate tasks and their merge.
    check(&converted, 5);
    check(&annotated, 5);
    assert_same_files(&ds, &reference);
    std::fs::remove_dir_all(&ds).unwrap();

    // Convert and annotate in one array task (convert-annotate.sbatch), then the merge.
    let started = Instant::now();
    let sbatch = |args: &[&str]| {
        let out = cluster
            .command("sbatch")
            .arg("--parsable")
            .args(sbatch_options.split(' '))
            .args(args)
            .env("TRACEKIT", bin)
            .output()
            .expect("sbatch runs");
        assert!(
            out.status.success(),
            "sbatch {args:?} failed:\n{}",
            stderr(&out)
        );
        String::from_utf8_lossy(&out.stdout).trim().to_string()
    };
    let script = |name: &str| slurm.join(name).display().to_string();
    let array = sbatch(&[
        "--array=0-3",
        &script("convert-annotate.sbatch"),
        s(&ds),
        s(&rec),
        "--part-size-mb",
        "1",
    ]);
    let merge = sbatch(&[
        &format!("--dependency=afterok:{array}"),
        &script("merge.sbatch"),
        s(&ds),
    ]);
    let states = cluster.wait(&[&array, &merge], Duration::from_secs(600));
    let one_task = started.elapsed();
    check(&states, 5);
    assert_same_files(&ds, &reference);
    // Informational (timing is never asserted): shown with --nocapture.
    eprintln!(
        "8 synthetic recordings, 2 CPUs: one process converts in {one_process:.1?}; the SLURM array of 4 \
         (one CPU each) converts and merges in {array_convert:.1?}, with the annotate array and its merge \
         in {chain:.1?}; converting and annotating in one array task, then merging: {one_task:.1?}"
    );
}
