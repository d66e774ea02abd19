//! One episode's steps as the viewer logs them, read through the dataset reader with only
//! the columns shown (frame index, clocks, state, action, the images of the shown cameras).

use std::path::Path;

use arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use arrow::datatypes::{Float32Type, Float64Type, Int64Type};
use tracekit_schema::DatasetReader;
use tracekit_schema::format::{
    ACTION, ACTION_DIM, FRAME_INDEX, IMAGE_BYTES, STATE, STATE_DIM, TIME_NS, TIMESTAMP,
    image_column,
};

use crate::error::{Error, Result};

/// The steps of one episode, column by column.
#[derive(Debug, Clone, Default)]
pub(crate) struct EpisodeFrames {
    pub frame_index: Vec<i64>,
    /// Seconds from the episode start.
    pub timestamp: Vec<f64>,
    /// The recording clock.
    pub time_ns: Vec<i64>,
    pub state: Vec<[f32; STATE_DIM]>,
    pub action: Vec<[f32; ACTION_DIM]>,
    /// Per camera (in the order asked for), per step: the encoded image bytes as stored
    /// (`None` when the step has no image of that camera).
    pub images: Vec<Vec<Option<Vec<u8>>>>,
}

impl EpisodeFrames {
    pub fn len(&self) -> usize {
        self.frame_index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frame_index.is_empty()
    }

    /// Reads episode `episode` with the images of `cameras`.
    pub fn read(reader: &DatasetReader, episode: i64, cameras: &[String]) -> Result<EpisodeFrames> {
        let image_columns: Vec<String> = cameras.iter().map(|c| image_column(c)).collect();
        let mut columns = vec![FRAME_INDEX, TIMESTAMP, TIME_NS, STATE, ACTION];
        columns.extend(image_columns.iter().map(String::as_str));
        let batches = reader.read_batches(episode, Some(&columns))?;
        let path = reader
            .episode(episode)
            .map(|e| reader.dir().join(&e.steps_file))
            .unwrap_or_else(|_| reader.dir().to_path_buf());
        let mut frames = EpisodeFrames {
            images: vec![Vec::new(); cameras.len()],
            ..EpisodeFrames::default()
        };
        for batch in &batches {
            frames.append(&path, batch, &image_columns)?;
        }
        frames.check(&path, episode)?;
        Ok(frames)
    }

    fn append(&mut self, path: &Path, batch: &RecordBatch, image_columns: &[String]) -> Result<()> {
        let col = |name: &str| -> Result<&ArrayRef> {
            batch
                .column_by_name(name)
                .ok_or_else(|| Error::missing_column(path, name))
        };
        let frame = col(FRAME_INDEX)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| Error::column_type(path, FRAME_INDEX, "int64"))?;
        let timestamp = col(TIMESTAMP)?
            .as_primitive_opt::<Float64Type>()
            .ok_or_else(|| Error::column_type(path, TIMESTAMP, "float64"))?;
        let time_ns = col(TIME_NS)?
            .as_primitive_opt::<Int64Type>()
            .ok_or_else(|| Error::column_type(path, TIME_NS, "int64"))?;
        let state = fixed_f32::<STATE_DIM>(path, col(STATE)?, STATE)?;
        let action = fixed_f32::<ACTION_DIM>(path, col(ACTION)?, ACTION)?;
        self.frame_index.extend(frame.values().iter().copied());
        self.timestamp.extend(timestamp.values().iter().copied());
        self.time_ns.extend(time_ns.values().iter().copied());
        self.state.extend(state);
        self.action.extend(action);
        for (slot, name) in self.images.iter_mut().zip(image_columns) {
            let images = col(name)?
                .as_struct_opt()
                .ok_or_else(|| Error::column_type(path, name.as_str(), "struct{bytes, path}"))?;
            let bytes = images
                .column_by_name(IMAGE_BYTES)
                .ok_or_else(|| Error::missing_column(path, format!("{name}.{IMAGE_BYTES}")))?;
            let bytes = bytes.as_binary_opt::<i32>().ok_or_else(|| {
                Error::column_type(path, format!("{name}.{IMAGE_BYTES}"), "binary")
            })?;
            for row in 0..images.len() {
                let present =
                    images.is_valid(row) && bytes.is_valid(row) && !bytes.value(row).is_empty();
                slot.push(present.then(|| bytes.value(row).to_vec()));
            }
        }
        Ok(())
    }

    /// Steps the viewer cannot place on a timeline are refused with the frame that is wrong.
    fn check(&self, path: &Path, episode: i64) -> Result<()> {
        if self.is_empty() {
            return Err(Error::NoSteps {
                path: path.to_path_buf(),
                episode,
            });
        }
        for (i, pair) in self.frame_index.windows(2).enumerate() {
            if pair[1] <= pair[0] {
                return Err(Error::FrameOrder {
                    path: path.to_path_buf(),
                    episode,
                    row: i + 1,
                    frame: pair[1],
                    previous: pair[0],
                });
            }
        }
        for (i, t) in self.timestamp.iter().enumerate() {
            if !t.is_finite() {
                return Err(Error::Timestamp {
                    path: path.to_path_buf(),
                    episode,
                    frame: self.frame_index[i],
                    timestamp: *t,
                });
            }
        }
        Ok(())
    }
}

fn fixed_f32<const N: usize>(path: &Path, array: &ArrayRef, name: &str) -> Result<Vec<[f32; N]>> {
    let list = array
        .as_fixed_size_list_opt()
        .ok_or_else(|| Error::column_type(path, name, "a fixed-size list"))?;
    if list.value_length() as usize != N {
        return Err(Error::ColumnWidth {
            path: path.to_path_buf(),
            column: name.to_string(),
            expected: N,
            found: list.value_length() as usize,
        });
    }
    let values = list
        .values()
        .as_primitive_opt::<Float32Type>()
        .ok_or_else(|| Error::column_type(path, name, "float32 items"))?;
    let offset = list.offset() * N;
    let values = &values.values()[offset..offset + list.len() * N];
    Ok(values
        .chunks_exact(N)
        .map(|c| {
            let mut row = [0.0f32; N];
            row.copy_from_slice(c);
            row
        })
        .collect())
}
