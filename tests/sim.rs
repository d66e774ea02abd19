//! Tests: robosuite end to end, the tiny scene. Demonstrations recorded by robosuite's own
//! code (scripts/sim/record.py in `.venv-sim`, made by `bash scripts/setup.sh --sim`), read by
//! convert's robomimic reader, annotated by projection and checked against robosuite's own
//! projection and segmentation mask, the action interface checked by an open-loop replay, then
//! a policy trained on the exported shards driving robosuite in closed loop. Skipped, saying so, when `.venv-sim` is missing.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{self, ok};

fn sim_python() -> Option<PathBuf> {
    let py = common::repo().join(".venv-sim/bin/python");
    py.exists().then_some(py)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn robosuite_demos_convert_project_and_drive_the_simulator() {
    let Some(py) = sim_python() else {
        // Saying that it skipped is the point of the message.
        #[allow(clippy::print_stderr)]
        {
            eprintln!(
                "skipped: .venv-sim is missing (bash scripts/setup.sh --sim makes it: robosuite and MuJoCo)"
            );
        }
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    // Two tasks, two demonstrations each (a training sequence needs two), 96x96 cameras.
    let out = Command::new(&py)
        .arg(common::repo().join("scripts/sim/record.py"))
        .args(["--out", s(&rec), "--tasks", "can,milk", "--demos", "2"])
        .args(["--size", "96", "--seed", "0", "--max-steps", "300"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "record.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sim: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("sim.json")).unwrap()).unwrap();
    for task in ["put the can in its bin", "put the milk in its bin"] {
        assert_eq!(sim["scripted"][task]["demos"], 2, "{sim}");
    }

    // convert reads robosuite's files with no flag: calibration from model_file, the
    // vertical flip, the task from the file name.
    let data = dir.path().join("dataset");
    ok(&["convert", s(&rec), "--out", s(&data)]);
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("dataset.json")).unwrap()).unwrap();
    let third = &meta["cameras"][0];
    assert_eq!(third["name"], "third_view");
    assert_eq!(third["calibration"]["flip"], "vertical", "{third}");
    assert_eq!(meta["fps"], 20.0);
    let tasks = common::python(
        "import pyarrow.parquet as pq, sys\n\
         print(sorted(t['task'] for t in pq.read_table(sys.argv[1]).to_pylist()))",
        &[&data.join("tasks.parquet")],
    );
    assert_eq!(
        tasks.trim(),
        "['put the can in its bin', 'put the milk in its bin']"
    );

    // The projection lands where robosuite projects the end-effector site (median < 1 px)
    // and between the rendered fingertips.
    ok(&["annotate", s(&data), "--method", "projection"]);
    let check = Command::new(common::venv_python())
        .arg(common::repo().join("scripts/sim/check_projection.py"))
        .args([&rec, &data])
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success(),
        "projection check failed: {report}\n{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(report.trim()).unwrap();
    assert!(report["frames"].as_u64().unwrap() > 50, "{report}");
    assert!(report["mask_frames"].as_u64().unwrap() > 10, "{report}");
    assert!(
        report["vs_fingertip_mask_px"]["median"].as_f64().unwrap() < 2.0,
        "{report}"
    );

    // The action interface of the closed loop: the can demonstrations, replayed open loop as
    // tracekit's actions (delta poses and next closures), still put the can in its bin.
    let replay = Command::new(&py)
        .arg(common::repo().join("scripts/sim/replay.py"))
        .arg(&rec)
        .output()
        .unwrap();
    let lines = String::from_utf8_lossy(&replay.stdout).into_owned();
    assert!(
        replay.status.success(),
        "replay.py failed: {lines}\n{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    let can: serde_json::Value = lines
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["task"] == "put the can in its bin")
        .unwrap();
    assert!(can["replayed"].as_u64().unwrap() >= 1, "{lines}");

    // Train a few steps on the shards and drive robosuite: the oracle (the scripted
    // demonstrator) succeeds, the policy's rollouts run to the end through the protocol.
    ok(&["split", s(&data), "--unseen", "1", "--val-episodes", "0"]);
    let shards = dir.path().join("shards");
    ok(&["export", s(&data), "--out", s(&shards)]);
    let run = dir.path().join("run");
    let text = ok(&[
        "train",
        s(&shards),
        "--variant",
        "ours",
        "--steps",
        "3",
        "--closed-loop",
        s(&rec),
        "--rollouts",
        "1",
        "--step-budget",
        "40",
        "--out",
        s(&run),
        "--json",
    ]);
    let summary: serde_json::Value = serde_json::from_str(&text).unwrap();
    let table = &summary["closed_loop"];
    assert_eq!(table["oracle"]["seen"], 1.0, "{table}");
    assert_eq!(table["oracle"]["unseen"], 1.0, "{table}");
    assert_eq!(table["ours"]["rollouts"], 1, "{table}");
    // Each rollout runs until success or the 40-step budget, through the pipe.
    let cl = &summary["closed_loop_run"];
    let steps = cl["env_steps"].as_u64().unwrap();
    assert!((2..=80).contains(&steps), "{cl}");
}
