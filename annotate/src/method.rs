//! The interface every gripper-pixel method implements (projection, ONNX pointer, imported
//! points, camera fit).
//!
//! A method answers one question per frame: where is the gripper's tool point in the stored
//! third-view image, and how sure is the method? Everything after that answer (quality checks,
//! gap filling, trace sampling, resume, sharding, the sidecar files) is the stage's job and is
//! the same for every method, so adding a method means implementing [`PointMethod`] and
//! nothing else.
//!
//! The contract:
//! - [`PointMethod::points`] receives one episode ([`EpisodeInput`]): its record, the camera
//!   being annotated, and a slice of steps with their frame indices (all steps of the episode
//!   when the stage calls it; a method that wraps another, like the camera fit, may pass a
//!   subset). It returns exactly one [`FramePoint`] per element of `steps`, in the same order.
//! - Pixels are in the image *as stored* (docs/format.md conventions: origin top-left, x right,
//!   y down, integer coordinates at pixel centres). A method may return a point outside the
//!   image; the stage marks it invalid and counts it as `outside` (never clamps it).
//!   `point_px: None` means "no gripper pixel found in this frame".
//! - `confidence` is in `[0, 1]`; the stage flags valid points below the low-confidence
//!   threshold. Methods without a notion of confidence return `1.0` for found points.
//! - When [`PointMethod::needs_images`] is `false` the stage reads steps without image bytes
//!   (`EncodedImage::bytes` is empty); when `true`, the annotated camera's image bytes are
//!   present (other cameras' images come back empty).
//! - [`PointMethod::info`] is stored in `annotations/annotation.json` (`method_info`) and is
//!   compared when a run resumes: it must describe the method's settings deterministically
//!   (no timings, no absolute temporary paths), so that two runs with the same settings
//!   produce identical files.
//! - Methods that need no images are called from several threads at once (rayon over
//!   episodes): `Send + Sync`, and `points` takes `&self`. Methods that need images are called
//!   for one episode at a time from the caller's thread (never from a rayon worker), so they
//!   may parallelise inside the episode (rayon decoding, batched inference) and block on it.
//!
//! ```
//! use tracekit_annotate::{EpisodeInput, FramePoint, PointMethod};
//!
//! /// Points at the image centre in every frame (a toy method).
//! struct Centre;
//!
//! impl PointMethod for Centre {
//!     fn name(&self) -> &str { "centre" }
//!     fn needs_images(&self) -> bool { false }
//!     fn points(&self, episode: &EpisodeInput<'_>) -> tracekit_annotate::Result<Vec<FramePoint>> {
//!         let (w, h) = (episode.camera.width as f64, episode.camera.height as f64);
//!         Ok(episode.steps.iter().map(|_| FramePoint::found([w / 2.0, h / 2.0], 1.0)).collect())
//!     }
//! }
//! ```

use tracekit_schema::{Camera, CameraMeta, EncodedImage, EpisodeRecord, Step};

use crate::error::Result;

/// A per-frame gripper-pixel method. See the module documentation for the contract.
pub trait PointMethod: Send + Sync {
    /// Short name, stored in `points.parquet` column `method` and in `annotation.json`
    /// (`projection`, `model`, `fit`, `import`).
    fn name(&self) -> &str;

    /// Whether [`PointMethod::points`] needs the annotated camera's encoded images.
    fn needs_images(&self) -> bool;

    /// One [`FramePoint`] per element of `episode.steps`, in order, in stored-image pixels.
    fn points(&self, episode: &EpisodeInput<'_>) -> Result<Vec<FramePoint>>;

    /// Whether the method gave up on an episode and passes its inner method's raw points
    /// through (a camera fit the episode disagrees with): the episode is flagged `raw_points`.
    fn keeps_raw_points(&self, _episode: i64) -> bool {
        false
    }

    /// A camera the method estimated (the camera fit), saved in `annotation.json` so viewers
    /// can draw it. `None` for methods that use or need no camera.
    fn fitted_camera(&self) -> Option<Camera> {
        None
    }

    /// The method's settings (and, for a fit, its deterministic results), stored in
    /// `annotation.json` as `method_info` and compared on resume and merge.
    fn info(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

/// One episode handed to a [`PointMethod`].
#[derive(Debug, Clone, Copy)]
pub struct EpisodeInput<'a> {
    /// The episode's row of `episodes.parquet`.
    pub record: &'a EpisodeRecord,
    /// The camera being annotated (the dataset's third view), with its calibration if any.
    pub camera: &'a CameraMeta,
    /// Index of `camera` in `dataset.json`'s camera list, i.e. in `Step::images`.
    pub camera_index: usize,
    /// The steps to point at (all of the episode's steps when the stage calls).
    pub steps: &'a [Step],
    /// `frame_index` of each element of `steps` (same length).
    pub frame_indices: &'a [i64],
}

impl<'a> EpisodeInput<'a> {
    /// The annotated camera's encoded image of `steps[i]`, if the steps were read with images.
    pub fn image(&self, i: usize) -> Option<&'a EncodedImage> {
        self.steps
            .get(i)
            .and_then(|step| step.images.get(self.camera_index))
            .filter(|image| !image.bytes.is_empty())
    }

    /// The episode index (shortcut for `record.episode_index`).
    pub fn episode_index(&self) -> i64 {
        self.record.episode_index
    }
}

/// A method's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePoint {
    /// The gripper's tool point in stored-image pixels; `None` when none was found.
    pub point_px: Option<[f64; 2]>,
    /// How sure the method is, in `[0, 1]`.
    pub confidence: f32,
}

impl FramePoint {
    /// A found point.
    pub fn found(point_px: [f64; 2], confidence: f32) -> Self {
        Self {
            point_px: Some(point_px),
            confidence,
        }
    }

    /// No gripper pixel in this frame.
    pub fn missing() -> Self {
        Self {
            point_px: None,
            confidence: 0.0,
        }
    }
}
