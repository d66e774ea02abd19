//! Validation: every problem of a dataset, each naming the file and, where it helps, the
//! episode, frame and column.
//!
//! Checks: `dataset.json` format and version; `episodes.parquet` and `tasks.parquet` readable
//! and consistent; every part file a complete Parquet file with the step schema of format v1;
//! per episode the frame indices 0..T-1 without gaps, strictly increasing time, finite state
//! and action, unit quaternions, gripper in [0, 1], images that decode (first, middle and last
//! frame of each camera); and the `annotations/` sidecar against the dataset
//! ([`crate::annotations::validate_annotations`]).

use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::sync::Arc;

use arrow::array::{Array, AsArray, Float64Array, Int64Array};
use arrow::datatypes::Int64Type;
use serde::Serialize;

use crate::format::{self, ACTION_DIM, STATE_DIM};
use crate::read::{DatasetReader, fixed_f32_values, image_columns};
use crate::{Error, error::chain};

/// What to check.
#[derive(Debug, Clone)]
pub struct ValidateOptions {
    /// Decode this many images per camera and episode (first, last, and evenly between).
    images_per_episode: usize,
}

impl Default for ValidateOptions {
    fn default() -> Self {
        ValidateOptions {
            images_per_episode: 3,
        }
    }
}

impl ValidateOptions {
    /// Three sampled images per camera and episode.
    pub fn new() -> Self {
        Self::default()
    }
    /// Decode this many sampled images per camera and episode (0 to skip decoding).
    pub fn images_per_episode(mut self, n: usize) -> Self {
        self.images_per_episode = n;
        self
    }
}

/// One problem found.
#[derive(Debug, Clone, Serialize)]
pub struct Problem {
    /// Relative to the dataset directory.
    pub file: String,
    /// The episode, where the problem is in one.
    pub episode: Option<i64>,
    /// The frame, where the problem is in one.
    pub frame: Option<i64>,
    /// The column, where the problem is in one.
    pub column: Option<String>,
    /// What is wrong.
    pub message: String,
    /// The error the problem was found as, where it is one (a file that cannot be read):
    /// a caller can match it to add its own advice. Not serialised.
    #[serde(skip)]
    pub cause: Option<Arc<Error>>,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.file)?;
        if let Some(e) = self.episode {
            write!(f, " episode {e}")?;
        }
        if let Some(fr) = self.frame {
            write!(f, " frame {fr}")?;
        }
        if let Some(c) = &self.column {
            write!(f, " column {c}")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// Everything validation found.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    /// Episodes checked.
    pub episodes: usize,
    /// Steps checked.
    pub steps: u64,
    /// Images decoded (the sample).
    pub images_decoded: usize,
    /// Every problem found, in the order found.
    pub problems: Vec<Problem>,
}

impl Report {
    /// Whether no problem was found.
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }
    fn push(
        &mut self,
        file: &str,
        episode: Option<i64>,
        frame: Option<i64>,
        column: Option<&str>,
        message: impl Into<String>,
    ) {
        self.problems.push(Problem {
            file: file.to_string(),
            episode,
            frame,
            column: column.map(str::to_string),
            message: message.into(),
            cause: None,
        });
    }
    /// A problem that is an error: its message is the error's chain, the error its cause.
    fn push_error(&mut self, file: &str, episode: Option<i64>, error: Error) {
        self.problems.push(Problem {
            file: file.to_string(),
            episode,
            frame: None,
            column: None,
            message: chain(&error),
            cause: Some(Arc::new(error)),
        });
    }
}

/// Checks the dataset in `dir`. A dataset that cannot be opened at all is reported as a single
/// problem, never as an `Err`: validation always returns the list.
pub fn validate(dir: &Path, options: &ValidateOptions) -> Report {
    let mut report = Report::default();
    let reader = match DatasetReader::open(dir) {
        Ok(r) => r,
        Err(e) => {
            report.push_error(".", None, e);
            return report;
        }
    };
    report.episodes = reader.episodes().len();
    check_tables(&reader, &mut report);

    // Group episodes by part so that each part's footer and schema is checked once.
    let mut by_part: BTreeMap<&str, Vec<i64>> = BTreeMap::new();
    for e in reader.episodes() {
        by_part
            .entry(&e.steps_file)
            .or_default()
            .push(e.episode_index);
    }
    for (part, episodes) in by_part {
        if !check_part(&reader, part, &mut report) {
            continue;
        }
        for episode in episodes {
            check_episode(&reader, episode, options, &mut report);
        }
    }
    for p in crate::annotations::validate_annotations(&reader) {
        report.problems.push(Problem {
            file: p.file,
            episode: p.episode,
            frame: p.frame,
            column: p.column,
            message: p.message,
            cause: p.cause,
        });
    }
    report
}

fn check_tables(reader: &DatasetReader, report: &mut Report) {
    let tasks: HashSet<i64> = reader.tasks().iter().map(|t| t.task_index).collect();
    let mut seen = HashSet::new();
    for t in reader.tasks() {
        if t.task.trim().is_empty() {
            report.push(
                format::TASKS_FILE,
                None,
                None,
                Some(format::TASK),
                format!("task {} has an empty label", t.task_index),
            );
        }
    }
    for e in reader.episodes() {
        if !seen.insert(e.episode_index) {
            report.push(
                format::EPISODES_FILE,
                Some(e.episode_index),
                None,
                Some(format::EPISODE_INDEX),
                "episode index listed twice",
            );
        }
        if !tasks.contains(&e.task_index) {
            report.push(
                format::EPISODES_FILE,
                Some(e.episode_index),
                None,
                Some(format::TASK_INDEX),
                format!("task {} is not in tasks.parquet", e.task_index),
            );
        }
        if e.length < 1 {
            report.push(
                format::EPISODES_FILE,
                Some(e.episode_index),
                None,
                Some(format::LENGTH),
                format!("length {}", e.length),
            );
        }
    }
}

/// Whether the part opens as a complete Parquet file with the expected columns.
fn check_part(reader: &DatasetReader, part: &str, report: &mut Report) -> bool {
    let path = reader.dir().join(part);
    let file = match std::fs::File::open(&path) {
        Ok(f) => f,
        Err(e) => {
            report.push(part, None, None, None, format!("cannot open: {e}"));
            return false;
        }
    };
    let builder = match parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
    {
        Ok(b) => b,
        Err(e) => {
            report.push(
                part,
                None,
                None,
                None,
                format!("not a complete Parquet file (truncated or corrupt): {e}"),
            );
            return false;
        }
    };
    let meta = reader.meta();
    let expected = format::steps_schema(
        &meta.camera_names(),
        meta.joint_names.as_ref().map(|j| j.len()),
    );
    let found = builder.schema();
    let mut ok = true;
    for f in expected.fields() {
        match found.field_with_name(f.name()) {
            Ok(g) if g.data_type() == f.data_type() => {}
            Ok(g) => {
                report.push(
                    part,
                    None,
                    None,
                    Some(f.name()),
                    format!(
                        "type {} but format v1 says {}",
                        g.data_type(),
                        f.data_type()
                    ),
                );
                ok = false;
            }
            Err(_) => {
                report.push(part, None, None, Some(f.name()), "column missing");
                ok = false;
            }
        }
    }
    ok
}

fn check_episode(
    reader: &DatasetReader,
    episode: i64,
    options: &ValidateOptions,
    report: &mut Report,
) {
    let Ok(record) = reader.episode(episode) else {
        return;
    };
    let file = record.steps_file.clone();
    let batches = match reader.read_batches(episode, None) {
        Ok(b) => b,
        Err(e) => {
            report.push_error(&file, Some(episode), e);
            return;
        }
    };
    let path = reader.dir().join(&file);
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    report.steps += rows as u64;
    if rows as i64 != record.length {
        report.push(
            &file,
            Some(episode),
            None,
            None,
            format!("{rows} steps but episodes.parquet says {}", record.length),
        );
    }
    let mut expected_frame = 0i64;
    let mut last_time: Option<(i64, f64)> = None;
    let mut problems_here = 0usize;
    let cameras = reader.meta().camera_names();
    let mut images: Vec<Vec<(i64, Vec<u8>)>> = vec![Vec::new(); cameras.len()];
    let samples = sample_frames(record.length, options.images_per_episode);
    for batch in &batches {
        let (Some(frames), Some(time_ns), Some(ts)) = (
            batch
                .column_by_name(format::FRAME_INDEX)
                .and_then(|c| c.as_primitive_opt::<Int64Type>()),
            batch
                .column_by_name(format::TIME_NS)
                .and_then(|c| c.as_any().downcast_ref::<Int64Array>()),
            batch
                .column_by_name(format::TIMESTAMP)
                .and_then(|c| c.as_any().downcast_ref::<Float64Array>()),
        ) else {
            report.push(
                &file,
                Some(episode),
                None,
                None,
                "frame_index, time_ns or timestamp missing",
            );
            return;
        };
        let task = batch
            .column_by_name(format::TASK_INDEX)
            .and_then(|c| c.as_primitive_opt::<Int64Type>());
        let state = batch
            .column_by_name(format::STATE)
            .map(|c| fixed_f32_values(&path, c.as_ref(), format::STATE, STATE_DIM));
        let action = batch
            .column_by_name(format::ACTION)
            .map(|c| fixed_f32_values(&path, c.as_ref(), format::ACTION, ACTION_DIM));
        let (Some(Ok(state)), Some(Ok(action))) = (state, action) else {
            report.push(
                &file,
                Some(episode),
                None,
                None,
                "observation.state or action unreadable",
            );
            return;
        };
        let mut push = |report: &mut Report, frame: i64, column: Option<&str>, message: String| {
            problems_here += 1;
            if problems_here <= 20 {
                report.push(&file, Some(episode), Some(frame), column, message);
            }
        };
        for row in 0..batch.num_rows() {
            let frame = frames.value(row);
            if frame != expected_frame {
                push(
                    report,
                    frame,
                    Some(format::FRAME_INDEX),
                    format!("expected frame {expected_frame} (a gap or a repeat)"),
                );
            }
            expected_frame = frame + 1;
            let t = (time_ns.value(row), ts.value(row));
            if !t.1.is_finite() {
                push(
                    report,
                    frame,
                    Some(format::TIMESTAMP),
                    "timestamp is not finite".into(),
                );
            }
            if let Some((ns, s)) = last_time {
                if t.0 <= ns {
                    push(
                        report,
                        frame,
                        Some(format::TIME_NS),
                        format!("time_ns {} does not increase (previous {ns})", t.0),
                    );
                }
                if t.1 <= s {
                    push(
                        report,
                        frame,
                        Some(format::TIMESTAMP),
                        format!("timestamp {} does not increase (previous {s})", t.1),
                    );
                }
            }
            last_time = Some(t);
            if let Some(task) = task
                && task.value(row) != record.task_index
            {
                push(
                    report,
                    frame,
                    Some(format::TASK_INDEX),
                    format!(
                        "task_index {} but the episode's task is {}",
                        task.value(row),
                        record.task_index
                    ),
                );
            }
            let s = &state[row * STATE_DIM..(row + 1) * STATE_DIM];
            let a = &action[row * ACTION_DIM..(row + 1) * ACTION_DIM];
            if s.iter().any(|v| !v.is_finite()) {
                push(
                    report,
                    frame,
                    Some(format::STATE),
                    format!("non-finite value in {s:?}"),
                );
            } else {
                let norm = s[3..7]
                    .iter()
                    .map(|v| (*v as f64).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if (norm - 1.0).abs() > 1e-3 {
                    push(
                        report,
                        frame,
                        Some(format::STATE),
                        format!("orientation quaternion has norm {norm:.5}, not 1"),
                    );
                }
                if !(0.0..=1.0).contains(&s[7]) {
                    push(
                        report,
                        frame,
                        Some(format::STATE),
                        format!("gripper {} outside 0..1", s[7]),
                    );
                }
            }
            if a.iter().any(|v| !v.is_finite()) {
                push(
                    report,
                    frame,
                    Some(format::ACTION),
                    format!("non-finite value in {a:?}"),
                );
            }
            if samples.contains(&frame) {
                for (c, camera) in cameras.iter().enumerate() {
                    let name = format::image_column(camera);
                    if let Some(col) = batch.column_by_name(&name)
                        && let Ok((bytes, _)) = image_columns(&path, &name, col.as_ref())
                    {
                        let b = if bytes.is_null(row) {
                            Vec::new()
                        } else {
                            bytes.value(row).to_vec()
                        };
                        images[c].push((frame, b));
                    }
                }
            }
        }
    }
    if problems_here > 20 {
        report.push(
            &file,
            Some(episode),
            None,
            None,
            format!("{} more problems in this episode", problems_here - 20),
        );
    }
    for (c, camera) in cameras.iter().enumerate() {
        let column = format::image_column(camera);
        let expected = reader.meta().cameras[c].clone();
        for (frame, bytes) in &images[c] {
            report.images_decoded += 1;
            match image::load_from_memory(bytes) {
                Ok(img) => {
                    if img.width() != expected.width || img.height() != expected.height {
                        report.push(
                            &file,
                            Some(episode),
                            Some(*frame),
                            Some(&column),
                            format!(
                                "image is {}x{}, dataset.json says {}x{}",
                                img.width(),
                                img.height(),
                                expected.width,
                                expected.height
                            ),
                        );
                    }
                }
                Err(e) => report.push(
                    &file,
                    Some(episode),
                    Some(*frame),
                    Some(&column),
                    format!("image does not decode: {e}"),
                ),
            }
        }
    }
}

/// `n` frames spread over `0..len`, always including the first and the last.
fn sample_frames(len: i64, n: usize) -> Vec<i64> {
    if n == 0 || len <= 0 {
        return Vec::new();
    }
    if n == 1 {
        return vec![0];
    }
    let mut out: Vec<i64> = (0..n)
        .map(|i| i as i64 * (len - 1) / (n as i64 - 1))
        .collect();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_include_ends() {
        assert_eq!(sample_frames(10, 3), vec![0, 4, 9]);
        assert_eq!(sample_frames(1, 3), vec![0]);
        assert!(sample_frames(5, 0).is_empty());
    }
}
