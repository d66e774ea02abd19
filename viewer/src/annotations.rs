//! The `annotations/` sidecar as the viewer shows it: per frame the gripper point with its
//! confidence and quality flags, per step the trace, per episode the flags of
//! `annotation.json`. Reading goes through `tracekit_schema::annotations`, one selected
//! episode at a time (only the row groups that hold it).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use tracekit_schema::Camera;
use tracekit_schema::annotations::{ANNOTATION_JSON, EpisodeQuality};
use tracekit_schema::format::{POINTS_FILE, TRACES_FILE};

use crate::error::Result;

/// The per-episode flags of `annotation.json`: counts of frames, and the verdict.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct EpisodeFlags {
    pub low_confidence: u64,
    pub jump: u64,
    pub outside: u64,
    pub rejected: u64,
    pub gap: u64,
    pub filled: u64,
    /// Whether annotation flagged the episode for a look (low confidence, jumps, points
    /// outside the image, gaps left invalid).
    pub flagged: bool,
    /// The names of the flags set.
    pub names: Vec<String>,
}

impl EpisodeFlags {
    pub fn is_flagged(&self) -> bool {
        self.flagged
    }

    fn from_quality(q: &EpisodeQuality) -> Self {
        let n = |v: &Vec<i64>| v.len() as u64;
        EpisodeFlags {
            low_confidence: n(&q.low_confidence_frames),
            jump: n(&q.jump_frames),
            outside: n(&q.outside_frames),
            rejected: n(&q.rejected_frames),
            gap: n(&q.gap_frames),
            filled: n(&q.filled_frames),
            flagged: q.flagged(),
            names: q.flag_names().iter().map(|s| s.to_string()).collect(),
        }
    }
}

/// What `annotation.json` says about the whole annotation run.
#[derive(Debug, Clone, Default)]
pub(crate) struct AnnotationInfo {
    pub method: Option<String>,
    /// Points per trace.
    pub k: Option<usize>,
    /// A camera the annotation method estimated (camera fit).
    pub fitted_camera: Option<Camera>,
    pub episodes: BTreeMap<i64, EpisodeFlags>,
}

impl AnnotationInfo {
    /// Episodes annotation flagged.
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
pub(crate) struct FramePoint {
    /// Stored-image pixel (centres at integers); `None` when the gripper was not found.
    pub point_px: Option<[f32; 2]>,
    pub confidence: f32,
    /// Names of the quality flags set on this frame (`filled`, `low_confidence`, `jump`,
    /// `outside`, `rejected`, `gap`).
    pub flags: Vec<String>,
}

/// The trace of one step: K points with their source frames and validity.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StepTrace {
    pub points_px: Vec<[f32; 2]>,
    pub frames: Vec<i32>,
    pub valid: Vec<bool>,
}

/// Points and traces of one episode, keyed by frame index.
#[derive(Debug, Clone, Default)]
pub(crate) struct EpisodeAnnotations {
    pub points: BTreeMap<i64, FramePoint>,
    pub traces: BTreeMap<i64, StepTrace>,
}

/// The annotation sidecar of a dataset.
#[derive(Debug)]
pub(crate) struct Annotations {
    inner: tracekit_schema::annotations::Annotations,
    info: AnnotationInfo,
}

impl Annotations {
    /// Opens `DATASET/annotations/`; `Ok(None)` when the dataset has not been annotated.
    /// Annotation files that are there but do not load (truncated, or not the files
    /// `annotation.json` lists) are an error.
    pub fn open(dataset: &Path) -> Result<Option<Annotations>> {
        let any = [ANNOTATION_JSON, POINTS_FILE, TRACES_FILE]
            .iter()
            .any(|f| dataset.join(f).exists());
        if !any {
            return Ok(None);
        }
        let inner = tracekit_schema::annotations::Annotations::open(dataset)?;
        let meta = inner.meta();
        let info = AnnotationInfo {
            method: Some(meta.method.clone()),
            k: Some(meta.k),
            fitted_camera: meta.fitted_camera,
            episodes: meta
                .episodes
                .iter()
                .map(|q| (q.episode_index, EpisodeFlags::from_quality(q)))
                .collect(),
        };
        Ok(Some(Annotations { inner, info }))
    }

    pub fn info(&self) -> &AnnotationInfo {
        &self.info
    }

    /// Points and traces of one episode; `None` if annotation did not cover it.
    pub fn load(&self, episode: i64) -> Result<Option<EpisodeAnnotations>> {
        let Some(quality) = self.inner.meta().episode(episode) else {
            return Ok(None);
        };
        let points = self.inner.points(episode)?;
        let traces = self.inner.traces(episode)?;
        let frame_flags: Vec<(&str, &Vec<i64>)> = vec![
            ("low_confidence", &quality.low_confidence_frames),
            ("jump", &quality.jump_frames),
            ("outside", &quality.outside_frames),
            ("rejected", &quality.rejected_frames),
            ("gap", &quality.gap_frames),
        ];
        let mut out = EpisodeAnnotations::default();
        for (i, px) in points.point_px.iter().enumerate() {
            let frame = i as i64;
            let mut flags: Vec<String> = Vec::new();
            if points.filled.get(i).copied().unwrap_or(false) {
                flags.push("filled".into());
            }
            for (name, frames) in &frame_flags {
                if frames.binary_search(&frame).is_ok() || frames.contains(&frame) {
                    flags.push((*name).to_string());
                }
            }
            out.points.insert(
                frame,
                FramePoint {
                    point_px: px.filter(|p| p[0].is_finite() && p[1].is_finite()),
                    confidence: points.confidence.get(i).copied().unwrap_or(0.0),
                    flags,
                },
            );
        }
        for t in 0..traces.len() {
            let px = traces.step_px(t);
            out.traces.insert(
                t as i64,
                StepTrace {
                    points_px: px.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
                    frames: traces.step_frames(t).to_vec(),
                    valid: traces.step_valid(t).to_vec(),
                },
            );
        }
        Ok(Some(out))
    }
}
