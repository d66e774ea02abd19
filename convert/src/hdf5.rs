//! LIBERO / robomimic HDF5 demonstrations, read and written in pure Rust (`hdf5-pure`: no
//! system libhdf5).
//!
//! # Reading
//! The LIBERO layout, one episode per demo at the file's control frequency (20 Hz for LIBERO):
//!
//! ```text
//! data/                       attrs: problem_info (JSON with language_instruction), env_args / env_info (JSON)
//!   demo_N/                   attrs: model_file (MJCF XML with the agentview camera)
//!     obs/agentview_rgb       uint8 (T, H, W, 3)   the third view, stored upside down
//!     obs/eye_in_hand_rgb     uint8 (T, H, W, 3)   the wrist camera (optional)
//!     obs/ee_pos              f64 (T, 3)           end-effector position, world frame
//!     obs/ee_ori              f64 (T, 3)           axis-angle (or (T, 4) quaternion xyzw)
//!     obs/gripper_states      f64 (T, 2)           finger joint positions
//!     obs/joint_states        f64 (T, 7)           (optional)
//!     actions (T, 7), dones (T,), rewards (T,)
//! ```
//!
//! robomimic names (`agentview_image`, `robot0_eye_in_hand_image`, `robot0_eef_pos`,
//! `robot0_eef_quat`, `robot0_gripper_qpos`, `robot0_joint_pos`) are read too. The task is
//! the `language_instruction` of `problem_info`, else taken from the file name the way LIBERO
//! names its files (`KITCHEN_SCENE3_turn_on_the_stove_demo.hdf5` -> "turn on the stove", group
//! `kitchen_scene3`). A demo whose `dones` never reaches 1 is a failed demo (dropped by the
//! core's success filter unless `--keep-failed`). The third view's calibration comes from the
//! `agentview` camera of `model_file` ([`crate::mjcf`]), with the flip the stored frames carry
//! ([`ImageFlip::Vertical`] by default, [`LiberoOptions::flip`] to change it).
//!
//! Entry points: [`open_episodes`] (an iterator of [`RawEpisode`]s for
//! [`crate::pipeline::Source::Episodes`]), the [`Hdf5Reader`] for the pipeline, and
//! [`demo_model_xml`] / [`agentview_camera`] for the calibration alone.
//!
//! # Writing (used by `tracekit synth --format libero`)
//! ```text
//! LiberoWriter::create(path: &Path, options: LiberoWriteOptions) -> Result<LiberoWriter>
//! LiberoWriteOptions::new(language_instruction).camera(third_view: Camera /* with base_from_camera */).fps(f64)
//! writer.write_demo(&LiberoDemo { steps: Vec<LiberoStep>, success: bool, camera: Option<Camera> })
//!     -> Result<usize /* demo index */>   // camera: this demo's, when it differs from the writer's
//! LiberoStep { ee_pose: Pose, gripper: f64 /* 0 open..1 closed */, joints: Vec<f64>, action: [f64; 7],
//!              agentview: image::RgbImage, eye_in_hand: image::RgbImage }  // images as the pinhole forms them
//! writer.finish() -> Result<()>     // temp file, then rename
//! ```
//! The writer stores the images upside down as LIBERO does, `ee_ori` as axis-angle,
//! `gripper_states` as `[q, -q]` with `q = 0.04 (1 - gripper)` m, `dones`/`rewards` 1 on the
//! last step of a successful demo, and an MJCF `model_file` whose `agentview` camera is the
//! given calibration (square pixels, centred principal point).

use std::path::{Path, PathBuf};

use hdf5_pure::{AttrValue, FileBuilder, GroupBuilder};
use nalgebra::{UnitQuaternion, Vector3};
use rayon::prelude::*;
use tracekit_schema::{Camera, CameraMeta, CameraRole, ImageFlip, Pose};

use crate::episode::{ImageCodec, RawEpisode, RawFrame, encode_raw_image};
use crate::error::{
    DatasetProblem, Error, Hdf5Problem, ImageProblem, LiberoWriteProblem, ReadProblem, Result,
};
use crate::messages::{Header, Image, RawPose};
use crate::mjcf;
use crate::pipeline::{Reader, Source, source_name};
use crate::profile::Profile;

/// LIBERO's control frequency, used when the file does not say.
pub const DEFAULT_FPS: f64 = 20.0;
/// The Panda finger travel: each finger moves 0 (closed) .. 0.04 m (open).
pub const FINGER_OPEN_M: f64 = 0.04;
/// The MJCF camera that is the third view.
pub const AGENTVIEW: &str = "agentview";

const THIRD_VIEW_KEYS: [&str; 2] = ["agentview_rgb", "agentview_image"];
const WRIST_KEYS: [&str; 2] = ["eye_in_hand_rgb", "robot0_eye_in_hand_image"];
const POS_KEYS: [&str; 2] = ["ee_pos", "robot0_eef_pos"];
const ORI_KEYS: [&str; 2] = ["ee_ori", "robot0_eef_quat"];
const GRIPPER_KEYS: [&str; 2] = ["gripper_states", "robot0_gripper_qpos"];
const JOINT_KEYS: [&str; 2] = ["joint_states", "robot0_joint_pos"];

fn read_err(path: &Path, problem: Hdf5Problem) -> Error {
    Error::Read {
        path: path.to_path_buf(),
        problem: ReadProblem::Hdf5(problem),
    }
}

fn dataset_err(path: &Path, dataset: &str, problem: DatasetProblem) -> Error {
    Error::Read {
        path: path.to_path_buf(),
        problem: ReadProblem::Hdf5Dataset {
            dataset: dataset.to_string(),
            problem,
        },
    }
}

fn write_err(path: &Path, problem: LiberoWriteProblem) -> Error {
    Error::LiberoWrite {
        path: path.to_path_buf(),
        problem,
    }
}

/// Options of the LIBERO reader.
#[derive(Debug, Clone)]
pub struct LiberoOptions {
    flip: ImageFlip,
    fps: Option<f64>,
    codec: ImageCodec,
    task: Option<String>,
    group: Option<String>,
}

impl Default for LiberoOptions {
    fn default() -> Self {
        Self::new()
    }
}

impl LiberoOptions {
    /// Frames flipped vertically (as LIBERO stores them), the file's control frequency (else
    /// 20 Hz), PNG for re-encoded frames, the task from the file.
    pub fn new() -> Self {
        Self {
            flip: ImageFlip::Vertical,
            fps: None,
            codec: ImageCodec::Png,
            task: None,
            group: None,
        }
    }

    /// How the stored frames relate to the pinhole image (LIBERO's renders: `Vertical`; files
    /// re-saved rotated by 180 degrees, as OpenVLA's preprocessing does: `Both`).
    pub fn flip(mut self, flip: ImageFlip) -> Self {
        self.flip = flip;
        self
    }

    /// The frame rate, overriding the file's control frequency.
    pub fn fps(mut self, fps: f64) -> Self {
        self.fps = Some(fps);
        self
    }

    /// How frames are encoded into the dataset (PNG by default: LIBERO frames are raw pixels).
    pub fn codec(mut self, codec: ImageCodec) -> Self {
        self.codec = codec;
        self
    }

    /// A fixed task label, overriding `problem_info` and the file name.
    pub fn task(mut self, task: impl Into<String>) -> Self {
        self.task = Some(task.into());
        self
    }

    /// The task group written to tasks.parquet.
    pub fn group(mut self, group: impl Into<String>) -> Self {
        self.group = Some(group.into());
        self
    }
}

fn open_file(path: &Path) -> Result<hdf5_pure::File> {
    if !path.is_file() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        ));
    }
    hdf5_pure::File::open(path).map_err(|e| read_err(path, Hdf5Problem::NotHdf5(Box::new(e))))
}

fn attr_string(value: &AttrValue) -> Option<String> {
    match value {
        AttrValue::String(s) | AttrValue::AsciiString(s) | AttrValue::VarLenString(s) => {
            Some(s.clone())
        }
        AttrValue::StringSized { value, .. } | AttrValue::AsciiStringSized { value, .. } => {
            Some(value.clone())
        }
        AttrValue::U8Array(b) => String::from_utf8(b.clone()).ok(),
        _ => None,
    }
}

/// The demo groups of `data`, in numeric order (`demo_2` before `demo_10`).
fn demo_names(path: &Path, file: &hdf5_pure::File) -> Result<Vec<String>> {
    let data = file
        .group("data")
        .map_err(|e| read_err(path, Hdf5Problem::NoDataGroup(Box::new(e))))?;
    let mut names = data
        .groups()
        .map_err(|e| read_err(path, Hdf5Problem::ListDemos(Box::new(e))))?;
    names.retain(|n| n.starts_with("demo"));
    names.sort_by_key(|n| {
        let digits: String = n.chars().filter(char::is_ascii_digit).collect();
        (digits.parse::<u64>().unwrap_or(u64::MAX), n.clone())
    });
    if names.is_empty() {
        return Err(read_err(path, Hdf5Problem::NoDemos));
    }
    Ok(names)
}

/// The MJCF XML of a demo's `model_file` attribute, if it has one (robosuite and LIBERO store
/// it on each demo group).
pub fn demo_model_xml(path: &Path, demo: &str) -> Result<Option<String>> {
    let file = open_file(path)?;
    let group = file.group(&format!("data/{demo}")).map_err(|source| {
        read_err(
            path,
            Hdf5Problem::NoDemo {
                demo: demo.to_string(),
                source: Box::new(source),
            },
        )
    })?;
    let attrs = group.attrs().map_err(|source| {
        read_err(
            path,
            Hdf5Problem::Attributes {
                group: format!("data/{demo}"),
                source: Box::new(source),
            },
        )
    })?;
    Ok(attrs.get("model_file").and_then(attr_string))
}

/// The `agentview` camera of a demo's model, for frames of `width` x `height` stored with `flip`.
pub fn agentview_camera(
    path: &Path,
    demo: &str,
    width: u32,
    height: u32,
    flip: ImageFlip,
) -> Result<Camera> {
    let xml = demo_model_xml(path, demo)?.ok_or_else(|| {
        read_err(
            path,
            Hdf5Problem::NoModelFile {
                demo: demo.to_string(),
            },
        )
    })?;
    let cam = mjcf::find_camera(&xml, AGENTVIEW).map_err(|source| {
        read_err(
            path,
            Hdf5Problem::Model {
                demo: demo.to_string(),
                source: Box::new(source),
            },
        )
    })?;
    Ok(cam.to_camera(width, height, flip))
}

/// The task label and group LIBERO's file names carry: `[SCENE_PREFIX_]words_of_the_task_demo`.
pub fn task_from_file_name(path: &Path) -> (String, String) {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let stem = stem.strip_suffix("_demo").unwrap_or(&stem);
    // The scene prefix is the upper-case part ending in SCENE<n> (KITCHEN_SCENE3_, LIVING_ROOM_SCENE2_).
    let mut group = String::new();
    let mut rest = stem;
    if let Some(idx) = stem.find("SCENE") {
        let after = &stem[idx + 5..];
        let digits = after.chars().take_while(char::is_ascii_digit).count();
        let prefix_end = idx + 5 + digits;
        let prefix = &stem[..prefix_end];
        if digits > 0
            && prefix
                .chars()
                .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
            && stem[prefix_end..].starts_with('_')
        {
            group = prefix.to_ascii_lowercase();
            rest = &stem[prefix_end + 1..];
        }
    }
    (rest.replace('_', " ").trim().to_string(), group)
}

fn data_attrs(
    path: &Path,
    file: &hdf5_pure::File,
) -> Result<std::collections::HashMap<String, AttrValue>> {
    file.group("data")
        .and_then(|g| g.attrs())
        .map_err(|source| {
            read_err(
                path,
                Hdf5Problem::Attributes {
                    group: "data/".into(),
                    source: Box::new(source),
                },
            )
        })
}

/// The file's control frequency from `env_args` / `env_info` JSON (`control_freq`), if any.
fn control_freq(attrs: &std::collections::HashMap<String, AttrValue>) -> Option<f64> {
    for key in ["env_args", "env_info"] {
        let text = attrs.get(key).and_then(attr_string)?;
        let json: serde_json::Value = serde_json::from_str(&text).ok()?;
        let found = json
            .pointer("/env_kwargs/control_freq")
            .or_else(|| json.get("control_freq"))
            .and_then(serde_json::Value::as_f64);
        if let Some(f) = found.filter(|f| *f > 0.0 && f.is_finite()) {
            return Some(f);
        }
    }
    None
}

/// The LIBERO file opened for reading: task, frame rate, demos.
pub struct LiberoFile {
    path: PathBuf,
    file: hdf5_pure::File,
    source: String,
    demos: Vec<String>,
    task: String,
    group: String,
    fps: f64,
    options: LiberoOptions,
}

impl std::fmt::Debug for LiberoFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiberoFile")
            .field("path", &self.path)
            .field("demos", &self.demos)
            .field("task", &self.task)
            .field("fps", &self.fps)
            .finish()
    }
}

impl LiberoFile {
    /// Open `path` and read its task and frame rate.
    pub fn open(path: &Path, options: LiberoOptions) -> Result<Self> {
        let file = open_file(path)?;
        let demos = demo_names(path, &file)?;
        let attrs = data_attrs(path, &file)?;
        let (name_task, name_group) = task_from_file_name(path);
        let info_task = attrs
            .get("problem_info")
            .and_then(attr_string)
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
            .and_then(|j| {
                j.get("language_instruction")
                    .and_then(|v| v.as_str())
                    .map(|s| s.trim().to_string())
            })
            .filter(|s| !s.is_empty());
        let task = options.task.clone().or(info_task).unwrap_or(name_task);
        if task.is_empty() {
            return Err(read_err(path, Hdf5Problem::NoTask));
        }
        let group = options.group.clone().unwrap_or(name_group);
        let fps = options
            .fps
            .or_else(|| control_freq(&attrs))
            .unwrap_or(DEFAULT_FPS);
        Ok(Self {
            path: path.to_path_buf(),
            source: source_name(path),
            file,
            demos,
            task,
            group,
            fps,
            options,
        })
    }

    /// The demo group names (`demo_0`, ...), in index order.
    pub fn demos(&self) -> &[String] {
        &self.demos
    }

    /// The task label (the option, else the file's language instruction).
    pub fn task(&self) -> &str {
        &self.task
    }

    /// The frame rate, Hz.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    /// The resume key of a demo: `canonical path#demo_N`.
    pub fn demo_source(&self, demo: &str) -> String {
        format!("{}#{demo}", self.source)
    }

    fn dataset(&self, demo: &str, keys: &[&str]) -> Option<(String, hdf5_pure::Dataset)> {
        keys.iter().find_map(|k| {
            let name = format!("data/{demo}/obs/{k}");
            self.file.dataset(&name).ok().map(|d| (name, d))
        })
    }

    fn need(&self, demo: &str, keys: &[&str]) -> Result<(String, hdf5_pure::Dataset)> {
        self.dataset(demo, keys).ok_or_else(|| {
            let has_obs = self.file.group(&format!("data/{demo}/obs")).is_ok();
            let demo = demo.to_string();
            let why = if has_obs {
                Hdf5Problem::NoStream {
                    demo,
                    names: keys.iter().map(|k| k.to_string()).collect(),
                }
            } else {
                Hdf5Problem::NoObservations { demo }
            };
            read_err(&self.path, why)
        })
    }

    fn floats(
        &self,
        name: &str,
        ds: &hdf5_pure::Dataset,
        t: usize,
        cols: &[usize],
    ) -> Result<(Vec<f64>, usize)> {
        let shape = ds
            .shape()
            .map_err(|e| dataset_err(&self.path, name, DatasetProblem::Shape(Box::new(e))))?;
        let c = match shape.as_slice() {
            [n, c] if *n as usize == t && cols.contains(&(*c as usize)) => *c as usize,
            _ => {
                return Err(dataset_err(
                    &self.path,
                    name,
                    DatasetProblem::ValueShape {
                        shape,
                        steps: t,
                        columns: cols.to_vec(),
                    },
                ));
            }
        };
        let v = ds
            .read_f64()
            .map_err(|e| dataset_err(&self.path, name, DatasetProblem::Values(Box::new(e))))?;
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(dataset_err(
                &self.path,
                name,
                DatasetProblem::NotFinite {
                    step: i / c,
                    column: i % c,
                },
            ));
        }
        Ok((v, c))
    }

    fn images(
        &self,
        name: &str,
        ds: &hdf5_pure::Dataset,
        t: Option<usize>,
    ) -> Result<(Vec<u8>, usize, u32, u32)> {
        let shape = ds
            .shape()
            .map_err(|e| dataset_err(&self.path, name, DatasetProblem::Shape(Box::new(e))))?;
        let (n, h, w) = match shape.as_slice() {
            [n, h, w, 3] if t.is_none_or(|t| *n as usize == t) && *h > 0 && *w > 0 => {
                (*n as usize, *h as u32, *w as u32)
            }
            _ => {
                return Err(dataset_err(
                    &self.path,
                    name,
                    DatasetProblem::FrameShape { shape },
                ));
            }
        };
        let bytes = ds
            .read_u8()
            .map_err(|e| dataset_err(&self.path, name, DatasetProblem::Values(Box::new(e))))?;
        if bytes.len() != n * h as usize * w as usize * 3 {
            return Err(dataset_err(
                &self.path,
                name,
                DatasetProblem::FrameBytes {
                    bytes: bytes.len(),
                    shape,
                },
            ));
        }
        Ok((bytes, n, w, h))
    }

    /// Read one demo as an episode.
    pub fn read_demo(&self, demo: &str) -> Result<RawEpisode> {
        let path = &self.path;
        let (third_name, third_ds) = self.need(demo, &THIRD_VIEW_KEYS)?;
        let (third, t, w, h) = self.images(&third_name, &third_ds, None)?;
        if t == 0 {
            return Err(dataset_err(path, &third_name, DatasetProblem::NoFrames));
        }
        let wrist = match self.dataset(demo, &WRIST_KEYS) {
            Some((name, ds)) => Some(self.images(&name, &ds, Some(t))?),
            None => None,
        };
        let (pos_name, pos_ds) = self.need(demo, &POS_KEYS)?;
        let (pos, _) = self.floats(&pos_name, &pos_ds, t, &[3])?;
        let (ori_name, ori_ds) = self.need(demo, &ORI_KEYS)?;
        let (ori, ori_cols) = self.floats(&ori_name, &ori_ds, t, &[3, 4])?;
        let (grip_name, grip_ds) = self.need(demo, &GRIPPER_KEYS)?;
        let (grip, grip_cols) = self.floats(&grip_name, &grip_ds, t, &[1, 2])?;
        let joints = match self.dataset(demo, &JOINT_KEYS) {
            Some((name, ds)) => {
                let cols = ds.shape().ok().and_then(|s| s.get(1).copied()).unwrap_or(0) as usize;
                Some(self.floats(&name, &ds, t, &[cols.max(1)])?)
            }
            None => None,
        };
        let success = match self.file.dataset(&format!("data/{demo}/dones")) {
            Ok(ds) => {
                let d = ds.read_f64().map_err(|e| {
                    dataset_err(
                        path,
                        &format!("data/{demo}/dones"),
                        DatasetProblem::Values(Box::new(e)),
                    )
                })?;
                Some(d.iter().any(|v| *v >= 0.5))
            }
            Err(_) => None,
        };

        let calibration = match demo_model_xml(path, demo) {
            Ok(Some(xml)) => match mjcf::find_camera(&xml, AGENTVIEW) {
                Ok(cam) => Some(cam.to_camera(w, h, self.options.flip)),
                Err(e) => {
                    tracing::warn!(file = %path.display(), demo, error = %e, "no third-view calibration");
                    None
                }
            },
            _ => None,
        };
        let codec = self.options.codec;
        let mut cameras = vec![CameraMeta {
            name: "third_view".into(),
            role: CameraRole::ThirdView,
            width: w,
            height: h,
            encoding: codec.name().into(),
            calibration,
        }];
        if let Some((_, _, ww, wh)) = &wrist {
            cameras.push(CameraMeta {
                name: "wrist".into(),
                role: CameraRole::Wrist,
                width: *ww,
                height: *wh,
                encoding: codec.name().into(),
                calibration: None,
            });
        }

        let frame_ns = 1e9 / self.fps;
        // Encoding is the bulk of the work: frames in parallel (in order).
        let encoded: Vec<Vec<Vec<u8>>> = (0..t)
            .into_par_iter()
            .map(|i| {
                let mut images = vec![encode_frame(path, &third_name, &third, i, w, h, codec)?];
                if let Some((bytes, _, ww, wh)) = &wrist {
                    images.push(encode_frame(path, "wrist", bytes, i, *ww, *wh, codec)?);
                }
                Ok(images)
            })
            .collect::<Result<_>>()?;
        let mut frames = Vec::with_capacity(t);
        for (i, images) in encoded.into_iter().enumerate() {
            let time_ns = (i as f64 * frame_ns).round() as i64;
            let position = [pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]];
            let orientation = if ori_cols == 4 {
                [ori[4 * i], ori[4 * i + 1], ori[4 * i + 2], ori[4 * i + 3]]
            } else {
                axis_angle_to_xyzw([ori[3 * i], ori[3 * i + 1], ori[3 * i + 2]])
            };
            let gripper = if grip_cols == 2 {
                finger_width_to_gripper(grip[2 * i] - grip[2 * i + 1])
            } else {
                finger_width_to_gripper(2.0 * grip[i])
            };
            frames.push(RawFrame {
                time_ns,
                images,
                pose: RawPose {
                    position,
                    orientation,
                },
                gripper,
                joints: joints
                    .as_ref()
                    .map(|(j, c)| j[c * i..c * (i + 1)].iter().map(|v| *v as f32).collect()),
            });
        }
        let joint_names = joints
            .as_ref()
            .map(|(_, c)| (0..*c).map(|k| format!("joint_{k}")).collect());
        Ok(RawEpisode {
            path: path.clone(),
            source: self.demo_source(demo),
            task: self.task.clone(),
            group: self.group.clone(),
            success,
            cameras,
            fps: self.fps,
            joint_names,
            frames,
            dropped_frames: 0,
            camera_timing: Vec::new(),
        })
    }

    /// All demos as episodes, in numeric order.
    pub fn into_episodes(self) -> impl Iterator<Item = Result<RawEpisode>> + Send {
        let demos = self.demos.clone();
        demos.into_iter().map(move |d| self.read_demo(&d))
    }
}

fn encode_frame(
    path: &Path,
    name: &str,
    bytes: &[u8],
    i: usize,
    w: u32,
    h: u32,
    codec: ImageCodec,
) -> Result<Vec<u8>> {
    let size = w as usize * h as usize * 3;
    let img = Image {
        header: Header::default(),
        width: w,
        height: h,
        encoding: "rgb8".into(),
        is_bigendian: false,
        step: w * 3,
        data: bytes[i * size..(i + 1) * size].to_vec(),
    };
    encode_raw_image(&img, codec).map_err(|problem: ImageProblem| Error::Image {
        path: path.to_path_buf(),
        topic: name.to_string(),
        time_ns: i as i64,
        problem,
    })
}

/// Gripper state 0 open .. 1 closed from the distance between the two Panda fingers.
pub fn finger_width_to_gripper(width_m: f64) -> f64 {
    (1.0 - width_m / (2.0 * FINGER_OPEN_M)).clamp(0.0, 1.0)
}

/// LIBERO's `ee_ori` (axis-angle, robosuite's `quat2axisangle`) as a quaternion xyzw.
pub fn axis_angle_to_xyzw(v: [f64; 3]) -> [f64; 4] {
    let q = UnitQuaternion::from_scaled_axis(Vector3::from(v));
    [q.i, q.j, q.k, q.w]
}

/// Open a LIBERO file as episodes (one per demo).
pub fn open_episodes(
    path: &Path,
    options: LiberoOptions,
) -> Result<Box<dyn Iterator<Item = Result<RawEpisode>> + Send>> {
    Ok(Box::new(LiberoFile::open(path, options)?.into_episodes()))
}

/// The pipeline's HDF5 reader (`.hdf5`, `.h5`).
#[derive(Debug, Clone, Default)]
pub struct Hdf5Reader {
    /// Options of the LIBERO files it opens.
    pub options: LiberoOptions,
}

impl Reader for Hdf5Reader {
    fn name(&self) -> &'static str {
        "hdf5"
    }

    fn accepts(&self, path: &Path) -> bool {
        path.is_file()
            && path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("hdf5") || e.eq_ignore_ascii_case("h5"))
    }

    fn open(&self, path: &Path, profile: Option<&Profile>) -> Result<Source> {
        let mut options = self.options.clone();
        if let Some(profile) = profile {
            if let Some(task) = profile.task_from_path(path) {
                options = options.task(task);
            }
            if let Some(group) = &profile.task.group {
                options = options.group(group.clone());
            }
        }
        Ok(Source::Episodes(open_episodes(path, options)?))
    }
}

// --- writing --------------------------------------------------------------------------------

/// One step of a demo to write.
#[derive(Debug, Clone)]
pub struct LiberoStep {
    /// End-effector pose in the world (= base) frame.
    pub ee_pose: Pose,
    /// 0 open .. 1 closed.
    pub gripper: f64,
    /// Joint positions (any length, the same for every step; may be empty).
    pub joints: Vec<f64>,
    /// The action (delta position xyz m, delta rotation axis-angle rad, gripper command), stored as the file's `actions`.
    pub action: [f64; 7],
    /// The third-view image as the pinhole camera forms it (the writer flips it as LIBERO stores).
    pub agentview: image::RgbImage,
    /// The wrist image.
    pub eye_in_hand: image::RgbImage,
}

/// One demo to write.
#[derive(Debug, Clone, Default)]
pub struct LiberoDemo {
    /// The steps, in order.
    pub steps: Vec<LiberoStep>,
    /// Whether the demo succeeded.
    pub success: bool,
    /// This demo's third-view calibration (with `base_from_camera`) when it differs from the
    /// writer's [`LiberoWriteOptions::camera`] (a camera that moved between demos); `None`:
    /// the writer's.
    pub camera: Option<Camera>,
}

/// Options of [`LiberoWriter`].
#[derive(Debug, Clone)]
pub struct LiberoWriteOptions {
    language_instruction: String,
    camera: Option<Camera>,
    fps: f64,
    flip: ImageFlip,
    deflate: Option<u32>,
}

impl LiberoWriteOptions {
    /// Options for a file of the task `language_instruction`.
    pub fn new(language_instruction: impl Into<String>) -> Self {
        Self {
            language_instruction: language_instruction.into(),
            camera: None,
            fps: DEFAULT_FPS,
            flip: ImageFlip::Vertical,
            deflate: Some(4),
        }
    }

    /// The third-view calibration (with `base_from_camera`), written as the `agentview` MJCF camera.
    pub fn camera(mut self, camera: Camera) -> Self {
        self.camera = Some(camera);
        self
    }

    /// The control frequency recorded in `env_args`.
    pub fn fps(mut self, fps: f64) -> Self {
        self.fps = fps;
        self
    }

    /// How frames are stored relative to the pinhole image (LIBERO: `Vertical`).
    pub fn flip(mut self, flip: ImageFlip) -> Self {
        self.flip = flip;
        self
    }

    /// Deflate level for the image datasets (`None`: uncompressed).
    pub fn deflate(mut self, level: Option<u32>) -> Self {
        self.deflate = level;
        self
    }
}

/// Writes a LIBERO-layout HDF5 file, demo by demo; the file appears only on [`finish`](Self::finish).
pub struct LiberoWriter {
    path: PathBuf,
    options: LiberoWriteOptions,
    data: GroupBuilder,
    builder: FileBuilder,
    demos: usize,
    total: usize,
}

impl LiberoWriter {
    /// A writer of the file `path`, which [`LiberoWriter::finish`] writes.
    pub fn create(path: &Path, options: LiberoWriteOptions) -> Result<Self> {
        if let Some(cam) = &options.camera
            && cam.base_from_camera.is_none()
        {
            return Err(write_err(path, LiberoWriteProblem::NoCameraPose));
        }
        if !(options.fps > 0.0 && options.fps.is_finite()) {
            return Err(write_err(
                path,
                LiberoWriteProblem::Fps { fps: options.fps },
            ));
        }
        let mut builder = FileBuilder::new();
        let data = builder.create_group("data");
        Ok(Self {
            path: path.to_path_buf(),
            options,
            data,
            builder,
            demos: 0,
            total: 0,
        })
    }

    /// Add one demo (`data/demo_<index>`, from 0); returns its index.
    pub fn write_demo(&mut self, demo: &LiberoDemo) -> Result<usize> {
        let path = self.path.clone();
        let t = demo.steps.len();
        if t == 0 {
            return Err(write_err(&path, LiberoWriteProblem::EmptyDemo));
        }
        let camera = demo.camera.as_ref().or(self.options.camera.as_ref());
        if camera.is_some_and(|c| c.base_from_camera.is_none()) {
            return Err(write_err(&path, LiberoWriteProblem::NoCameraPose));
        }
        let first = &demo.steps[0];
        let (aw, ah) = first.agentview.dimensions();
        let (ww, wh) = first.eye_in_hand.dimensions();
        let nj = first.joints.len();
        let index = self.demos;
        let name = format!("demo_{index}");
        let mut g = self.data.create_group(&name);
        let mut obs = g.create_group("obs");

        let mut agent = Vec::with_capacity(t * (aw * ah * 3) as usize);
        let mut wrist = Vec::with_capacity(t * (ww * wh * 3) as usize);
        let (mut pos, mut ori, mut grip, mut joints, mut actions) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (i, s) in demo.steps.iter().enumerate() {
            if s.agentview.dimensions() != (aw, ah)
                || s.eye_in_hand.dimensions() != (ww, wh)
                || s.joints.len() != nj
            {
                return Err(write_err(
                    &path,
                    LiberoWriteProblem::StepMismatch {
                        demo: name,
                        step: i,
                    },
                ));
            }
            agent.extend_from_slice(&stored(&s.agentview, self.options.flip));
            wrist.extend_from_slice(&stored(&s.eye_in_hand, self.options.flip));
            pos.extend_from_slice(&s.ee_pose.xyz());
            ori.extend_from_slice(s.ee_pose.rotation.scaled_axis().as_slice());
            let q = FINGER_OPEN_M * (1.0 - s.gripper.clamp(0.0, 1.0));
            grip.extend_from_slice(&[q, -q]);
            joints.extend_from_slice(&s.joints);
            actions.extend_from_slice(&s.action);
        }
        let images = |obs: &mut GroupBuilder,
                      key: &str,
                      bytes: &[u8],
                      w: u32,
                      h: u32,
                      deflate: Option<u32>| {
            let ds = obs.create_dataset(key);
            ds.with_u8_data(bytes)
                .with_shape(&[t as u64, h as u64, w as u64, 3]);
            if let Some(level) = deflate {
                ds.with_chunks(&[1, h as u64, w as u64, 3])
                    .with_deflate(level);
            }
        };
        images(
            &mut obs,
            "agentview_rgb",
            &agent,
            aw,
            ah,
            self.options.deflate,
        );
        images(
            &mut obs,
            "eye_in_hand_rgb",
            &wrist,
            ww,
            wh,
            self.options.deflate,
        );
        obs.create_dataset("ee_pos")
            .with_f64_data(&pos)
            .with_shape(&[t as u64, 3]);
        obs.create_dataset("ee_ori")
            .with_f64_data(&ori)
            .with_shape(&[t as u64, 3]);
        let ee_states: Vec<f64> = (0..t)
            .flat_map(|i| {
                pos[3 * i..3 * i + 3]
                    .iter()
                    .chain(&ori[3 * i..3 * i + 3])
                    .copied()
            })
            .collect();
        obs.create_dataset("ee_states")
            .with_f64_data(&ee_states)
            .with_shape(&[t as u64, 6]);
        obs.create_dataset("gripper_states")
            .with_f64_data(&grip)
            .with_shape(&[t as u64, 2]);
        if nj > 0 {
            obs.create_dataset("joint_states")
                .with_f64_data(&joints)
                .with_shape(&[t as u64, nj as u64]);
        }
        g.add_group(obs.finish());
        g.create_dataset("actions")
            .with_f64_data(&actions)
            .with_shape(&[t as u64, 7]);
        let mut dones = vec![0u8; t];
        let mut rewards = vec![0.0f64; t];
        if demo.success {
            dones[t - 1] = 1;
            rewards[t - 1] = 1.0;
        }
        g.create_dataset("dones")
            .with_u8_data(&dones)
            .with_shape(&[t as u64]);
        g.create_dataset("rewards")
            .with_f64_data(&rewards)
            .with_shape(&[t as u64]);
        g.set_attr("num_samples", AttrValue::I64(t as i64));
        if let Some(cam) = camera {
            let base_from_camera = cam.base_from_camera.unwrap_or_else(Pose::identity);
            g.set_attr(
                "model_file",
                AttrValue::VarLenString(mjcf::model_with_camera(AGENTVIEW, cam, &base_from_camera)),
            );
        }
        self.data.add_group(g.finish());
        self.demos += 1;
        self.total += t;
        Ok(index)
    }

    /// Write the file (under a temporary name, then renamed into place).
    pub fn finish(self) -> Result<()> {
        let Self {
            path,
            options,
            mut data,
            mut builder,
            demos,
            total,
        } = self;
        if demos == 0 {
            return Err(write_err(&path, LiberoWriteProblem::NoDemo));
        }
        let problem = serde_json::json!({
            "problem_name": "tracekit_synthetic",
            "domain_name": "tracekit",
            "language_instruction": options.language_instruction,
        });
        data.set_attr("problem_info", AttrValue::VarLenString(problem.to_string()));
        let env = serde_json::json!({
            "env_name": "tracekit_synthetic",
            "type": 1,
            "env_kwargs": { "control_freq": options.fps },
        });
        data.set_attr("env_args", AttrValue::VarLenString(env.to_string()));
        data.set_attr("total", AttrValue::I64(total as i64));
        builder.add_group(data.finish());
        let bytes = builder
            .finish()
            .map_err(|e| write_err(&path, LiberoWriteProblem::Encode(Box::new(e))))?;
        let tmp = path.with_file_name(format!(
            "{}.partial",
            path.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        ));
        std::fs::write(&tmp, &bytes).map_err(|e| Error::io(&tmp, e))?;
        std::fs::rename(&tmp, &path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::io(&path, e)
        })
    }
}

/// The image as stored with `flip` relative to the pinhole image.
fn stored(img: &image::RgbImage, flip: ImageFlip) -> Vec<u8> {
    match flip {
        ImageFlip::None => img.as_raw().clone(),
        ImageFlip::Vertical => image::imageops::flip_vertical(img).into_raw(),
        ImageFlip::Horizontal => image::imageops::flip_horizontal(img).into_raw(),
        ImageFlip::Both => image::imageops::rotate180(img).into_raw(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pyo3::prelude::*;

    #[test]
    fn task_and_scene_from_libero_file_names() {
        let (t, g) = task_from_file_name(Path::new(
            "KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it_demo.hdf5",
        ));
        assert_eq!(t, "turn on the stove and put the moka pot on it");
        assert_eq!(g, "kitchen_scene3");
        let (t, g) = task_from_file_name(Path::new(
            "/x/pick_up_the_black_bowl_on_the_plate_and_place_it_on_the_plate_demo.hdf5",
        ));
        assert_eq!(
            t,
            "pick up the black bowl on the plate and place it on the plate"
        );
        assert_eq!(g, "");
        let (t, _) = task_from_file_name(Path::new(
            "LIVING_ROOM_SCENE2_put_both_in_the_basket_demo.hdf5",
        ));
        assert_eq!(t, "put both in the basket");
    }

    #[test]
    fn gripper_and_orientation_conventions() {
        assert_eq!(finger_width_to_gripper(0.08), 0.0);
        assert_eq!(finger_width_to_gripper(0.0), 1.0);
        assert!((finger_width_to_gripper(0.04) - 0.5).abs() < 1e-12);
        let q = axis_angle_to_xyzw([0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((q[2] - s).abs() < 1e-12 && (q[3] - s).abs() < 1e-12);
    }

    fn demo(t: usize, success: bool) -> LiberoDemo {
        let steps = (0..t)
            .map(|i| {
                let mut img = image::RgbImage::new(8, 6);
                img.put_pixel(1, 0, image::Rgb([200, 10, 10])); // top row in the pinhole image
                img.put_pixel(i as u32 % 8, 5, image::Rgb([0, 0, i as u8]));
                LiberoStep {
                    ee_pose: Pose::from_xyz_xyzw(
                        [0.1 * i as f64, 0.2, 0.9],
                        [0.0, 0.0, (0.1 * i as f64).sin(), (0.1 * i as f64).cos()],
                    )
                    .unwrap(),
                    gripper: if i > t / 2 { 1.0 } else { 0.0 },
                    joints: vec![i as f64; 7],
                    action: [0.0; 7],
                    agentview: img.clone(),
                    eye_in_hand: img,
                }
            })
            .collect();
        LiberoDemo {
            steps,
            success,
            camera: None,
        }
    }

    #[test]
    fn written_files_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("put_the_hippo_in_the_red_box_demo.hdf5");
        let cam = Camera::from_fovy(8, 6, 1.0).with_base_from_camera(
            Pose::from_xyz_xyzw([0.5, 0.0, 1.3], [0.0, 0.0, 0.0, 1.0]).unwrap(),
        );
        let mut w = LiberoWriter::create(
            &path,
            LiberoWriteOptions::new("put the hippo in the red box")
                .camera(cam)
                .fps(30.0),
        )
        .unwrap();
        assert_eq!(w.write_demo(&demo(5, true)).unwrap(), 0);
        assert_eq!(w.write_demo(&demo(4, false)).unwrap(), 1);
        w.finish().unwrap();
        assert!(
            !dir.path()
                .join("put_the_hippo_in_the_red_box_demo.hdf5.partial")
                .exists()
        );

        // h5py reads the attributes back as str, as LIBERO and robosuite expect.
        let (task, model_is_str): (String, bool) = crate::python::attach(|py| {
            let h5py = py.import("h5py")?;
            let f = h5py.call_method1("File", (path.to_string_lossy().as_ref(), "r"))?;
            let data = f.get_item("data")?;
            let info = data.getattr("attrs")?.get_item("problem_info")?;
            let json = py.import("json")?.call_method1("loads", (info,))?;
            let task: String = json.get_item("language_instruction")?.extract()?;
            let model = f
                .get_item("data/demo_0")?
                .getattr("attrs")?
                .get_item("model_file")?;
            let is_str = model.is_instance_of::<pyo3::types::PyString>();
            f.call_method0("close")?;
            Ok((task, is_str))
        })
        .unwrap();
        assert_eq!(task, "put the hippo in the red box");
        assert!(model_is_str);

        let f = LiberoFile::open(&path, LiberoOptions::new()).unwrap();
        assert_eq!(f.demos(), ["demo_0", "demo_1"]);
        assert_eq!(f.task(), "put the hippo in the red box");
        assert_eq!(f.fps(), 30.0);
        let eps: Vec<RawEpisode> = f.into_episodes().map(|e| e.unwrap()).collect();
        assert_eq!(eps[0].frames.len(), 5);
        assert_eq!(eps[0].success, Some(true));
        assert_eq!(eps[1].success, Some(false));
        assert!(eps[0].source.ends_with("#demo_0"));
        let fr = &eps[0].frames[3];
        assert_eq!(fr.time_ns, 100_000_000);
        assert!((fr.pose.position[0] - 0.3).abs() < 1e-12);
        assert!((fr.pose.orientation[2] - 0.3f64.sin()).abs() < 1e-9);
        assert_eq!(fr.gripper, 1.0);
        assert_eq!(eps[0].frames[0].gripper, 0.0);
        assert_eq!(fr.joints.as_deref(), Some(&[3.0f32; 7][..]));
        // Stored upside down: the pinhole image's top row is the stored bottom row.
        let png = image::load_from_memory(&fr.images[0]).unwrap().to_rgb8();
        assert_eq!(png.get_pixel(1, 5), &image::Rgb([200, 10, 10]));
        assert_eq!(png.get_pixel(3, 0), &image::Rgb([0, 0, 3]));
        let cal = eps[0].cameras[0].calibration.unwrap();
        assert_eq!(cal.flip, ImageFlip::Vertical);
        assert!((cal.intrinsics.fy - cam.intrinsics.fy).abs() < 1e-9);
        assert!(
            (cal.base_from_camera.unwrap().position - Vector3::new(0.5, 0.0, 1.3)).norm() < 1e-12
        );
        assert_eq!(eps[0].cameras[1].name, "wrist");
    }

    #[test]
    fn bad_files_are_named_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.hdf5");
        std::fs::write(&p, b"not hdf5 at all").unwrap();
        let e = LiberoFile::open(&p, LiberoOptions::new()).unwrap_err();
        assert!(
            matches!(
                &e,
                Error::Read {
                    problem: ReadProblem::Hdf5(Hdf5Problem::NotHdf5(_)),
                    ..
                }
            ),
            "{e}"
        );
        let e = e.to_string();
        assert!(
            e.contains("x.hdf5") && e.contains(": not a readable HDF5 file: "),
            "{e}"
        );
        let e = LiberoWriter::create(&p, LiberoWriteOptions::new("t").fps(0.0))
            .err()
            .unwrap();
        assert!(
            matches!(
                &e,
                Error::LiberoWrite {
                    problem: LiberoWriteProblem::Fps { fps },
                    ..
                } if *fps == 0.0
            ),
            "{e}"
        );
        assert!(
            e.to_string()
                .ends_with("x.hdf5: fps must be positive, got 0"),
            "{e}"
        );
    }
}
