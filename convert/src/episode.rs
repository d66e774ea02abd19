//! Building steps of one episode: state, delta-pose actions, no-op filter.
//!
//! The input is a [`RawEpisode`]: frames already aligned to the third-view clock, each with an
//! end-effector pose, a gripper value (0 open..1 closed) and one encoded image per camera. The
//! MCAP and bag readers get there through [`crate::align`]; readers whose data is already per
//! step (LIBERO HDF5) build a `RawEpisode` directly and hand it to
//! [`crate::pipeline::Source::Episodes`].
//!
//! State and action follow docs/format.md: `state = [x, y, z, qx, qy, qz, qw, gripper]`,
//! `a_t = pose_{t+1} (-) pose_t` (position difference in the base frame, rotation difference as
//! axis-angle) with the gripper command `gripper_{t+1}`; the last step repeats a zero motion
//! with the final gripper command. The no-op filter drops a step whose `|a[0..6]| < 1e-4` and
//! whose gripper command equals the previous kept step's; actions are then recomputed over the
//! kept steps, so `a_t = pose_{t+1} (-) pose_t` holds in the dataset exactly.

use std::path::PathBuf;

use tracekit_schema::{CameraMeta, CameraTiming, EncodedImage, Episode, Pose, Step};

use crate::error::{Error, ImageProblem, Result, ValueProblem};
use crate::messages::RawPose;

/// Norm below which a step's motion counts as none (docs/format.md).
pub const NOOP_THRESHOLD: f64 = 1e-4;

/// Gripper commands closer than this (on the 0 open..1 closed scale) count as equal in the no-op
/// filter: a gripper stream sampled off the camera clock is interpolated, and that alone must not
/// make a paused step look like a new command.
pub const GRIPPER_EQUAL_TOLERANCE: f64 = 0.01;

/// One frame of an episode, aligned to the third-view camera.
#[derive(Debug, Clone, PartialEq)]
pub struct RawFrame {
    /// The third-view frame's stamp on the recording clock.
    pub time_ns: i64,
    /// Encoded image (JPEG/PNG) per camera, in the order of [`RawEpisode::cameras`].
    pub images: Vec<Vec<u8>>,
    /// End-effector pose in the base frame at `time_ns` (validated when the episode is built).
    pub pose: RawPose,
    /// Gripper state, 0 open .. 1 closed.
    pub gripper: f64,
    /// Optional joint positions.
    pub joints: Option<Vec<f32>>,
}

/// One demonstration with its frames aligned, ready for [`build_episode`].
#[derive(Debug, Clone, PartialEq)]
pub struct RawEpisode {
    /// The file the episode came from (errors name it).
    pub path: PathBuf,
    /// Unique name of the episode across runs (resume skips sources already in the dataset):
    /// the recording's path, or `path#demo_3` when one file holds several episodes.
    pub source: String,
    /// Language label of the task.
    pub task: String,
    /// Group of the task (a scene, a suite); may be empty.
    pub group: String,
    /// `Some(false)` for a demo flagged as failed; `None` when the recording does not say.
    pub success: Option<bool>,
    /// Cameras in image order; the first with role ThirdView is the reference.
    pub cameras: Vec<CameraMeta>,
    /// Frame rate of the reference camera.
    pub fps: f64,
    /// Names of [`RawFrame::joints`], when frames carry joints.
    pub joint_names: Option<Vec<String>>,
    /// The aligned frames, in time order.
    pub frames: Vec<RawFrame>,
    /// Third-view frames that alignment dropped (for the summary).
    pub dropped_frames: usize,
    /// Per camera, its measured rate and largest matched offset; empty for per-step data,
    /// whose frames are synchronous by construction (then every camera is at `fps`, offset 0).
    pub camera_timing: Vec<CameraTiming>,
}

/// Options of [`build_episode`].
#[derive(Debug, Clone)]
pub struct EpisodeOptions {
    keep_noops: bool,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        Self::new()
    }
}

impl EpisodeOptions {
    /// Options with the no-op filter on.
    pub fn new() -> Self {
        Self { keep_noops: false }
    }

    /// Keep steps the no-op filter would drop.
    pub fn keep_noops(mut self, keep: bool) -> Self {
        self.keep_noops = keep;
        self
    }
}

/// An episode ready to write, with what the filters removed.
#[derive(Debug, Clone)]
pub struct BuiltEpisode {
    /// The steps, actions and images.
    pub episode: Episode,
    /// Steps the no-op filter removed.
    pub noops_removed: usize,
    /// Cameras, frame rate and joint names of the episode (for `dataset.json`).
    pub cameras: Vec<CameraMeta>,
    /// Frame rate of the reference camera.
    pub fps: f64,
    /// Names of the joints in `observation.joints`, when the frames carry joints.
    pub joint_names: Option<Vec<String>>,
    /// For each step, the index of the [`RawFrame`] it was built from.
    pub kept: Vec<usize>,
    /// Per camera, its measured rate and largest matched offset (for `dataset.json`).
    pub camera_timing: Vec<CameraTiming>,
}

/// The action from one state to the next: 6 motion components and the gripper command.
pub fn action_between(from: &Pose, to: &Pose, gripper_cmd: f64) -> [f64; 7] {
    let d = from.delta_to(to).to_array();
    [d[0], d[1], d[2], d[3], d[4], d[5], gripper_cmd]
}

fn actions(poses: &[Pose], grippers: &[f64]) -> Vec<[f64; 7]> {
    let n = poses.len();
    (0..n)
        .map(|i| {
            if i + 1 < n {
                action_between(&poses[i], &poses[i + 1], grippers[i + 1])
            } else {
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, grippers[i]]
            }
        })
        .collect()
}

/// Indices of the steps the no-op filter keeps (docs/format.md): a step whose motion norm is below
/// [`NOOP_THRESHOLD`] and whose gripper command equals the previous kept step's (within
/// [`GRIPPER_EQUAL_TOLERANCE`]) is dropped.
/// The first step is always kept, and so is the last: its zero motion is the episode's end by
/// construction, not a pause.
pub fn noop_keep_mask(actions: &[[f64; 7]]) -> Vec<bool> {
    let mut keep = Vec::with_capacity(actions.len());
    let mut last_cmd: Option<f64> = None;
    for (i, a) in actions.iter().enumerate() {
        let motion = a[..6].iter().map(|v| v * v).sum::<f64>().sqrt();
        let cmd = a[6];
        let is_noop = i + 1 < actions.len()
            && motion < NOOP_THRESHOLD
            && last_cmd.is_some_and(|last| (cmd - last).abs() <= GRIPPER_EQUAL_TOLERANCE);
        keep.push(!is_noop);
        if !is_noop {
            last_cmd = Some(cmd);
        }
    }
    keep
}

/// Validate a raw pose (finite, unit quaternion) into a schema pose.
pub fn checked_pose(raw: &RawPose) -> std::result::Result<Pose, ValueProblem> {
    if raw
        .position
        .iter()
        .chain(raw.orientation.iter())
        .any(|v| !v.is_finite())
    {
        return Err(ValueProblem::PoseNotFinite {
            pose: Box::new(*raw),
        });
    }
    Pose::from_xyz_xyzw(raw.position, raw.orientation).map_err(|e| ValueProblem::Pose(Box::new(e)))
}

/// Turn aligned frames into an episode of steps (state, action, filters).
pub fn build_episode(raw: RawEpisode, options: &EpisodeOptions) -> Result<BuiltEpisode> {
    let mut poses = Vec::with_capacity(raw.frames.len());
    let mut grippers = Vec::with_capacity(raw.frames.len());
    for f in &raw.frames {
        let pose = checked_pose(&f.pose).map_err(|problem| Error::BadValue {
            path: raw.path.clone(),
            topic: "end-effector pose".into(),
            time_ns: f.time_ns,
            problem,
        })?;
        if !f.gripper.is_finite() {
            return Err(Error::BadValue {
                path: raw.path.clone(),
                topic: "gripper".into(),
                time_ns: f.time_ns,
                problem: ValueProblem::Gripper { value: f.gripper },
            });
        }
        poses.push(pose);
        grippers.push(f.gripper.clamp(0.0, 1.0));
    }
    for w in raw.frames.windows(2) {
        if w[1].time_ns <= w[0].time_ns {
            return Err(Error::NonMonotonic {
                path: raw.path.clone(),
                topic: "third-view frames".into(),
                time_ns: w[1].time_ns,
                previous_ns: w[0].time_ns,
            });
        }
    }

    let keep = if options.keep_noops {
        vec![true; poses.len()]
    } else {
        noop_keep_mask(&actions(&poses, &grippers))
    };
    let noops_removed = keep.iter().filter(|k| !**k).count();

    let mut kept_frames = Vec::new();
    let mut kept_poses = Vec::new();
    let mut kept_grippers = Vec::new();
    let mut kept = Vec::new();
    for (i, (((frame, pose), gripper), keep)) in raw
        .frames
        .into_iter()
        .zip(poses)
        .zip(grippers)
        .zip(keep)
        .enumerate()
    {
        if keep {
            kept.push(i);
            kept_frames.push(frame);
            kept_poses.push(pose);
            kept_grippers.push(gripper);
        }
    }
    if kept_frames.len() < 2 {
        return Err(Error::TooShort {
            path: raw.path,
            steps: kept_frames.len(),
        });
    }
    let kept_actions = actions(&kept_poses, &kept_grippers);
    let start_time_ns = kept_frames[0].time_ns;
    let steps = kept_frames
        .into_iter()
        .zip(kept_poses.iter().zip(kept_grippers.iter()))
        .zip(kept_actions)
        .map(|((frame, (pose, gripper)), action)| {
            let p = pose.xyz();
            let q = pose.xyzw();
            Step {
                timestamp: (frame.time_ns - start_time_ns) as f64 * 1e-9,
                time_ns: frame.time_ns,
                images: frame
                    .images
                    .into_iter()
                    .map(|bytes| EncodedImage { bytes, path: None })
                    .collect(),
                state: [
                    p[0] as f32,
                    p[1] as f32,
                    p[2] as f32,
                    q[0] as f32,
                    q[1] as f32,
                    q[2] as f32,
                    q[3] as f32,
                    *gripper as f32,
                ],
                action: action.map(|v| v as f32),
                joints: frame.joints,
            }
        })
        .collect();
    let camera_timing = if raw.camera_timing.is_empty() {
        raw.cameras
            .iter()
            .map(|c| CameraTiming {
                camera: c.name.clone(),
                rate_hz_min: raw.fps,
                rate_hz_max: raw.fps,
                max_offset_ms: 0.0,
            })
            .collect()
    } else {
        raw.camera_timing
    };
    Ok(BuiltEpisode {
        episode: Episode {
            task: raw.task,
            group: raw.group,
            success: raw.success.unwrap_or(true),
            source: raw.source,
            start_time_ns,
            steps,
        },
        noops_removed,
        cameras: raw.cameras,
        fps: raw.fps,
        joint_names: raw.joint_names,
        kept,
        camera_timing,
    })
}

/// How raw (`sensor_msgs/Image`) frames are encoded; compressed frames are stored as they are.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImageCodec {
    /// PNG, lossless.
    #[default]
    Png,
    /// JPEG with a quality 1..=100.
    Jpeg(u8),
}

impl ImageCodec {
    /// The dataset encoding name (`"png"` / `"jpeg"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Png => "png",
            Self::Jpeg(_) => "jpeg",
        }
    }
}

/// The encoding (`"jpeg"` / `"png"`) of compressed image bytes, from the ROS format string or
/// the bytes' magic number.
pub fn compressed_encoding(format: &str, data: &[u8]) -> Option<&'static str> {
    if data.starts_with(&[0xff, 0xd8, 0xff]) {
        return Some("jpeg");
    }
    if data.starts_with(b"\x89PNG") {
        return Some("png");
    }
    let f = format.to_ascii_lowercase();
    if f.contains("png") {
        Some("png")
    } else if f.contains("jpeg") || f.contains("jpg") {
        Some("jpeg")
    } else {
        None
    }
}

/// Encode a raw image (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`, `mono16`) once, as PNG or JPEG.
pub fn encode_raw_image(
    img: &crate::messages::Image,
    codec: ImageCodec,
) -> std::result::Result<Vec<u8>, ImageProblem> {
    use image::{DynamicImage, ImageBuffer, Luma, Rgb, Rgba};
    let h = img.height as usize;
    let (row, step) = raw_layout(img)?;
    // Rows without padding (ROS 1 and some drivers leave trailing bytes).
    let mut packed = Vec::with_capacity(row * h);
    for y in 0..h {
        packed.extend_from_slice(&img.data[y * step..y * step + row]);
    }
    let (wu, hu) = (img.width, img.height);
    let bad = || ImageProblem::SizeMismatch;
    let dynamic = match img.encoding.as_str() {
        "rgb8" | "8UC3" => DynamicImage::ImageRgb8(
            ImageBuffer::<Rgb<u8>, _>::from_raw(wu, hu, packed).ok_or_else(bad)?,
        ),
        "bgr8" => {
            for px in packed.chunks_exact_mut(3) {
                px.swap(0, 2);
            }
            DynamicImage::ImageRgb8(
                ImageBuffer::<Rgb<u8>, _>::from_raw(wu, hu, packed).ok_or_else(bad)?,
            )
        }
        "rgba8" | "8UC4" => DynamicImage::ImageRgba8(
            ImageBuffer::<Rgba<u8>, _>::from_raw(wu, hu, packed).ok_or_else(bad)?,
        ),
        "bgra8" => {
            for px in packed.chunks_exact_mut(4) {
                px.swap(0, 2);
            }
            DynamicImage::ImageRgba8(
                ImageBuffer::<Rgba<u8>, _>::from_raw(wu, hu, packed).ok_or_else(bad)?,
            )
        }
        "mono8" | "8UC1" => DynamicImage::ImageLuma8(
            ImageBuffer::<Luma<u8>, _>::from_raw(wu, hu, packed).ok_or_else(bad)?,
        ),
        _ => {
            let values: Vec<u16> = packed
                .chunks_exact(2)
                .map(|b| {
                    if img.is_bigendian {
                        u16::from_be_bytes([b[0], b[1]])
                    } else {
                        u16::from_le_bytes([b[0], b[1]])
                    }
                })
                .collect();
            DynamicImage::ImageLuma16(
                ImageBuffer::<Luma<u16>, _>::from_raw(wu, hu, values).ok_or_else(bad)?,
            )
        }
    };
    let mut out = std::io::Cursor::new(Vec::new());
    match codec {
        ImageCodec::Png => dynamic
            .write_to(&mut out, image::ImageFormat::Png)
            .map_err(|e| ImageProblem::Encode(Box::new(e)))?,
        ImageCodec::Jpeg(quality) => {
            // JPEG has no alpha and no 16-bit samples.
            let rgb: DynamicImage = match dynamic {
                DynamicImage::ImageLuma16(_) | DynamicImage::ImageLuma8(_) => {
                    DynamicImage::ImageLuma8(dynamic.to_luma8())
                }
                other => DynamicImage::ImageRgb8(other.to_rgb8()),
            };
            let encoder =
                image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100));
            rgb.write_with_encoder(encoder)
                .map_err(|e| ImageProblem::Encode(Box::new(e)))?;
        }
    }
    Ok(out.into_inner())
}

/// Bytes per packed row and per stored row of a raw image, checked against its buffer: the
/// test an image passes before it can be encoded.
pub fn raw_layout(
    img: &crate::messages::Image,
) -> std::result::Result<(usize, usize), ImageProblem> {
    let (w, h) = (img.width as usize, img.height as usize);
    let channels_bytes: (usize, usize) = match img.encoding.as_str() {
        "rgb8" | "bgr8" | "8UC3" => (3, 1),
        "rgba8" | "bgra8" | "8UC4" => (4, 1),
        "mono8" | "8UC1" => (1, 1),
        "mono16" | "16UC1" => (1, 2),
        other => {
            return Err(ImageProblem::RawEncoding {
                encoding: other.to_string(),
            });
        }
    };
    let row = w * channels_bytes.0 * channels_bytes.1;
    let step = if img.step == 0 {
        row
    } else {
        img.step as usize
    };
    if step < row || img.data.len() < step * h.saturating_sub(1) + row || w == 0 || h == 0 {
        return Err(ImageProblem::RawBuffer {
            width: img.width,
            height: img.height,
            encoding: img.encoding.clone(),
            step: img.step,
            needed: step * h.saturating_sub(1) + row,
            found: img.data.len(),
        });
    }
    Ok((row, step))
}

/// Width and height of encoded image bytes, read from the header only.
pub fn encoded_dimensions(data: &[u8]) -> Option<(u32, u32)> {
    image::ImageReader::new(std::io::Cursor::new(data))
        .with_guessed_format()
        .ok()?
        .into_dimensions()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t: i64, x: f64, g: f64) -> RawFrame {
        RawFrame {
            time_ns: t,
            images: vec![vec![1, 2, 3]],
            pose: RawPose {
                position: [x, 0.0, 0.5],
                orientation: [0.0, 0.0, 0.0, 1.0],
            },
            gripper: g,
            joints: None,
        }
    }

    fn raw(frames: Vec<RawFrame>) -> RawEpisode {
        RawEpisode {
            path: "ep.mcap".into(),
            source: "ep.mcap".into(),
            task: "poke the lion".into(),
            group: String::new(),
            success: None,
            cameras: vec![],
            fps: 30.0,
            joint_names: None,
            frames,
            dropped_frames: 0,
            camera_timing: Vec::new(),
        }
    }

    #[test]
    fn actions_are_deltas_to_the_next_step() {
        let frames = (0..4)
            .map(|i| frame(i * 10, i as f64 * 0.01, 0.0))
            .collect();
        let built = build_episode(raw(frames), &EpisodeOptions::new()).unwrap();
        let steps = &built.episode.steps;
        assert_eq!(steps.len(), 4);
        assert!((steps[0].action[0] - 0.01).abs() < 1e-6);
        assert_eq!(steps[3].action[..6], [0.0; 6]);
        assert_eq!(steps[2].state[0], 0.02);
        assert_eq!(steps[1].timestamp, 1e-8);
        assert_eq!(built.episode.start_time_ns, 0);
    }

    #[test]
    fn pauses_are_removed_and_actions_recomputed() {
        // moves, pauses 3 frames, moves again
        let xs = [0.0, 0.01, 0.02, 0.02, 0.02, 0.02, 0.03, 0.04];
        let frames = xs
            .iter()
            .enumerate()
            .map(|(i, x)| frame(i as i64, *x, 0.0))
            .collect();
        let built = build_episode(raw(frames), &EpisodeOptions::new()).unwrap();
        assert_eq!(built.noops_removed, 3);
        let steps = &built.episode.steps;
        assert_eq!(steps.len(), 5);
        for w in steps.windows(2) {
            let dx = w[1].state[0] - w[0].state[0];
            assert!((w[0].action[0] - dx).abs() < 1e-6);
        }
        let frames: Vec<RawFrame> = xs
            .iter()
            .enumerate()
            .map(|(i, x)| frame(i as i64, *x, 0.0))
            .collect();
        let kept = build_episode(raw(frames), &EpisodeOptions::new().keep_noops(true)).unwrap();
        assert_eq!(kept.noops_removed, 0);
        assert_eq!(kept.episode.steps.len(), 8);
    }

    #[test]
    fn a_gripper_change_is_not_a_noop() {
        let frames = vec![
            frame(0, 0.0, 0.0),
            frame(1, 0.0, 0.0),
            frame(2, 0.0, 1.0),
            frame(3, 0.0, 1.0),
        ];
        // step 0 cmd = g1 = 0 (kept, first); step 1 cmd = g2 = 1 (kept: command changes);
        // step 2 cmd = g3 = 1 (no motion, same command: dropped); step 3 is the last (kept).
        let built = build_episode(raw(frames), &EpisodeOptions::new()).unwrap();
        assert_eq!(built.noops_removed, 1);
        assert_eq!(built.episode.steps[1].action[6], 1.0);
    }

    #[test]
    fn raw_images_encode_once_and_keep_their_pixels() {
        use crate::messages::Image;
        // 2x2 bgr8 with a padded step of 8 bytes per row
        let mut data = vec![0u8; 16];
        data[0..3].copy_from_slice(&[1, 2, 3]); // pixel (0,0) as b,g,r
        data[8..11].copy_from_slice(&[4, 5, 6]); // pixel (0,1)
        let img = Image {
            width: 2,
            height: 2,
            encoding: "bgr8".into(),
            step: 8,
            data,
            ..Image::default()
        };
        let png = encode_raw_image(&img, ImageCodec::Png).unwrap();
        assert_eq!(compressed_encoding("", &png), Some("png"));
        let back = image::load_from_memory(&png).unwrap().to_rgb8();
        assert_eq!(back.get_pixel(0, 0).0, [3, 2, 1]);
        assert_eq!(back.get_pixel(0, 1).0, [6, 5, 4]);
        assert_eq!(encoded_dimensions(&png), Some((2, 2)));
        let jpg = encode_raw_image(&img, ImageCodec::Jpeg(90)).unwrap();
        assert_eq!(compressed_encoding("", &jpg), Some("jpeg"));
        let mono16 = Image {
            width: 1,
            height: 1,
            encoding: "mono16".into(),
            step: 2,
            data: vec![0x34, 0x12],
            ..Image::default()
        };
        let png = encode_raw_image(&mono16, ImageCodec::Png).unwrap();
        let back = image::load_from_memory(&png).unwrap().to_luma16();
        assert_eq!(back.get_pixel(0, 0).0, [0x1234]);
        let short = Image {
            data: vec![0; 3],
            ..img
        };
        assert!(encode_raw_image(&short, ImageCodec::Png).is_err());
    }

    #[test]
    fn gripper_interpolation_jitter_is_not_a_command() {
        let frames = vec![
            frame(0, 0.0, 0.30),
            frame(1, 0.01, 0.300),
            frame(2, 0.01, 0.305),
            frame(3, 0.01, 0.305),
            frame(4, 0.01, 0.5),
            frame(5, 0.02, 0.5),
        ];
        // step 1 (cmd 0.305, previous kept cmd 0.300) and step 2 (cmd 0.305) are pauses;
        // step 3's command 0.5 is a real change.
        let built = build_episode(raw(frames), &EpisodeOptions::new()).unwrap();
        assert_eq!(built.noops_removed, 2);
        let kept: Vec<i64> = built.episode.steps.iter().map(|s| s.time_ns).collect();
        assert_eq!(kept, vec![0, 3, 4, 5]);
    }

    #[test]
    fn bad_values_name_the_time() {
        let mut frames: Vec<RawFrame> = (0..3).map(|i| frame(i, i as f64, 0.0)).collect();
        frames[1].pose.position[1] = f64::NAN;
        let err = build_episode(raw(frames), &EpisodeOptions::new()).unwrap_err();
        assert!(matches!(err, Error::BadValue { time_ns: 1, .. }), "{err}");
        let err = build_episode(raw(vec![frame(0, 0.0, 0.0)]), &EpisodeOptions::new()).unwrap_err();
        assert!(matches!(err, Error::TooShort { steps: 1, .. }), "{err}");
        let frames = vec![frame(5, 0.0, 0.0), frame(5, 0.1, 0.0)];
        let err = build_episode(raw(frames), &EpisodeOptions::new()).unwrap_err();
        assert!(matches!(err, Error::NonMonotonic { .. }), "{err}");
    }
}
