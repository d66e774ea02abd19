//! The ROS 2 MCAP layout of a synthetic recording (see `docs/synth.md` for the topics).

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use tracekit_convert::messages::{
    CameraInfo, CompressedImage, Header, JointState, PoseStamped, RawPose, StdString, TfMessage,
    TransformStamped,
};
use tracekit_convert::write::{McapRecorder, RecorderOptions};
use tracekit_schema::{Camera, Pose};

use crate::episode::{FrameTruth, Sink};
use crate::error::{Error, Result};
use crate::motion::HandState;
use crate::rig::Rig;

pub const THIRD_VIEW_IMAGE: &str = "/camera/third_view/image/compressed";
pub const THIRD_VIEW_INFO: &str = "/camera/third_view/camera_info";
pub const WRIST_IMAGE: &str = "/camera/wrist/image/compressed";
pub const WRIST_INFO: &str = "/camera/wrist/camera_info";
pub const EE_POSE: &str = "/ee_pose";
pub const GRIPPER: &str = "/gripper/joint_states";
pub const TF_STATIC: &str = "/tf_static";
pub const TASK: &str = "/task";
pub const OUTCOME: &str = "/episode/outcome";
pub const GRIPPER_JOINT: &str = "gripper_finger_joint";
pub const BASE_FRAME: &str = "base";
pub const THIRD_VIEW_FRAME: &str = "third_view_optical";
pub const WRIST_FRAME: &str = "wrist_optical";

/// CameraInfo of an undistorted pinhole camera.
pub fn camera_info(stamp_ns: i64, frame_id: &str, cam: &Camera) -> CameraInfo {
    let k = &cam.intrinsics;
    CameraInfo {
        header: Header {
            stamp_ns,
            frame_id: frame_id.to_string(),
        },
        width: cam.width,
        height: cam.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

pub fn raw_pose(p: &Pose) -> RawPose {
    RawPose {
        position: p.xyz(),
        orientation: p.xyzw(),
    }
}

/// Writes one episode as `REC/episode_NNNN.mcap` through a temporary name.
pub struct McapSink {
    tmp: PathBuf,
    path: PathBuf,
    rec: Option<McapRecorder<BufWriter<File>>>,
    third_info: CameraInfo,
    wrist_info: CameraInfo,
}

impl McapSink {
    pub fn create(path: &Path) -> Result<McapSink> {
        let tmp = path.with_extension("mcap.partial");
        let file = File::create(&tmp).map_err(Error::io(&tmp))?;
        let rec =
            McapRecorder::new(BufWriter::new(file), &RecorderOptions::new()).map_err(|source| {
                Error::Recording {
                    path: tmp.clone(),
                    source,
                }
            })?;
        Ok(McapSink {
            tmp,
            path: path.to_path_buf(),
            rec: Some(rec),
            third_info: CameraInfo::default(),
            wrist_info: CameraInfo::default(),
        })
    }

    fn rec(&mut self) -> Result<&mut McapRecorder<BufWriter<File>>> {
        let path = self.path.clone();
        self.rec
            .as_mut()
            .ok_or_else(|| Error::InvalidOption(format!("{} is already finished", path.display())))
    }

    fn write<M: tracekit_convert::write::Ros2Message>(
        &mut self,
        topic: &str,
        t: i64,
        m: &M,
    ) -> Result<()> {
        let tmp = self.tmp.clone();
        self.rec()?
            .write(topic, t.max(0) as u64, m)
            .map_err(|source| Error::Recording { path: tmp, source })
    }
}

impl Sink for McapSink {
    fn start(&mut self, start_ns: i64, task: &str, rig: &Rig) -> Result<()> {
        self.third_info = camera_info(0, THIRD_VIEW_FRAME, &rig.third_view);
        self.wrist_info = camera_info(0, WRIST_FRAME, &rig.wrist);
        let t0 = start_ns - 20_000_000;
        let tf = TfMessage {
            transforms: vec![TransformStamped {
                header: Header {
                    stamp_ns: t0,
                    frame_id: BASE_FRAME.into(),
                },
                child_frame_id: THIRD_VIEW_FRAME.into(),
                transform: raw_pose(
                    &rig.third_view
                        .base_from_camera
                        .unwrap_or_else(Pose::identity),
                ),
            }],
        };
        self.write(TF_STATIC, t0, &tf)?;
        self.write(
            TASK,
            t0,
            &StdString {
                data: task.to_string(),
            },
        )
    }

    fn frame(
        &mut self,
        stamp_ns: i64,
        third_view: &[u8],
        wrist: &[u8],
        _truth: &FrameTruth,
        _hand: &HandState,
    ) -> Result<()> {
        let header = |frame_id: &str| Header {
            stamp_ns,
            frame_id: frame_id.to_string(),
        };
        let img = CompressedImage {
            header: header(THIRD_VIEW_FRAME),
            format: "jpeg".into(),
            data: third_view.to_vec(),
        };
        self.write(THIRD_VIEW_IMAGE, stamp_ns, &img)?;
        let mut info = self.third_info.clone();
        info.header.stamp_ns = stamp_ns;
        self.write(THIRD_VIEW_INFO, stamp_ns, &info)?;
        let img = CompressedImage {
            header: header(WRIST_FRAME),
            format: "jpeg".into(),
            data: wrist.to_vec(),
        };
        self.write(WRIST_IMAGE, stamp_ns, &img)?;
        let mut info = self.wrist_info.clone();
        info.header.stamp_ns = stamp_ns;
        self.write(WRIST_INFO, stamp_ns, &info)
    }

    fn pose(&mut self, stamp_ns: i64, pose: &Pose) -> Result<()> {
        let msg = PoseStamped {
            header: Header {
                stamp_ns,
                frame_id: BASE_FRAME.into(),
            },
            pose: raw_pose(pose),
        };
        self.write(EE_POSE, stamp_ns, &msg)
    }

    fn gripper(&mut self, stamp_ns: i64, finger_m: f64) -> Result<()> {
        let msg = JointState {
            header: Header {
                stamp_ns,
                frame_id: String::new(),
            },
            name: vec![GRIPPER_JOINT.into()],
            position: vec![finger_m],
            velocity: vec![0.0],
            effort: vec![0.0],
        };
        self.write(GRIPPER, stamp_ns, &msg)
    }

    fn finish(&mut self, end_ns: i64, success: bool) -> Result<()> {
        let outcome = if success { "success" } else { "failure" };
        self.write(
            OUTCOME,
            end_ns,
            &StdString {
                data: outcome.into(),
            },
        )?;
        let rec = self
            .rec
            .take()
            .ok_or_else(|| Error::InvalidOption("finished twice".into()))?;
        let tmp = self.tmp.clone();
        let writer = rec.finish().map_err(|source| Error::Recording {
            path: tmp.clone(),
            source,
        })?;
        let file = writer.into_inner().map_err(|e| Error::Io {
            path: tmp.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(Error::io(&tmp))?;
        drop(file);
        std::fs::rename(&tmp, &self.path).map_err(Error::io(&self.path))
    }
}

impl Drop for McapSink {
    fn drop(&mut self) {
        // An unfinished recording leaves nothing behind.
        if self.rec.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
