//! The `annotations/` sidecar: gripper points and traces (I/O of `points.parquet` and `traces.parquet`).
