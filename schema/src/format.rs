//! Dataset format version 1: file names, column names and the Arrow schemas of every table,
//! as docs/format.md specifies them. Each field carries metadata (`unit`, `frame`,
//! `description`) so that a reader without tracekit knows what the numbers mean.

use std::collections::HashMap;
use std::sync::Arc;

use arrow::datatypes::{DataType, Field, Fields, Schema, SchemaRef};

/// `dataset.json`'s `format` value.
pub const FORMAT_NAME: &str = "tracekit-dataset";
/// The dataset format version this crate reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// The dataset description (format, fps, cameras, names, provenance).
pub const DATASET_JSON: &str = "dataset.json";
/// The task table.
pub const TASKS_FILE: &str = "tasks.parquet";
/// The episode table.
pub const EPISODES_FILE: &str = "episodes.parquet";
/// The folder of step part files.
pub const STEPS_DIR: &str = "steps";
/// The annotation sidecar folder.
pub const ANNOTATIONS_DIR: &str = "annotations";
/// Gripper points, one row per frame (relative to the dataset).
pub const POINTS_FILE: &str = "annotations/points.parquet";
/// Traces, one row per step (relative to the dataset).
pub const TRACES_FILE: &str = "annotations/traces.parquet";
/// Task subsets, seen and unseen tasks.
pub const SPLITS_JSON: &str = "splits.json";

/// The name of step part `n`: `steps/part-NNNNN.parquet`.
pub fn part_file(n: usize) -> String {
    format!("{STEPS_DIR}/part-{n:05}.parquet")
}

/// ee position xyz (m), orientation quaternion xyzw, gripper (0 open .. 1 closed).
pub const STATE_DIM: usize = 8;
/// delta position xyz (m), delta rotation axis-angle (rad), gripper command.
pub const ACTION_DIM: usize = 7;
/// Rows a Parquet writer of images takes at a time, and so the rows of an image data page at
/// most (`WriterProperties::set_write_batch_size`): 32 rig frames (640x480 JPEG, 30-60 KB) make
/// a page of one or two megabytes. With the writer's default of 1024 rows, a row group's whole
/// image column became one page, whose buffers (tens of megabytes) were mapped fresh and
/// faulted in for every row group.
pub const IMAGE_ROWS_PER_PAGE: usize = 32;
/// Trace points per step unless `--points` says otherwise.
pub const DEFAULT_TRACE_POINTS: usize = 5;

/// Column names of the tables (docs/format.md gives each one's type, unit and frame).
///
/// Episode index (int64), in every table but `tasks.parquet`.
pub const EPISODE_INDEX: &str = "episode_index";
/// Step index within its episode (int64, from 0).
pub const FRAME_INDEX: &str = "frame_index";
/// Seconds from the episode's first step (float64).
pub const TIMESTAMP: &str = "timestamp";
/// The step's time on the recording clock, nanoseconds (int64).
pub const TIME_NS: &str = "time_ns";
/// The robot state (fixed-size list of [`STATE_DIM`] float32).
pub const STATE: &str = "observation.state";
/// The action (fixed-size list of [`ACTION_DIM`] float32).
pub const ACTION: &str = "action";
/// Task index (int64), into `tasks.parquet`.
pub const TASK_INDEX: &str = "task_index";
/// Global step index over the whole dataset (int64).
pub const INDEX: &str = "index";
/// Optional joint positions (fixed-size list of float32).
pub const JOINTS: &str = "observation.joints";
/// Prefix of the image columns: `observation.images.<camera>`.
pub const IMAGE_PREFIX: &str = "observation.images.";
/// Field of an image column: the encoded bytes (binary).
pub const IMAGE_BYTES: &str = "bytes";
/// Field of an image column: the source path (string, may be null).
pub const IMAGE_PATH: &str = "path";

/// The task's language label (string).
pub const TASK: &str = "task";
/// The task's group, e.g. the scene (string, empty when unknown).
pub const GROUP: &str = "group";
/// Steps of the episode (int64).
pub const LENGTH: &str = "length";
/// Whether the demonstration succeeded (bool).
pub const SUCCESS: &str = "success";
/// The recording an episode came from (string).
pub const SOURCE: &str = "source";
/// The episode's first step on the recording clock, nanoseconds (int64).
pub const START_TIME_NS: &str = "start_time_ns";
/// The part file holding the episode's steps, relative to the dataset (string).
pub const STEPS_FILE: &str = "steps_file";

/// The camera a point refers to (string).
pub const CAMERA: &str = "camera";
/// A gripper pixel in the stored image (fixed-size list of 2 float32, null when unknown).
pub const POINT_PX: &str = "point_px";
/// Confidence of a point, 0..1 (float32).
pub const CONFIDENCE: &str = "confidence";
/// The method that found a point (string).
pub const METHOD: &str = "method";
/// Whether a point was filled in from its neighbours (bool).
pub const FILLED: &str = "filled";
/// A trace's points in stored-image pixels (fixed-size list of 2K float32).
pub const TRACE_PX: &str = "trace_px";
/// A trace's points divided by image width and height (fixed-size list of 2K float32).
pub const TRACE_NORM: &str = "trace_norm";
/// The frames a trace's points come from (fixed-size list of K int32).
pub const TRACE_FRAMES: &str = "trace_frames";
/// Whether each trace point's pixel is known (fixed-size list of K bool).
pub const TRACE_VALID: &str = "trace_valid";

/// What follows the input's name in the `source` of an episode salvaged from a truncated
/// recording (docs/format.md).
pub const TRUNCATED_NOTE: &str = " (truncated at ";

/// An episode's `source` without the converter's notes: the input it came from (with its
/// `#demo_N` part, if any). Resume and merge both key episodes by it.
pub fn source_key(source: &str) -> &str {
    source.find(TRUNCATED_NOTE).map_or(source, |i| &source[..i])
}

/// The names of the input an episode's `source` may come from, longest first: its
/// [`source_key`], then that key up to each `#` (a demo of an HDF5 file is the file's name,
/// `#`, the demo; a file's own name may hold `#` too).
pub fn input_names(source: &str) -> impl Iterator<Item = &str> {
    let key = source_key(source);
    std::iter::once(key).chain(
        key.char_indices()
            .rev()
            .filter(|&(_, c)| c == '#')
            .map(move |(at, _)| &key[..at]),
    )
}

/// The step column holding a camera's encoded images: `observation.images.<camera>`.
pub fn image_column(camera: &str) -> String {
    format!("{IMAGE_PREFIX}{camera}")
}

fn meta(unit: &str, frame: &str, description: &str) -> HashMap<String, String> {
    let mut m = HashMap::new();
    if !unit.is_empty() {
        m.insert("unit".to_string(), unit.to_string());
    }
    if !frame.is_empty() {
        m.insert("frame".to_string(), frame.to_string());
    }
    m.insert("description".to_string(), description.to_string());
    m
}

fn field(name: &str, data_type: DataType, nullable: bool, md: HashMap<String, String>) -> Field {
    Field::new(name, data_type, nullable).with_metadata(md)
}

/// `FixedSizeList<item, n>` with non-null items.
pub fn fixed_list(item: DataType, n: usize) -> DataType {
    DataType::FixedSizeList(Arc::new(Field::new("item", item, false)), n as i32)
}

/// The struct an image column holds, as Hugging Face `datasets` stores images.
pub fn image_struct() -> DataType {
    DataType::Struct(Fields::from(vec![
        Field::new(IMAGE_BYTES, DataType::Binary, true),
        Field::new(IMAGE_PATH, DataType::Utf8, true),
    ]))
}

/// The `huggingface` schema metadata Hugging Face `datasets` reads feature types from:
/// image structs as `Image` (so `load_dataset("parquet", ...)` decodes them), fixed-size
/// lists as `List` with their length, primitives as `Value`.
pub fn huggingface_metadata(schema: &Schema) -> String {
    fn value(dt: &DataType) -> Option<serde_json::Value> {
        let dtype = match dt {
            DataType::Int64 => "int64",
            DataType::Int32 => "int32",
            DataType::Float64 => "float64",
            DataType::Float32 => "float32",
            DataType::Boolean => "bool",
            DataType::Utf8 => "string",
            _ => return None,
        };
        Some(serde_json::json!({"dtype": dtype, "_type": "Value"}))
    }
    let features: serde_json::Map<String, serde_json::Value> = schema
        .fields()
        .iter()
        .filter_map(|f| {
            let feature = match f.data_type() {
                dt if *dt == image_struct() => serde_json::json!({"_type": "Image"}),
                DataType::FixedSizeList(item, n) => serde_json::json!({
                    "feature": value(item.data_type())?, "length": n, "_type": "List"
                }),
                dt => value(dt)?,
            };
            Some((f.name().clone(), feature))
        })
        .collect();
    serde_json::json!({"info": {"features": features}}).to_string()
}

/// Columns of `steps/part-NNNNN.parquet`, one row per step, sorted by
/// (episode_index, frame_index).
pub fn steps_schema(cameras: &[String], joints: Option<usize>) -> SchemaRef {
    let mut fields = vec![
        field(
            EPISODE_INDEX,
            DataType::Int64,
            false,
            meta("", "", "episode this step belongs to"),
        ),
        field(
            FRAME_INDEX,
            DataType::Int64,
            false,
            meta("", "", "step number within the episode, 0..T-1"),
        ),
        field(
            TIMESTAMP,
            DataType::Float64,
            false,
            meta("s", "", "time since the episode's first step"),
        ),
        field(
            TIME_NS,
            DataType::Int64,
            false,
            meta(
                "ns",
                "recording clock",
                "time of the third-view frame on the recording clock",
            ),
        ),
    ];
    for camera in cameras {
        fields.push(field(
            &image_column(camera),
            image_struct(),
            // Nullable as Hugging Face `datasets` declares `Image` columns, which it only
            // decodes when the file's field matches its own (every row has an image).
            true,
            meta(
                "",
                camera,
                "encoded image (JPEG or PNG bytes) of this camera at the step",
            ),
        ));
    }
    fields.push(field(
        STATE,
        fixed_list(DataType::Float32, STATE_DIM),
        false,
        meta(
            "m, quaternion xyzw, 0 open..1 closed",
            "base",
            "absolute end-effector pose and gripper state",
        ),
    ));
    fields.push(field(
        ACTION,
        fixed_list(DataType::Float32, ACTION_DIM),
        false,
        meta(
            "m, rad (axis-angle), 0 open..1 closed",
            "base",
            "delta to the next step's pose and the gripper command",
        ),
    ));
    fields.push(field(
        TASK_INDEX,
        DataType::Int64,
        false,
        meta("", "", "index into tasks.parquet"),
    ));
    fields.push(field(
        INDEX,
        DataType::Int64,
        false,
        meta("", "", "global step index over the dataset"),
    ));
    if let Some(n) = joints {
        fields.push(field(
            JOINTS,
            fixed_list(DataType::Float32, n),
            false,
            meta("rad or m", "", "joint positions"),
        ));
    }
    Arc::new(Schema::new(fields))
}

/// Columns of `episodes.parquet`.
pub fn episodes_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        field(
            EPISODE_INDEX,
            DataType::Int64,
            false,
            meta("", "", "episode number, 0.."),
        ),
        field(
            TASK_INDEX,
            DataType::Int64,
            false,
            meta("", "", "index into tasks.parquet"),
        ),
        field(
            LENGTH,
            DataType::Int64,
            false,
            meta("steps", "", "number of steps"),
        ),
        field(
            SUCCESS,
            DataType::Boolean,
            false,
            meta("", "", "whether the demonstration succeeded"),
        ),
        field(
            SOURCE,
            DataType::Utf8,
            false,
            meta("", "", "the recording this episode came from"),
        ),
        field(
            START_TIME_NS,
            DataType::Int64,
            false,
            meta("ns", "recording clock", "time of the first step"),
        ),
        field(
            STEPS_FILE,
            DataType::Utf8,
            false,
            meta("", "", "the part file holding the steps"),
        ),
    ]))
}

/// Columns of `tasks.parquet`.
pub fn tasks_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        field(
            TASK_INDEX,
            DataType::Int64,
            false,
            meta("", "", "task number, 0.."),
        ),
        field(
            TASK,
            DataType::Utf8,
            false,
            meta("", "", "the language label"),
        ),
        field(
            GROUP,
            DataType::Utf8,
            false,
            meta("", "", "task group, e.g. the scene (kitchen)"),
        ),
    ]))
}

/// Columns of `annotations/points.parquet`: the gripper pixel of every third-view frame.
pub fn points_schema() -> SchemaRef {
    Arc::new(Schema::new(vec![
        field(
            EPISODE_INDEX,
            DataType::Int64,
            false,
            meta("", "", "episode"),
        ),
        field(
            FRAME_INDEX,
            DataType::Int64,
            false,
            meta("", "", "step of the episode"),
        ),
        field(
            CAMERA,
            DataType::Utf8,
            false,
            meta("", "", "camera the pixel refers to"),
        ),
        field(
            POINT_PX,
            fixed_list(DataType::Float32, 2),
            true,
            meta(
                "px",
                "stored image",
                "gripper pixel x, y; null when unknown",
            ),
        ),
        field(CONFIDENCE, DataType::Float32, false, meta("", "", "0..1")),
        field(
            METHOD,
            DataType::Utf8,
            false,
            meta("", "", "how the pixel was found"),
        ),
        field(
            FILLED,
            DataType::Boolean,
            false,
            meta("", "", "interpolated over a short gap"),
        ),
    ]))
}

/// Columns of `annotations/traces.parquet` for K points per step.
pub fn traces_schema(k: usize) -> SchemaRef {
    Arc::new(Schema::new(vec![
        field(
            EPISODE_INDEX,
            DataType::Int64,
            false,
            meta("", "", "episode"),
        ),
        field(
            FRAME_INDEX,
            DataType::Int64,
            false,
            meta("", "", "step of the episode"),
        ),
        field(
            TRACE_PX,
            fixed_list(DataType::Float32, 2 * k),
            false,
            meta("px", "stored image", "x0, y0, .. x(K-1), y(K-1)"),
        ),
        field(
            TRACE_NORM,
            fixed_list(DataType::Float32, 2 * k),
            false,
            meta(
                "1",
                "stored image",
                "trace_px divided by image width and height",
            ),
        ),
        field(
            TRACE_FRAMES,
            fixed_list(DataType::Int32, k),
            false,
            meta("", "", "frame of each point: t + floor(k (T-1-t) / (K-1))"),
        ),
        field(
            TRACE_VALID,
            fixed_list(DataType::Boolean, k),
            false,
            meta("", "", "whether each point's gripper pixel is known"),
        ),
    ]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_columns_in_order() {
        let s = steps_schema(&["third_view".into(), "wrist".into()], None);
        let names: Vec<_> = s.fields().iter().map(|f| f.name().as_str()).collect();
        assert_eq!(
            names,
            [
                "episode_index",
                "frame_index",
                "timestamp",
                "time_ns",
                "observation.images.third_view",
                "observation.images.wrist",
                "observation.state",
                "action",
                "task_index",
                "index"
            ]
        );
        assert_eq!(
            s.field_with_name(STATE).unwrap().metadata()["frame"],
            "base"
        );
    }

    #[test]
    fn trace_widths_follow_k() {
        let s = traces_schema(7);
        assert_eq!(
            s.field_with_name(TRACE_PX).unwrap().data_type(),
            &fixed_list(DataType::Float32, 14)
        );
        assert_eq!(
            s.field_with_name(TRACE_VALID).unwrap().data_type(),
            &fixed_list(DataType::Boolean, 7)
        );
    }
}
