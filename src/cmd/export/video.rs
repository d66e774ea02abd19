//! MP4 encoding of camera frames for `--format lerobot --video`: PyAV (whose PyPI wheel ships
//! FFmpeg and its encoders) through the embedded interpreter, with the encoder options of
//! LeRobot's `VideoEncoderConfig` (see `encode_video.py` beside this file), as the export
//! library's `VideoEncoder`. It lives in the CLI because the embedded interpreter (pyo3) is
//! `tracekit-convert`'s, which the export library does not depend on. Why PyAV and not
//! Debian's FFmpeg through a Rust binding, and why small cameras are stored as yuv444p:
//! docs/export.md, "Encoder settings" and "Encoder build".

use std::ffi::CString;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyModule};
use tracekit_convert::python;
use tracekit_export::{VideoEncoder, VideoError, VideoFile, VideoStream};

const SOURCE: &str = include_str!("encode_video.py");
const MODULE: &str = "tracekit_encode_video";

/// The keyframe interval LeRobot's encoder uses (`encode_video_frames(g=2)`): every second
/// frame is a keyframe, so a random frame decodes from at most one frame before it.
pub const GOP: u32 = 2;
/// LeRobot's default constant rate factor (`crf=30`).
pub const DEFAULT_CRF: u32 = 30;
/// LeRobot's SVT-AV1 preset (`LIBSVTAV1_DEFAULT_PRESET`), set in encode_video.py.
pub const SVTAV1_PRESET: u32 = 12;
/// libaom's speed setting for AV1 in yuv444p (`cpu-used`, 0 slowest .. 8 fastest in good
/// quality mode), set in encode_video.py and recorded in `video.extra_options`.
pub const AOM_CPU_USED: u32 = 8;
/// Cameras with fewer pixels than this are stored as yuv444p by `--pix-fmt auto`: below
/// 640x480, yuv420p's half-resolution chroma alone keeps the PSNR under 35 dB (measured in
/// docs/export.md).
pub const YUV444_BELOW_PIXELS: u32 = 640 * 480;

/// `--pix-fmt`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PixFmtArg {
    /// yuv444p for cameras smaller than 640x480, yuv420p (LeRobot's default) from there on.
    Auto,
    /// Chroma at half resolution: LeRobot's default.
    Yuv420p,
    /// Chroma at full resolution (AV1 through libaom, since SVT-AV1 encodes 4:2:0 only).
    Yuv444p,
}

/// The pixel format a camera's MP4s are stored in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PixFmt {
    Yuv420p,
    Yuv444p,
}

impl PixFmt {
    /// FFmpeg's name, which LeRobot records as `video.pix_fmt`.
    pub fn as_str(self) -> &'static str {
        match self {
            PixFmt::Yuv420p => "yuv420p",
            PixFmt::Yuv444p => "yuv444p",
        }
    }
}

impl PixFmtArg {
    /// The pixel format of a `width` x `height` camera.
    pub fn resolve(self, width: u32, height: u32) -> PixFmt {
        match self {
            PixFmtArg::Yuv420p => PixFmt::Yuv420p,
            PixFmtArg::Yuv444p => PixFmt::Yuv444p,
            PixFmtArg::Auto if width.saturating_mul(height) < YUV444_BELOW_PIXELS => {
                PixFmt::Yuv444p
            }
            PixFmtArg::Auto => PixFmt::Yuv420p,
        }
    }
}

/// `--video-codec`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum VideoCodec {
    /// AV1 through SVT-AV1 (libsvtav1), LeRobot's default.
    Av1,
    /// H.264 (libx264, else OpenH264).
    H264,
}

impl VideoCodec {
    /// The name LeRobot records in `info.json` (`video.codec`).
    pub fn as_str(self) -> &'static str {
        match self {
            VideoCodec::Av1 => "av1",
            VideoCodec::H264 => "h264",
        }
    }
}

/// The chosen FFmpeg encoders and what the PyAV in use has.
#[derive(Debug, Clone)]
pub struct Backend {
    pub codec: VideoCodec,
    /// FFmpeg's encoder for yuv420p (libsvtav1, libx264, ...).
    encoder_420: String,
    /// FFmpeg's encoder for yuv444p (libaom-av1, libx264), when this PyAV has one.
    encoder_444: Option<String>,
    pub crf: u32,
    pub pix_fmt: PixFmtArg,
    /// PyAV's version.
    pub av_version: String,
}

/// How one camera's MP4s are encoded, as info.json records it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraEncoding {
    /// FFmpeg's encoder name.
    pub encoder: String,
    pub pix_fmt: PixFmt,
    /// The encoder preset LeRobot records (SVT-AV1's 12; none for libaom and H.264).
    pub preset: Option<u32>,
    /// Options beyond LeRobot's structured ones (`video.extra_options`): libaom's speed.
    pub extra_options: serde_json::Value,
}

fn module(py: Python<'_>) -> PyResult<Bound<'_, PyModule>> {
    if let Ok(m) = py.import(MODULE) {
        return Ok(m);
    }
    let code = CString::new(SOURCE)
        .map_err(|e| pyo3::exceptions::PyValueError::new_err(format!("encode_video.py: {e}")))?;
    let file = CString::new("encode_video.py").unwrap_or_default();
    let name = CString::new(MODULE).unwrap_or_default();
    let m = PyModule::from_code(py, &code, &file, &name)?;
    py.import("sys")?.getattr("modules")?.set_item(MODULE, &m)?;
    Ok(m)
}

/// Checks, before anything is written, that PyAV imports and has an encoder for `codec`.
pub fn backend(codec: VideoCodec, crf: u32, pix_fmt: PixFmtArg) -> anyhow::Result<Backend> {
    let imported = python::attach(|py| {
        Ok(python::import(py, "av").map(|m| {
            m.getattr("__version__")
                .and_then(|v| v.extract::<String>())
                .unwrap_or_default()
        }))
    })
    .map_err(|e| anyhow::anyhow!("--video: {e}"))?;
    let av_version = imported.map_err(|e| {
        anyhow::anyhow!(
            "--video encodes through PyAV, which the project venv does not have ({e}); install it with `.venv/bin/pip install -r scripts/requirements.txt` (the `av` pin) or run scripts/setup.sh"
        )
    })?;
    let (encoder, encoder_444, present) = python::attach(|py| {
        let m = module(py)?;
        let encoder: Option<String> = m
            .call_method1("pick_encoder", (codec.as_str(), "yuv420p"))?
            .extract()?;
        let encoder_444: Option<String> = m
            .call_method1("pick_encoder", (codec.as_str(), "yuv444p"))?
            .extract()?;
        let present: String = py
            .import("json")?
            .call_method1("dumps", (m.call_method0("describe")?,))?
            .extract()?;
        Ok((encoder, encoder_444, present))
    })
    .map_err(|e| anyhow::anyhow!("--video: {e}"))?;
    let Some(encoder) = encoder else {
        let wanted = match codec {
            VideoCodec::Av1 => "the libsvtav1 encoder (SVT-AV1)",
            VideoCodec::H264 => "an H.264 encoder (libx264 or libopenh264)",
        };
        bail!(
            "--video-codec {}: the FFmpeg inside PyAV {av_version} has no {wanted} ({present}); install the PyPI wheel of `av` pinned in scripts/requirements.txt (`.venv/bin/pip install -r scripts/requirements.txt`), whose FFmpeg has it, or choose another --video-codec",
            codec.as_str()
        );
    };
    if crf > 63 {
        bail!("--crf {crf}: must be 0..=63 (0 best; LeRobot's default is {DEFAULT_CRF})");
    }
    tracing::info!("--video: FFmpeg encoder {encoder} of PyAV {av_version}");
    Ok(Backend {
        codec,
        encoder_420: encoder,
        encoder_444,
        crf,
        pix_fmt,
        av_version,
    })
}

impl Backend {
    /// `libsvtav1 (PyAV 15.1.0)`, or `libsvtav1 / libaom-av1 (PyAV 15.1.0)` when `--pix-fmt
    /// auto` may use either.
    pub fn describe(&self) -> String {
        let mut names = Vec::new();
        if self.pix_fmt != PixFmtArg::Yuv444p {
            names.push(self.encoder_420.as_str());
        }
        if self.pix_fmt != PixFmtArg::Yuv420p
            && let Some(e) = &self.encoder_444
            && !names.contains(&e.as_str())
        {
            names.push(e);
        }
        format!("{} (PyAV {})", names.join(" / "), self.av_version)
    }

    /// How a `width` x `height` camera is encoded; an error when it needs yuv444p and this
    /// PyAV has no encoder for it.
    pub fn camera(&self, width: u32, height: u32) -> anyhow::Result<CameraEncoding> {
        let pix_fmt = self.pix_fmt.resolve(width, height);
        let encoder = match pix_fmt {
            PixFmt::Yuv420p => self.encoder_420.clone(),
            PixFmt::Yuv444p => match &self.encoder_444 {
                Some(e) => e.clone(),
                None => bail!(
                    "{width}x{height} cameras are stored as yuv444p (--pix-fmt {}), and the FFmpeg inside PyAV {} has no {} encoder for it ({}); install the PyPI wheel of `av` pinned in scripts/requirements.txt, or pass --pix-fmt yuv420p",
                    if self.pix_fmt == PixFmtArg::Auto {
                        "auto: smaller than 640x480"
                    } else {
                        "yuv444p"
                    },
                    self.av_version,
                    self.codec.as_str(),
                    match self.codec {
                        VideoCodec::Av1 => "libaom-av1",
                        VideoCodec::H264 => "libx264",
                    }
                ),
            },
        };
        let preset = (encoder == "libsvtav1").then_some(SVTAV1_PRESET);
        let extra_options = if encoder == "libaom-av1" {
            serde_json::json!({"cpu-used": AOM_CPU_USED, "row-mt": 1})
        } else {
            serde_json::json!({})
        };
        Ok(CameraEncoding {
            encoder,
            pix_fmt,
            preset,
            extra_options,
        })
    }
}

impl VideoEncoder for Backend {
    fn stream(&self, width: u32, height: u32) -> Result<VideoStream, VideoError> {
        let enc = self.camera(width, height)?;
        Ok(VideoStream {
            codec: self.codec.as_str().to_string(),
            pix_fmt: enc.pix_fmt.as_str().to_string(),
            gop: GOP,
            crf: self.crf,
            preset: enc.preset,
            extra_options: enc.extra_options,
            encoder: enc.encoder,
        })
    }

    fn create(
        &self,
        path: &Path,
        fps: f64,
        width: u32,
        height: u32,
    ) -> Result<Box<dyn VideoFile + '_>, VideoError> {
        Ok(Box::new(Mp4::create(path, self, fps, width, height)?))
    }
}

impl VideoFile for Mp4 {
    fn push(&mut self, rgb: &[u8], _frames: usize) -> Result<(), VideoError> {
        Ok(Mp4::push(self, rgb)?)
    }

    fn finish(self: Box<Self>) -> Result<usize, VideoError> {
        Ok(Mp4::finish(*self)?)
    }
}

/// SVT-AV1 3.0 (PyAV 15.1's) takes the whole process down (SIGFPE) on frames narrower than
/// this, so narrower cameras are refused up front.
pub const SVTAV1_MIN_WIDTH: u32 = 32;

/// Checks, before anything is written, that `camera`'s frames can be stored with `backend`.
pub fn check_size(backend: &Backend, camera: &str, width: u32, height: u32) -> anyhow::Result<()> {
    let encoding = backend
        .camera(width, height)
        .with_context(|| format!("camera {camera}"))?;
    if encoding.pix_fmt == PixFmt::Yuv420p && (width % 2 == 1 || height % 2 == 1) {
        bail!(
            "camera {camera}: {width}x{height} frames cannot be stored as yuv420p video (width and height must be even); export with --resize, --pix-fmt yuv444p or without --video"
        );
    }
    if encoding.encoder == "libsvtav1" && width < SVTAV1_MIN_WIDTH {
        bail!(
            "camera {camera}: {width}x{height} frames are too narrow for SVT-AV1 (at least {SVTAV1_MIN_WIDTH} pixels wide); use --video-codec h264, --resize, or no --video"
        );
    }
    Ok(())
}

/// One MP4 being written: RGB frames in, one every 1/fps from time 0. Dropped unfinished
/// (an error elsewhere), it still closes its encoder so no encoder thread outlives it.
pub struct Mp4 {
    obj: Py<PyAny>,
    path: PathBuf,
    width: u32,
    height: u32,
    frames: usize,
    finished: bool,
}

impl Drop for Mp4 {
    fn drop(&mut self) {
        if !self.finished {
            let _ = python::attach(|py| {
                self.obj.bind(py).call_method0("close")?;
                Ok(())
            });
        }
    }
}

impl Mp4 {
    pub fn create(
        path: &Path,
        backend: &Backend,
        fps: f64,
        width: u32,
        height: u32,
    ) -> anyhow::Result<Mp4> {
        check_size(backend, &path.display().to_string(), width, height)?;
        let encoding = backend.camera(width, height)?;
        let obj = python::attach(|py| {
            let kwargs = PyDict::new(py);
            kwargs.set_item("path", path.to_string_lossy().as_ref())?;
            kwargs.set_item("encoder", &encoding.encoder)?;
            kwargs.set_item("pix_fmt", encoding.pix_fmt.as_str())?;
            kwargs.set_item("fps", fps)?;
            kwargs.set_item("width", width)?;
            kwargs.set_item("height", height)?;
            kwargs.set_item("crf", backend.crf)?;
            kwargs.set_item("gop", GOP)?;
            Ok(module(py)?
                .getattr("Encoder")?
                .call((), Some(&kwargs))?
                .unbind())
        })
        .with_context(|| format!("{}: opening the video encoder", path.display()))?;
        Ok(Mp4 {
            obj,
            path: path.to_path_buf(),
            width,
            height,
            frames: 0,
            finished: false,
        })
    }

    /// Encodes `rgb`: whole frames of this file's size, packed RGB8.
    pub fn push(&mut self, rgb: &[u8]) -> anyhow::Result<()> {
        let frame = self.width as usize * self.height as usize * 3;
        if frame == 0 || !rgb.len().is_multiple_of(frame) {
            bail!("{}: a partial frame", self.path.display());
        }
        let count = rgb.len() / frame;
        python::attach(|py| {
            let data = PyBytes::new(py, rgb);
            self.obj.bind(py).call_method1("encode", (data, count))?;
            Ok(())
        })
        .with_context(|| format!("{}: encoding", self.path.display()))?;
        self.frames += count;
        Ok(())
    }

    /// Flushes the encoder and closes the file; returns the frames written.
    pub fn finish(mut self) -> anyhow::Result<usize> {
        self.finished = true;
        python::attach(|py| {
            self.obj.bind(py).call_method0("close")?;
            Ok(())
        })
        .with_context(|| format!("{}: finishing", self.path.display()))?;
        Ok(self.frames)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_stores_cameras_below_640x480_as_yuv444p() {
        assert_eq!(PixFmtArg::Auto.resolve(160, 120), PixFmt::Yuv444p);
        assert_eq!(PixFmtArg::Auto.resolve(320, 240), PixFmt::Yuv444p);
        assert_eq!(PixFmtArg::Auto.resolve(640, 480), PixFmt::Yuv420p);
        assert_eq!(PixFmtArg::Auto.resolve(1280, 720), PixFmt::Yuv420p);
        assert_eq!(PixFmtArg::Yuv420p.resolve(160, 120), PixFmt::Yuv420p);
        assert_eq!(PixFmtArg::Yuv444p.resolve(1280, 720), PixFmt::Yuv444p);
    }
}
