//! Tests: trainer. `tracekit train` on shards exported from synthetic recordings through the
//! whole pipeline (synth -> convert -> annotate -> split -> export), and its errors on bad
//! shard directories.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::common;

fn ok(args: &[&str]) -> String {
    let out = common::run(args);
    assert!(
        out.status.success(),
        "tracekit {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// One small exported dataset shared by the tests of this module: 4 tasks of 4 episodes,
/// one task unseen, one held-out episode per seen task.
fn shards() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, shards) = DIR.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let p = |s: &str| root.join(s).to_string_lossy().into_owned();
        ok(&[
            "synth",
            "--out",
            &p("rec"),
            "--episodes",
            "16",
            "--tasks",
            "4",
            "--seed",
            "5",
            "--size",
            "160x120",
        ]);
        ok(&["convert", &p("rec"), "--out", &p("ds")]);
        ok(&["annotate", &p("ds")]);
        ok(&[
            "split",
            &p("ds"),
            "--unseen",
            "1",
            "--val-episodes",
            "1",
            "--seed",
            "1",
        ]);
        ok(&["export", &p("ds"), "--out", &p("shards")]);
        let shards = root.join("shards");
        (tmp, shards)
    });
    shards
}

#[test]
fn check_passes_on_a_synthetic_export_and_writes_metrics_checkpoint_summary() {
    let shards = shards();
    let out = shards.parent().unwrap().join("run-ours");
    let stdout = ok(&[
        "train",
        shards.to_str().unwrap(),
        "--check",
        "--json",
        "--steps",
        "200",
        "--out",
        out.to_str().unwrap(),
    ]);
    let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(summary["passed"], true, "{stdout}");
    assert_eq!(summary["checked"], true);
    let model = &summary["models"][0];
    assert_eq!(model["trained_as"], "ours");
    let checks = &model["checks"];
    let train = &checks["train_loss"];
    assert!(
        train["model_action_l1"].as_f64().unwrap()
            < 0.5 * train["mean_predictor_action_l1"].as_f64().unwrap()
    );
    let held = &checks["held_out"]["errors"];
    assert!(held["action_l1"].as_f64().unwrap() < held["mean_action_l1"].as_f64().unwrap());
    assert_eq!(checks["held_out"]["source"], "manifest");
    let right = &checks["in_context"]["right_prompt"];
    let wrong = &checks["in_context"]["wrong_prompt"];
    assert!(right["sequences"].as_u64().unwrap() > 0);
    assert!(right["action_l1"].as_f64().unwrap() < wrong["action_l1"].as_f64().unwrap());
    assert!(right["trace_l1"].as_f64().unwrap() < wrong["trace_l1"].as_f64().unwrap());
    // Both inference modes of the trained model are reported, with traces in pixels.
    for v in ["ours", "ours-dropout"] {
        let e = &summary["comparison"][v];
        assert!(e["action_l1"].as_f64().unwrap() > 0.0, "{v}: {e}");
        assert!(e["trace_l1_px"].as_f64().is_some(), "{v}: {e}");
    }
    let metrics = std::fs::read_to_string(out.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 200);
    let last: serde_json::Value = serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
    assert_eq!(last["step"], 200);
    assert!(last["steps_per_sec"].as_f64().unwrap() > 0.0);
    // The checkpoint is a safetensors file another reader opens: header with our metadata.
    let ckpt = std::fs::read(out.join("model.safetensors")).unwrap();
    let header_len = u64::from_le_bytes(ckpt[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&ckpt[8..8 + header_len]).unwrap();
    assert_eq!(header["__metadata__"]["variant"], "ours");
    assert!(header["head.action.weight"]["shape"].as_array().unwrap()[0] == 16 * 7);
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(on_disk["passed"], true);
}

#[test]
fn variant_all_with_closed_loop_writes_the_five_rows_and_the_oracle() {
    let shards = shards();
    let root = shards.parent().unwrap();
    let out = root.join("run-closed-loop");
    let args = |json: bool| {
        let mut a = vec![
            "train".to_string(),
            shards.to_string_lossy().into_owned(),
            "--variant".into(),
            "all".into(),
            "--steps".into(),
            "20".into(),
            "--closed-loop".into(),
            root.join("rec").to_string_lossy().into_owned(),
            "--rollouts".into(),
            "2".into(),
            "--out".into(),
            out.to_string_lossy().into_owned(),
        ];
        if json {
            a.push("--json".into());
        }
        a
    };
    let a = args(false);
    let stdout = ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    for row in ["oracle", "icrt", "to", "to-dropout", "ours", "ours-dropout"] {
        assert!(
            stdout.lines().any(|l| l.starts_with(&format!("{row} "))),
            "no table row {row}:\n{stdout}"
        );
    }
    assert!(stdout.contains("steps/s"), "{stdout}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let table = summary["closed_loop"].as_object().unwrap();
    assert_eq!(table.len(), 6, "{table:?}");
    for (row, r) in table {
        assert_eq!(r["rollouts"], 2, "{row}");
        for split in ["seen", "unseen"] {
            let rate = r[split].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&rate), "{row} {split}");
            let i = &r[format!("{split}_interval")];
            assert!(i[0].as_f64().unwrap() <= rate && rate <= i[1].as_f64().unwrap());
        }
    }
    // The rows written as they finished are the table's.
    let partial: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("closed_loop.json")).unwrap())
            .unwrap();
    assert_eq!(&partial, &summary["closed_loop"]);
    // The demonstrations' own plans solve the environment's scenes.
    assert_eq!(table["oracle"]["seen"], 1.0, "{table:?}");
    assert_eq!(table["oracle"]["unseen"], 1.0, "{table:?}");
    let run = &summary["closed_loop_run"];
    assert!(run["env_steps"].as_u64().unwrap() >= 5 * 4);
    assert!(run["policy_steps"].as_u64().unwrap() > 0);
    // Recordings without scenes.json are refused, naming the file.
    let mut bad = args(true);
    bad[7] = root.join("ds").to_string_lossy().into_owned();
    let res = common::run(&bad.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert!(err.contains("scenes.json"), "{err}");
}

#[test]
fn icrt_has_no_trace_error_and_to_has_one() {
    let shards = shards();
    for (variant, has_trace) in [("icrt", false), ("to", true)] {
        let out = shards.parent().unwrap().join(format!("run-{variant}"));
        let stdout = ok(&[
            "train",
            shards.to_str().unwrap(),
            "--variant",
            variant,
            "--steps",
            "30",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ]);
        let summary: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let e = &summary["comparison"][variant];
        assert_eq!(e["trace_l1"].is_f64(), has_trace, "{variant}: {e}");
        assert_eq!(summary["checked"], false);
        assert!(out.join("model.safetensors").is_file());
    }
}

#[test]
fn bad_shard_directories_fail_naming_the_file() {
    let shards = shards();
    let tmp = tempfile::tempdir().unwrap();
    // A copy with a truncated shard file.
    let bad = tmp.path().join("bad");
    copy_dir(shards, &bad);
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bad.join("manifest.json")).unwrap()).unwrap();
    let file = manifest["shards"][0]["file"].as_str().unwrap().to_string();
    let bytes = std::fs::read(bad.join(&file)).unwrap();
    std::fs::write(bad.join(&file), &bytes[..bytes.len() / 2]).unwrap();
    let out = common::run(&[
        "train",
        bad.to_str().unwrap(),
        "--steps",
        "5",
        "--out",
        tmp.path().join("o").to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&file), "{err}");
    assert!(
        !tmp.path().join("o/summary.json").exists(),
        "no partial output"
    );
    // Shards exported without traces: the command says what to do about it.
    let no_traces = tmp.path().join("no_traces");
    copy_dir(shards, &no_traces);
    let mut m = manifest.clone();
    m["k"] = 0.into();
    std::fs::write(no_traces.join("manifest.json"), m.to_string()).unwrap();
    let out = common::run(&["train", no_traces.to_str().unwrap(), "--steps", "5"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("exported without traces (k = 0); annotate the dataset and export again"),
        "{err}"
    );
    // No manifest at all.
    let out = common::run(&["train", tmp.path().to_str().unwrap(), "--steps", "5"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("manifest.json"));
    // An unknown variant.
    let out = common::run(&["train", shards.to_str().unwrap(), "--variant", "bogus"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown variant"));
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            if entry.file_name() != "runs" {
                copy_dir(&entry.path(), &target);
            }
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}
