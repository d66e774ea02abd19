//! `ground_truth.parquet`: one row per third-view frame with the tool point's exact pixel.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array,
    RecordBatch, StringArray,
};
use arrow::buffer::NullBuffer;
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;

use crate::episode::FrameTruth;
use crate::error::{Error, Result};

/// Column names of `ground_truth.parquet`. `episode` (string): the recording's file stem
/// (`episode_0003`).
pub const EPISODE: &str = "episode";
/// `frame` (i64): frame index within the episode.
pub const FRAME: &str = "frame";
/// `time_ns` (i64): frame stamp, recording clock.
pub const TIME_NS: &str = "time_ns";
/// `ee_pose`: xyz (m) and quaternion xyzw at the frame.
pub const EE_POSE: &str = "ee_pose";
/// `gripper` (f32): 0 open .. 1 closed.
pub const GRIPPER: &str = "gripper";
/// `point_px`: the tool point's pixel in the stored third-view image (null behind the camera).
pub const POINT_PX: &str = "point_px";
/// `visible` (bool): the tool point's pixel lies inside the image.
pub const VISIBLE: &str = "visible";
/// `paused` (bool): the frame lies in an inserted pause.
pub const PAUSED: &str = "paused";

/// The Arrow schema of `ground_truth.parquet`.
pub fn schema() -> SchemaRef {
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    Arc::new(Schema::new(vec![
        Field::new(EPISODE, DataType::Utf8, false),
        Field::new(FRAME, DataType::Int64, false),
        Field::new(TIME_NS, DataType::Int64, false),
        Field::new(
            EE_POSE,
            DataType::FixedSizeList(item(DataType::Float64), 7),
            false,
        ),
        Field::new(GRIPPER, DataType::Float32, false),
        Field::new(
            POINT_PX,
            DataType::FixedSizeList(item(DataType::Float32), 2),
            true,
        ),
        Field::new(VISIBLE, DataType::Boolean, false),
        Field::new(PAUSED, DataType::Boolean, false),
    ]))
}

/// The rows of one episode as a record batch.
pub fn batch(episode: &str, frames: &[FrameTruth]) -> Result<RecordBatch> {
    let n = frames.len();
    let item = |t: DataType| Arc::new(Field::new("item", t, false));
    let pose_values: Vec<f64> = frames.iter().flat_map(|f| f.ee_pose).collect();
    let ee_pose = FixedSizeListArray::try_new(
        item(DataType::Float64),
        7,
        Arc::new(Float64Array::from(pose_values)),
        None,
    )?;
    let px_values: Vec<f32> = frames
        .iter()
        .flat_map(|f| f.point_px.unwrap_or([0.0, 0.0]))
        .collect();
    let valid = NullBuffer::from(
        frames
            .iter()
            .map(|f| f.point_px.is_some())
            .collect::<Vec<_>>(),
    );
    let point_px = FixedSizeListArray::try_new(
        item(DataType::Float32),
        2,
        Arc::new(Float32Array::from(px_values)),
        Some(valid),
    )?;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from(vec![episode; n])),
        Arc::new(Int64Array::from_iter_values(frames.iter().map(|f| f.frame))),
        Arc::new(Int64Array::from_iter_values(
            frames.iter().map(|f| f.time_ns),
        )),
        Arc::new(ee_pose),
        Arc::new(Float32Array::from_iter_values(
            frames.iter().map(|f| f.gripper),
        )),
        Arc::new(point_px),
        Arc::new(BooleanArray::from(
            frames.iter().map(|f| f.visible).collect::<Vec<_>>(),
        )),
        Arc::new(BooleanArray::from(
            frames.iter().map(|f| f.paused).collect::<Vec<_>>(),
        )),
    ];
    Ok(RecordBatch::try_new(schema(), columns)?)
}

/// Writes `ground_truth.parquet` atomically: one row group per episode.
pub fn write(path: &Path, episodes: &[(String, Vec<FrameTruth>)]) -> Result<()> {
    let tmp = tracekit_schema::fsio::temp_path(path);
    let parquet_err = |source| Error::Parquet {
        path: tmp.clone(),
        source,
    };
    let file = File::create(&tmp).map_err(Error::io("creating", &tmp))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build();
    let mut writer = ArrowWriter::try_new(file, schema(), Some(props)).map_err(parquet_err)?;
    for (stem, frames) in episodes {
        writer.write(&batch(stem, frames)?).map_err(parquet_err)?;
        writer.flush().map_err(parquet_err)?;
    }
    let file = writer.into_inner().map_err(parquet_err)?;
    file.sync_all().map_err(Error::io("syncing", &tmp))?;
    drop(file);
    Ok(tracekit_schema::fsio::commit(&tmp, path)?)
}
