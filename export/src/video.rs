//! The video encoder interface of `LerobotWriter` (cameras stored as MP4): the export decides
//! what goes into which file and what `info.json` says about it; an implementation (the
//! command line's, through PyAV) encodes the frames.

use std::path::Path;

use crate::error::VideoError;

/// How one camera's MP4s are encoded, as LeRobot records it in `info.json` (`video.*`).
#[derive(Debug, Clone, PartialEq)]
pub struct VideoStream {
    /// `video.codec`: `av1`, `h264`.
    pub codec: String,
    /// `video.pix_fmt`: FFmpeg's pixel format name (`yuv420p`, `yuv444p`).
    pub pix_fmt: String,
    /// `video.g`: the keyframe interval.
    pub gop: u32,
    /// `video.crf`: the constant rate factor.
    pub crf: u32,
    /// `video.preset`: the encoder preset, when the encoder has one.
    pub preset: Option<u32>,
    /// `video.extra_options`: options beyond LeRobot's structured ones.
    pub extra_options: serde_json::Value,
    /// `video.encoder`: FFmpeg's encoder name.
    pub encoder: String,
}

/// Encodes the frames of one camera of one episode into an MP4 file.
///
/// Shared between the threads that encode an episode's cameras in parallel.
pub trait VideoEncoder: Send + Sync {
    /// How `width` x `height` frames are encoded; an error when they cannot be.
    fn stream(&self, width: u32, height: u32) -> Result<VideoStream, VideoError>;

    /// Opens `path` for `width` x `height` frames, one every `1 / fps` seconds from time 0.
    fn create(
        &self,
        path: &Path,
        fps: f64,
        width: u32,
        height: u32,
    ) -> Result<Box<dyn VideoFile + '_>, VideoError>;
}

/// One MP4 being written.
pub trait VideoFile {
    /// Encodes `frames` whole frames of packed RGB8.
    fn push(&mut self, rgb: &[u8], frames: usize) -> Result<(), VideoError>;

    /// Flushes the encoder and closes the file; returns the frames written.
    fn finish(self: Box<Self>) -> Result<usize, VideoError>;
}
