//! The training frames: every annotated frame of a dataset whose point is trustworthy, decoded
//! and resized to the network input once.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use image::RgbImage;
use image::imageops::FilterType;
use rayon::prelude::*;
use tracekit_schema::annotations::Annotations;
use tracekit_schema::{DatasetReader, StepProjection};

use crate::error::{Error, Result};

/// Fewest usable frames a training run accepts.
pub(crate) const MIN_FRAMES: usize = 40;

/// Which frames to learn from.
#[derive(Debug, Clone, Default)]
pub struct Selection {
    /// Episode indices (all annotated episodes when empty).
    pub episodes: Vec<i64>,
    /// The camera (the annotations' camera when None).
    pub camera: Option<String>,
}

/// One frame brought to the input size, with its label in input pixels.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The episode.
    pub episode: i64,
    /// The frame within the episode.
    pub frame: usize,
    /// The frame stretched to `input` x `input` pixels.
    pub image: RgbImage,
    /// The annotated point in input pixels (pixel centres at integers).
    pub point: [f32; 2],
}

/// An annotated frame: episode, frame, point (frame pixels).
pub type Label = (i64, usize, [f32; 2]);

/// The usable frames of a dataset.
#[derive(Debug, Clone)]
pub struct Labelled {
    /// The dataset folder.
    pub dataset: PathBuf,
    /// The camera the frames are of.
    pub camera: String,
    /// The annotation method the labels come from (`projection`, `fit`, `import`, ...).
    pub method: String,
    /// Width of the camera's frames, in pixels.
    pub frame_width: u32,
    /// Height of the camera's frames, in pixels.
    pub frame_height: u32,
    /// Side of the square network input, in pixels.
    pub input: u32,
    /// The usable frames, by episode and frame.
    pub samples: Vec<Sample>,
    /// Frames left out: no point, filled, rejected, outside, jump, or an episode keeping raw
    /// points.
    pub left_out: usize,
}

impl Labelled {
    /// Input pixel of frame pixel `p` (the mapping of a stretch resize, as the model card's).
    pub(crate) fn to_input(&self, p: [f64; 2]) -> [f64; 2] {
        let (sx, sy) = self.scale();
        [(p[0] + 0.5) * sx - 0.5, (p[1] + 0.5) * sy - 0.5]
    }

    /// Frame pixel of input pixel `p`.
    pub(crate) fn to_frame(&self, p: [f64; 2]) -> [f64; 2] {
        let (sx, sy) = self.scale();
        [(p[0] + 0.5) / sx - 0.5, (p[1] + 0.5) / sy - 0.5]
    }

    fn scale(&self) -> (f64, f64) {
        (
            f64::from(self.input) / f64::from(self.frame_width),
            f64::from(self.input) / f64::from(self.frame_height),
        )
    }
}

/// The camera a selection names, checked against the dataset and its annotations, with the
/// opened dataset and annotations; every selected episode is checked to exist.
pub fn check_camera(
    dataset: &Path,
    sel: &Selection,
) -> Result<(DatasetReader, Annotations, String)> {
    let reader = DatasetReader::open(dataset).map_err(|source| Error::Dataset {
        dataset: dataset.to_path_buf(),
        source,
    })?;
    let annotated = dataset.join("annotations").join("annotation.json");
    if !annotated.exists() {
        return Err(Error::NoAnnotations {
            dataset: dataset.to_path_buf(),
        });
    }
    let ann = Annotations::open(dataset).map_err(|source| Error::Dataset {
        dataset: dataset.to_path_buf(),
        source,
    })?;
    let camera = sel
        .camera
        .clone()
        .unwrap_or_else(|| ann.meta().camera.clone());
    if reader.meta().camera(&camera).is_none() {
        return Err(Error::NoCamera {
            dataset: dataset.to_path_buf(),
            camera,
            known: reader.meta().camera_names(),
        });
    }
    if ann.meta().camera != camera {
        return Err(Error::OtherCamera {
            dataset: dataset.to_path_buf(),
            camera,
            annotated: ann.meta().camera.clone(),
        });
    }
    for &e in &sel.episodes {
        if reader.episode(e).is_err() {
            return Err(Error::NoEpisode {
                dataset: dataset.to_path_buf(),
                episode: e,
            });
        }
    }
    Ok((reader, ann, camera))
}

/// The trustworthy annotated frames of each selected episode (all annotated episodes when
/// `episodes` is empty): `(episode, frame, point px)`, and the number of frames left out.
pub fn labels(ann: &Annotations, episodes: &[i64]) -> Result<(Vec<Label>, usize)> {
    let dataset = ann.dir().parent().unwrap_or(ann.dir()).to_path_buf();
    let chosen: Vec<i64> = if episodes.is_empty() {
        ann.meta()
            .episodes
            .iter()
            .map(|q| q.episode_index)
            .collect()
    } else {
        episodes.to_vec()
    };
    let mut out = Vec::new();
    let mut left_out = 0;
    for e in chosen {
        let Some(q) = ann.meta().episode(e) else {
            continue;
        };
        let points = ann.points(e).map_err(|source| Error::Dataset {
            dataset: dataset.clone(),
            source,
        })?;
        if q.raw_points {
            left_out += points.len();
            continue;
        }
        let bad: BTreeSet<i64> = q
            .rejected_frames
            .iter()
            .chain(&q.outside_frames)
            .chain(&q.jump_frames)
            .chain(&q.filled_frames)
            .chain(&q.low_confidence_frames)
            .copied()
            .collect();
        for (i, p) in points.point_px.iter().enumerate() {
            match p {
                Some(p)
                    if !points.filled[i]
                        && !bad.contains(&(i as i64))
                        && p.iter().all(|v| v.is_finite()) =>
                {
                    out.push((e, i, *p));
                }
                _ => left_out += 1,
            }
        }
    }
    Ok((out, left_out))
}

/// Loads the usable frames of `dataset`, resized (stretched) to `input` x `input`.
pub fn load(dataset: &Path, sel: &Selection, input: u32) -> Result<Labelled> {
    let (reader, ann, camera) = check_camera(dataset, sel)?;
    let (labels, left_out) = labels(&ann, &sel.episodes)?;
    if labels.len() < MIN_FRAMES {
        return Err(Error::TooFewFrames {
            dataset: dataset.to_path_buf(),
            valid: labels.len(),
            needed: MIN_FRAMES,
            left_out,
        });
    }
    let cam = reader
        .meta()
        .camera(&camera)
        .cloned()
        .ok_or_else(|| Error::NoCamera {
            dataset: dataset.to_path_buf(),
            camera: camera.clone(),
            known: Vec::new(),
        })?;
    let ci = reader
        .meta()
        .cameras
        .iter()
        .position(|c| c.name == camera)
        .unwrap_or(0);
    let mut episodes: Vec<i64> = labels.iter().map(|l| l.0).collect();
    episodes.dedup();
    let mut labelled = Labelled {
        dataset: dataset.to_path_buf(),
        camera: camera.clone(),
        method: ann.meta().method.clone(),
        frame_width: cam.width,
        frame_height: cam.height,
        input,
        samples: Vec::with_capacity(labels.len()),
        left_out,
    };
    for e in episodes {
        let steps = reader
            .read_steps(e, &StepProjection::cameras(&[&camera]))
            .map_err(|source| Error::Dataset {
                dataset: dataset.to_path_buf(),
                source,
            })?;
        let mine: Vec<&Label> = labels.iter().filter(|l| l.0 == e).collect();
        let decoded: Vec<Result<Sample>> = mine
            .par_iter()
            .filter(|l| l.1 < steps.len())
            .map(|&&(episode, frame, p)| {
                let bytes = &steps[frame].images[ci].bytes;
                let img = image::load_from_memory(bytes)
                    .map_err(|source| Error::Image {
                        dataset: dataset.to_path_buf(),
                        episode,
                        frame,
                        source: Box::new(source),
                    })?
                    .to_rgb8();
                let image = image::imageops::resize(&img, input, input, FilterType::Triangle);
                Ok(Sample {
                    episode,
                    frame,
                    image,
                    point: [0.0, 0.0],
                })
                .map(|mut s| {
                    let q = labelled.to_input([f64::from(p[0]), f64::from(p[1])]);
                    s.point = [q[0] as f32, q[1] as f32];
                    s
                })
            })
            .collect();
        for s in decoded {
            labelled.samples.push(s?);
        }
    }
    Ok(labelled)
}
