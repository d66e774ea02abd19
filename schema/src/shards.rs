//! Task splits (`splits.json`), training-shard manifests (`manifest.json`) and feature statistics (`stats.json`).
