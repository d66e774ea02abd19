//! The `annotations/` sidecar as the viewer needs it: per frame the gripper point with its
//! confidence and quality flags, per step the trace, per episode the flags of
//! `annotation.json`.
//!
//! Only the row groups that hold selected episodes are decoded (Parquet statistics on
//! `episode_index`), and only the columns shown.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow::array::{
    Array, ArrayRef, AsArray, BooleanArray, FixedSizeListArray, Float32Array, Int32Array,
    Int64Array, RecordBatch,
};
use arrow::datatypes::{DataType, Float32Type, Int32Type, Int64Type};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::statistics::Statistics;
use serde_json::Value;
use tracekit_schema::Camera;
use tracekit_schema::format::{
    CAMERA, CONFIDENCE, EPISODE_INDEX, FRAME_INDEX, METHOD, POINT_PX, POINTS_FILE, TRACE_FRAMES,
    TRACE_PX, TRACE_VALID, TRACES_FILE,
};

use crate::error::{Error, Result};

/// `annotations/annotation.json`, relative to the dataset.
pub const ANNOTATION_JSON: &str = "annotations/annotation.json";

/// The per-episode flags of `annotation.json` (counts of frames; 0 = not flagged).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeFlags {
    pub low_confidence: u64,
    pub jump: u64,
    pub outside: u64,
    pub filled: u64,
    /// Set when `annotation.json` says so explicitly (`"flagged": true`).
    pub flagged: bool,
}

impl EpisodeFlags {
    /// Whether annotation flagged the episode for a look: low confidence, jumps or points
    /// outside the image. Filled gaps alone are not a reason.
    pub fn is_flagged(&self) -> bool {
        self.flagged || self.low_confidence > 0 || self.jump > 0 || self.outside > 0
    }
}

/// What `annotation.json` says about the whole annotation run.
#[derive(Debug, Clone, Default)]
pub struct AnnotationInfo {
    pub method: Option<String>,
    /// Points per trace.
    pub k: Option<usize>,
    /// The camera the points refer to.
    pub camera: Option<String>,
    /// A camera the annotation method estimated (camera fit).
    pub fitted_camera: Option<Camera>,
    pub episodes: BTreeMap<i64, EpisodeFlags>,
}

impl AnnotationInfo {
    /// Episodes with [`EpisodeFlags::is_flagged`].
    pub fn flagged_episodes(&self) -> BTreeSet<i64> {
        self.episodes
            .iter()
            .filter(|(_, f)| f.is_flagged())
            .map(|(&e, _)| e)
            .collect()
    }
}

/// The gripper point of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePoint {
    /// Stored-image pixel (centres at integers); `None` when the gripper was not found.
    pub point_px: Option<[f32; 2]>,
    pub confidence: f32,
    pub method: String,
    /// Names of the quality flags set on this frame (every boolean column of
    /// `points.parquet`, e.g. `filled`).
    pub flags: Vec<String>,
}

/// The trace of one step: K points with their source frames and validity.
#[derive(Debug, Clone, PartialEq)]
pub struct StepTrace {
    pub points_px: Vec<[f32; 2]>,
    pub frames: Vec<i32>,
    pub valid: Vec<bool>,
}

/// Points and traces of one episode, keyed by frame index.
#[derive(Debug, Clone, Default)]
pub struct EpisodeAnnotations {
    pub points: BTreeMap<i64, FramePoint>,
    pub traces: BTreeMap<i64, StepTrace>,
}

/// The annotation sidecar of a dataset.
#[derive(Debug)]
pub struct Annotations {
    dir: PathBuf,
    info: AnnotationInfo,
}

impl Annotations {
    /// Opens `DATASET/annotations/`; `Ok(None)` when the dataset has not been annotated.
    pub fn open(dataset: &Path) -> Result<Option<Annotations>> {
        let points = dataset.join(POINTS_FILE);
        let traces = dataset.join(TRACES_FILE);
        let json = dataset.join(ANNOTATION_JSON);
        if !points.exists() && !traces.exists() && !json.exists() {
            return Ok(None);
        }
        let info = if json.exists() {
            let text = std::fs::read_to_string(&json).map_err(|e| Error::io(&json, e))?;
            let value: Value = serde_json::from_str(&text).map_err(|source| Error::Json {
                path: json.clone(),
                source,
            })?;
            parse_info(&json, &value)?
        } else {
            AnnotationInfo::default()
        };
        Ok(Some(Annotations {
            dir: dataset.to_path_buf(),
            info,
        }))
    }

    pub fn info(&self) -> &AnnotationInfo {
        &self.info
    }

    /// Points and traces of the given episodes (others are not decoded).
    pub fn load(&self, episodes: &BTreeSet<i64>) -> Result<BTreeMap<i64, EpisodeAnnotations>> {
        let mut out: BTreeMap<i64, EpisodeAnnotations> = episodes
            .iter()
            .map(|&e| (e, EpisodeAnnotations::default()))
            .collect();
        let points = self.dir.join(POINTS_FILE);
        if points.exists() {
            for batch in read_episodes(&points, episodes, None)? {
                add_points(&points, &batch, &mut out)?;
            }
        }
        let traces = self.dir.join(TRACES_FILE);
        if traces.exists() {
            let columns = [
                EPISODE_INDEX,
                FRAME_INDEX,
                TRACE_PX,
                TRACE_FRAMES,
                TRACE_VALID,
            ];
            for batch in read_episodes(&traces, episodes, Some(&columns))? {
                add_traces(&traces, &batch, &mut out)?;
            }
        }
        Ok(out)
    }
}

fn parse_info(path: &Path, value: &Value) -> Result<AnnotationInfo> {
    let bad = |message: String| Error::column(path, "annotation.json", message);
    let obj = value
        .as_object()
        .ok_or_else(|| bad("expected a JSON object".into()))?;
    let method = obj.get("method").and_then(|m| match m {
        Value::String(s) => Some(s.clone()),
        Value::Object(o) => o.get("name").and_then(Value::as_str).map(str::to_string),
        _ => None,
    });
    let k = ["k", "K", "points"]
        .iter()
        .find_map(|key| obj.get(*key).and_then(Value::as_u64))
        .map(|k| k as usize);
    let camera = obj.get("camera").and_then(|c| match c {
        Value::String(s) => Some(s.clone()),
        _ => None,
    });
    let fitted_camera = ["fitted_camera", "camera_fit", "fit"]
        .iter()
        .filter_map(|key| obj.get(*key))
        .find_map(|v| {
            serde_json::from_value::<Camera>(v.clone())
                .ok()
                .or_else(|| {
                    v.get("camera")
                        .and_then(|c| serde_json::from_value::<Camera>(c.clone()).ok())
                })
        });
    let mut episodes = BTreeMap::new();
    match obj.get("episodes") {
        None | Some(Value::Null) => {}
        Some(Value::Array(items)) => {
            for item in items {
                let index = ["episode_index", "episode"]
                    .iter()
                    .find_map(|key| item.get(*key).and_then(Value::as_i64))
                    .ok_or_else(|| bad("an entry of `episodes` has no `episode_index`".into()))?;
                episodes.insert(index, parse_flags(item));
            }
        }
        Some(Value::Object(map)) => {
            for (key, item) in map {
                let index: i64 = key
                    .trim_start_matches("episode_")
                    .parse()
                    .map_err(|_| bad(format!("`episodes` key {key:?} is not an episode index")))?;
                episodes.insert(index, parse_flags(item));
            }
        }
        Some(_) => return Err(bad("`episodes` must be a list or an object".into())),
    }
    Ok(AnnotationInfo {
        method,
        k,
        camera,
        fitted_camera,
        episodes,
    })
}

/// Flags may sit in the entry itself or under `flags`; each is a count or a boolean.
fn parse_flags(item: &Value) -> EpisodeFlags {
    let get = |name: &str| -> u64 {
        let direct = item.get(name);
        let nested = item.get("flags").and_then(|f| f.get(name));
        match direct.or(nested) {
            Some(Value::Bool(b)) => u64::from(*b),
            Some(Value::Number(n)) => n.as_u64().unwrap_or(0),
            Some(Value::Array(a)) => a.len() as u64,
            _ => 0,
        }
    };
    let flagged = item
        .get("flagged")
        .and_then(Value::as_bool)
        .unwrap_or(false);
    EpisodeFlags {
        low_confidence: get("low_confidence"),
        jump: get("jump").max(get("jumps")),
        outside: get("outside"),
        filled: get("filled"),
        flagged,
    }
}

/// Batches of the row groups of `path` that may hold one of `episodes`.
fn read_episodes(
    path: &Path,
    episodes: &BTreeSet<i64>,
    columns: Option<&[&str]>,
) -> Result<Vec<RecordBatch>> {
    let parquet_err = |source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(parquet_err)?;
    let schema = builder.schema().clone();
    let episode_col = schema
        .index_of(EPISODE_INDEX)
        .map_err(|_| Error::column(path, EPISODE_INDEX, "missing"))?;
    let (Some(&lo), Some(&hi)) = (episodes.first(), episodes.last()) else {
        return Ok(Vec::new());
    };
    let row_groups: Vec<usize> = builder
        .metadata()
        .row_groups()
        .iter()
        .enumerate()
        .filter(|(_, rg)| match rg.column(episode_col).statistics() {
            Some(Statistics::Int64(s)) => match (s.min_opt(), s.max_opt()) {
                (Some(&min), Some(&max)) => {
                    max >= lo && min <= hi && episodes.range(min..=max).next().is_some()
                }
                _ => true,
            },
            _ => true,
        })
        .map(|(i, _)| i)
        .collect();
    let mut builder = builder.with_row_groups(row_groups);
    if let Some(columns) = columns {
        let mut indices = Vec::new();
        for column in columns {
            let i = schema
                .index_of(column)
                .map_err(|_| Error::column(path, *column, "missing"))?;
            indices.push(i);
        }
        let mask = ProjectionMask::roots(builder.parquet_schema(), indices);
        builder = builder.with_projection(mask);
    }
    let reader = builder.build().map_err(parquet_err)?;
    let mut out = Vec::new();
    for batch in reader {
        let batch = batch.map_err(|e| Error::column(path, "-", e.to_string()))?;
        out.push(batch);
    }
    Ok(out)
}

fn column<'a>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| Error::column(path, name, "missing"))
}

fn int64<'a>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a Int64Array> {
    column(path, batch, name)?
        .as_primitive_opt::<Int64Type>()
        .ok_or_else(|| Error::column(path, name, "expected int64"))
}

fn fixed_list<'a>(
    path: &Path,
    batch: &'a RecordBatch,
    name: &str,
) -> Result<&'a FixedSizeListArray> {
    column(path, batch, name)?
        .as_fixed_size_list_opt()
        .ok_or_else(|| Error::column(path, name, "expected a fixed-size list"))
}

fn f32_values<'a>(
    path: &Path,
    list: &'a FixedSizeListArray,
    name: &str,
) -> Result<&'a Float32Array> {
    list.values()
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| Error::column(path, name, "expected float32 items"))
}

fn add_points(
    path: &Path,
    batch: &RecordBatch,
    out: &mut BTreeMap<i64, EpisodeAnnotations>,
) -> Result<()> {
    let episode = int64(path, batch, EPISODE_INDEX)?;
    let frame = int64(path, batch, FRAME_INDEX)?;
    let point = fixed_list(path, batch, POINT_PX)?;
    if point.value_length() != 2 {
        return Err(Error::column(path, POINT_PX, "expected 2 values per row"));
    }
    let xy = f32_values(path, point, POINT_PX)?;
    let confidence = column(path, batch, CONFIDENCE)?
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| Error::column(path, CONFIDENCE, "expected float32"))?;
    let method = column(path, batch, METHOD)?;
    let method = method.as_string_opt::<i32>();
    let camera = batch.column_by_name(CAMERA);
    let flag_columns: Vec<(&str, &BooleanArray)> = batch
        .schema_ref()
        .fields()
        .iter()
        .zip(batch.columns())
        .filter(|(f, _)| f.data_type() == &DataType::Boolean)
        .filter_map(|(f, c)| c.as_boolean_opt().map(|b| (f.name().as_str(), b)))
        .collect();
    let _ = camera;
    for row in 0..batch.num_rows() {
        let Some(entry) = out.get_mut(&episode.value(row)) else {
            continue;
        };
        let point_px = if point.is_null(row) {
            None
        } else {
            let (x, y) = (xy.value(2 * row), xy.value(2 * row + 1));
            (x.is_finite() && y.is_finite()).then_some([x, y])
        };
        let flags = flag_columns
            .iter()
            .filter(|(_, c)| c.is_valid(row) && c.value(row))
            .map(|(name, _)| (*name).to_string())
            .collect();
        entry.points.insert(
            frame.value(row),
            FramePoint {
                point_px,
                confidence: confidence.value(row),
                method: method.map(|m| m.value(row).to_string()).unwrap_or_default(),
                flags,
            },
        );
    }
    Ok(())
}

fn add_traces(
    path: &Path,
    batch: &RecordBatch,
    out: &mut BTreeMap<i64, EpisodeAnnotations>,
) -> Result<()> {
    let episode = int64(path, batch, EPISODE_INDEX)?;
    let frame = int64(path, batch, FRAME_INDEX)?;
    let px = fixed_list(path, batch, TRACE_PX)?;
    let frames = fixed_list(path, batch, TRACE_FRAMES)?;
    let valid = fixed_list(path, batch, TRACE_VALID)?;
    let k = frames.value_length() as usize;
    if px.value_length() as usize != 2 * k || valid.value_length() as usize != k {
        return Err(Error::column(
            path,
            TRACE_PX,
            format!(
                "{} has {} values, {} {}, {} {}: expected 2K, K, K",
                TRACE_PX,
                px.value_length(),
                TRACE_FRAMES,
                k,
                TRACE_VALID,
                valid.value_length()
            ),
        ));
    }
    let px_values = f32_values(path, px, TRACE_PX)?;
    let frame_values: &Int32Array = frames
        .values()
        .as_primitive_opt::<Int32Type>()
        .ok_or_else(|| Error::column(path, TRACE_FRAMES, "expected int32 items"))?;
    let valid_values = valid
        .values()
        .as_boolean_opt()
        .ok_or_else(|| Error::column(path, TRACE_VALID, "expected boolean items"))?;
    for row in 0..batch.num_rows() {
        let Some(entry) = out.get_mut(&episode.value(row)) else {
            continue;
        };
        let base = row * k;
        let points_px = (0..k)
            .map(|i| {
                [
                    px_values.value(2 * (base + i)),
                    px_values.value(2 * (base + i) + 1),
                ]
            })
            .collect();
        let trace = StepTrace {
            points_px,
            frames: (0..k).map(|i| frame_values.value(base + i)).collect(),
            valid: (0..k).map(|i| valid_values.value(base + i)).collect(),
        };
        entry.traces.insert(frame.value(row), trace);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_from_list_or_map() {
        let list = serde_json::json!({
            "method": "projection", "k": 5, "camera": "third_view",
            "episodes": [
                {"episode_index": 0, "low_confidence": 0, "jump": 0, "outside": 0, "filled": 3},
                {"episode_index": 1, "flags": {"jump": 2}},
                {"episode_index": 2, "outside": true}
            ]
        });
        let info = parse_info(Path::new("a.json"), &list).unwrap();
        assert_eq!(info.k, Some(5));
        assert_eq!(info.method.as_deref(), Some("projection"));
        assert_eq!(info.episodes[&0].filled, 3);
        assert_eq!(info.flagged_episodes(), [1, 2].into());
        let map = serde_json::json!({"episodes": {"7": {"low_confidence": 4}, "8": {}}});
        let info = parse_info(Path::new("a.json"), &map).unwrap();
        assert_eq!(info.flagged_episodes(), [7].into());
        let bad = serde_json::json!({"episodes": [{"jump": 1}]});
        assert!(parse_info(Path::new("a.json"), &bad).is_err());
    }
}
