//! The ROS layout of a synthetic recording (see `docs/synth.md` for the topics), built once by
//! [`RosSink`] and written through a [`MessageOut`]: an MCAP file ([`McapSink`], here) or a
//! ROS 1 bag ([`crate::ros1::BagSink`]).

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use tracekit_convert::messages::{
    CameraInfo, CompressedImage, Header, JointState, Message, PoseStamped, RawPose, StdString,
    TfMessage, TransformStamped,
};
use tracekit_convert::{McapRecorder, RecorderOptions};
use tracekit_schema::{Camera, Pose};

use crate::episode::{FrameTruth, Sink};
use crate::error::{Error, Result};
use crate::motion::HandState;
use crate::rig::Rig;

/// Topic of the third-view JPEG frames.
pub const THIRD_VIEW_IMAGE: &str = "/camera/third_view/image/compressed";
/// Topic of the third-view calibration.
pub const THIRD_VIEW_INFO: &str = "/camera/third_view/camera_info";
/// Topic of the wrist JPEG frames.
pub const WRIST_IMAGE: &str = "/camera/wrist/image/compressed";
/// Topic of the wrist calibration.
pub const WRIST_INFO: &str = "/camera/wrist/camera_info";
/// Topic of the end-effector pose (`PoseStamped`, base frame).
pub const EE_POSE: &str = "/ee_pose";
/// Topic of the gripper joint (`JointState`).
pub const GRIPPER: &str = "/gripper/joint_states";
/// Topic of the camera extrinsics.
pub const TF_STATIC: &str = "/tf_static";
/// Topic of the task label (`String`, once).
pub const TASK: &str = "/task";
/// Topic of the outcome (`String`, `success` or `failure`, once at the end).
pub const OUTCOME: &str = "/episode/outcome";
/// Name of the gripper's finger joint, metres open.
pub const GRIPPER_JOINT: &str = "gripper_finger_joint";
/// The base frame.
pub const BASE_FRAME: &str = "base";
/// Optical frame of the third-view camera.
pub const THIRD_VIEW_FRAME: &str = "third_view_optical";
/// Optical frame of the wrist camera.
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

/// A pose as a ROS message carries it.
pub fn raw_pose(p: &Pose) -> RawPose {
    RawPose {
        position: p.xyz(),
        orientation: p.xyzw(),
    }
}

/// Where the messages of a [`RosSink`] go.
pub trait MessageOut {
    /// One message on `topic` at `time_ns`.
    fn put(&mut self, topic: &str, time_ns: i64, message: Message) -> Result<()>;
    /// The recording is complete: write it and move it into place.
    fn close(&mut self) -> Result<()>;
}

/// The messages of one episode in the ROS layout, written to `O`.
pub struct RosSink<O> {
    out: O,
    third_info: CameraInfo,
    wrist_info: CameraInfo,
}

impl<O> RosSink<O> {
    /// A sink writing to `out`.
    pub fn new(out: O) -> Self {
        RosSink {
            out,
            third_info: CameraInfo::default(),
            wrist_info: CameraInfo::default(),
        }
    }
}

impl<O: MessageOut> Sink for RosSink<O> {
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
        self.out.put(TF_STATIC, t0, Message::TfMessage(tf))?;
        let task = StdString {
            data: task.to_string(),
        };
        self.out.put(TASK, t0, Message::String(task))
    }

    fn frame(
        &mut self,
        stamp_ns: i64,
        third_view: &[u8],
        wrist: &[u8],
        _truth: &FrameTruth,
        _hand: &HandState,
    ) -> Result<()> {
        let cameras = [
            (
                THIRD_VIEW_IMAGE,
                THIRD_VIEW_INFO,
                THIRD_VIEW_FRAME,
                third_view,
            ),
            (WRIST_IMAGE, WRIST_INFO, WRIST_FRAME, wrist),
        ];
        for (k, (image_topic, info_topic, frame_id, jpeg)) in cameras.into_iter().enumerate() {
            let img = CompressedImage {
                header: Header {
                    stamp_ns,
                    frame_id: frame_id.to_string(),
                },
                format: "jpeg".into(),
                data: jpeg.to_vec().into(),
            };
            self.out
                .put(image_topic, stamp_ns, Message::CompressedImage(img))?;
            let mut info = if k == 0 {
                self.third_info.clone()
            } else {
                self.wrist_info.clone()
            };
            info.header.stamp_ns = stamp_ns;
            self.out
                .put(info_topic, stamp_ns, Message::CameraInfo(info))?;
        }
        Ok(())
    }

    fn pose(&mut self, stamp_ns: i64, pose: &Pose) -> Result<()> {
        let msg = PoseStamped {
            header: Header {
                stamp_ns,
                frame_id: BASE_FRAME.into(),
            },
            pose: raw_pose(pose),
        };
        self.out.put(EE_POSE, stamp_ns, Message::PoseStamped(msg))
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
        self.out.put(GRIPPER, stamp_ns, Message::JointState(msg))
    }

    fn finish(&mut self, end_ns: i64, success: bool) -> Result<()> {
        let outcome = StdString {
            data: if success { "success" } else { "failure" }.into(),
        };
        self.out.put(OUTCOME, end_ns, Message::String(outcome))?;
        self.out.close()
    }
}

/// One episode as `REC/episode_NNNN.mcap`, written through a temporary name.
pub type McapSink = RosSink<McapOut>;

impl McapSink {
    /// Starts the recording `path` (written under a temporary name until it is finished).
    pub fn create(path: &Path) -> Result<McapSink> {
        let tmp = tracekit_schema::fsio::temp_path(path);
        let file = File::create(&tmp).map_err(Error::io("creating", &tmp))?;
        let rec =
            McapRecorder::new(BufWriter::new(file), &RecorderOptions::new()).map_err(|source| {
                Error::Recording {
                    path: tmp.clone(),
                    source,
                }
            })?;
        Ok(RosSink::new(McapOut {
            tmp,
            path: path.to_path_buf(),
            rec: Some(rec),
        }))
    }
}

/// An MCAP file being written.
pub struct McapOut {
    tmp: PathBuf,
    path: PathBuf,
    rec: Option<McapRecorder<BufWriter<File>>>,
}

impl MessageOut for McapOut {
    fn put(&mut self, topic: &str, time_ns: i64, message: Message) -> Result<()> {
        let Some(rec) = self.rec.as_mut() else {
            return Err(Error::Finished {
                path: self.path.clone(),
            });
        };
        rec.write_message(topic, time_ns.max(0) as u64, &message)
            .map_err(|source| Error::Recording {
                path: self.tmp.clone(),
                source,
            })
    }

    fn close(&mut self) -> Result<()> {
        let rec = self.rec.take().ok_or_else(|| Error::Finished {
            path: self.path.clone(),
        })?;
        let tmp = self.tmp.clone();
        let writer = rec.finish().map_err(|source| Error::Recording {
            path: tmp.clone(),
            source,
        })?;
        let file = writer
            .into_inner()
            .map_err(|e| Error::io("writing", &tmp)(e.into_error()))?;
        file.sync_all().map_err(Error::io("syncing", &tmp))?;
        drop(file);
        Ok(tracekit_schema::fsio::commit(&tmp, &self.path)?)
    }
}

impl Drop for McapOut {
    fn drop(&mut self) {
        // An unfinished recording leaves nothing behind.
        if self.rec.is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}
