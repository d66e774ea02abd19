//! Tests: the crate layers of ARCHITECTURE.md hold (which workspace crate may depend on which).

use std::collections::BTreeMap;

use crate::common;

/// The workspace crates each crate may depend on (normal and build dependencies).
fn allowed() -> BTreeMap<&'static str, &'static [&'static str]> {
    BTreeMap::from([
        ("tracekit-schema", &[][..]),
        ("tracekit-convert", &["tracekit-schema"][..]),
        ("tracekit-annotate", &["tracekit-schema"][..]),
        ("tracekit-viewer", &["tracekit-schema"][..]),
        ("tracekit-trainer", &["tracekit-schema"][..]),
        ("tracekit-pointer", &["tracekit-schema"][..]),
        ("tracekit-export", &["tracekit-schema"][..]),
        (
            "tracekit-synth",
            &["tracekit-schema", "tracekit-convert"][..],
        ),
    ])
}

/// The workspace crates each crate's tests may use beyond its layer (dev-dependencies only,
/// so the crate itself never links them): the trainer's fixtures are written by the real
/// shard writer, which is a crate beside it.
fn allowed_in_tests(name: &str) -> &'static [&'static str] {
    match name {
        "tracekit-trainer" => &["tracekit-export"],
        _ => &[],
    }
}

fn workspace_deps(manifest: &toml::Table) -> Vec<String> {
    deps_in(
        manifest,
        &["dependencies", "build-dependencies", "dev-dependencies"],
    )
}

fn deps_in(manifest: &toml::Table, sections: &[&str]) -> Vec<String> {
    let mut out = Vec::new();
    for section in sections {
        if let Some(deps) = manifest.get(*section).and_then(|d| d.as_table()) {
            out.extend(deps.keys().filter(|k| k.starts_with("tracekit")).cloned());
        }
    }
    out
}

#[test]
fn crates_depend_only_on_the_layers_below() {
    let root = common::repo();
    let workspace: toml::Table =
        toml::from_str(&std::fs::read_to_string(root.join("Cargo.toml")).unwrap()).unwrap();
    let members = workspace["workspace"]["members"].as_array().unwrap();
    let allowed = allowed();
    let mut seen = Vec::new();
    for m in members {
        let dir = root.join(m.as_str().unwrap());
        let manifest: toml::Table =
            toml::from_str(&std::fs::read_to_string(dir.join("Cargo.toml")).unwrap()).unwrap();
        let name = manifest["package"]["name"].as_str().unwrap().to_string();
        let ok = allowed
            .get(name.as_str())
            .unwrap_or_else(|| panic!("{name} is not in the layer table of ARCHITECTURE.md"));
        for dep in deps_in(&manifest, &["dependencies", "build-dependencies"]) {
            assert!(
                ok.contains(&dep.as_str()),
                "{name} depends on {dep}, which its layer forbids (ARCHITECTURE.md)"
            );
        }
        for dep in deps_in(&manifest, &["dev-dependencies"]) {
            assert!(
                ok.contains(&dep.as_str()) || allowed_in_tests(&name).contains(&dep.as_str()),
                "{name}'s tests depend on {dep}, which its layer forbids (ARCHITECTURE.md)"
            );
        }
        seen.push(name);
    }
    seen.sort();
    let mut want: Vec<_> = allowed.keys().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(seen, want, "every layer crate is a workspace member");
}

#[test]
fn the_layer_rule_rejects_a_forbidden_dependency() {
    let manifest: toml::Table = toml::from_str(
        "[package]\nname = \"tracekit-viewer\"\n[dependencies]\ntracekit-annotate.workspace = true\n",
    )
    .unwrap();
    let deps = workspace_deps(&manifest);
    assert_eq!(deps, ["tracekit-annotate"]);
    assert!(!allowed()["tracekit-viewer"].contains(&"tracekit-annotate"));
    // A test-only exception is not a dependency of the crate itself.
    assert!(!allowed()["tracekit-trainer"].contains(&"tracekit-export"));
    assert!(!allowed_in_tests("tracekit-viewer").contains(&"tracekit-export"));
}

#[test]
fn heavy_dependencies_stay_in_one_crate_each() {
    let root = common::repo();
    // The tensor library has two owners: the policy trainer and the pointer trainer, which
    // learn different things from different stages' outputs and share nothing else.
    let owners: [(&str, &[&str]); 5] = [
        ("rerun", &["viewer"]),
        ("ort", &["annotate"]),
        ("pyo3", &["convert"]),
        ("mcap", &["convert"]),
        ("candle-core", &["trainer", "pointer"]),
    ];
    for (dep, owner) in owners {
        for member in [
            "schema", "convert", "annotate", "viewer", "trainer", "synth", "pointer", "export",
        ] {
            let manifest: toml::Table = toml::from_str(
                &std::fs::read_to_string(root.join(member).join("Cargo.toml")).unwrap(),
            )
            .unwrap();
            let has = manifest
                .get("dependencies")
                .and_then(|d| d.as_table())
                .is_some_and(|d| d.contains_key(dep));
            assert_eq!(
                has,
                owner.contains(&member),
                "{dep} belongs in {owner:?} only (found in {member}: {has})"
            );
        }
    }
}
