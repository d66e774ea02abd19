//! ROS 1 bags of the same episodes (the same topics and messages as the MCAP layout), written
//! with the converter's bag writer (the `rosbags` library).

use std::path::{Path, PathBuf};

use tracekit_convert::messages::{
    CameraInfo, CompressedImage, Header, JointState, Message, PoseStamped, StdString, TfMessage,
    TimedMessage, TransformStamped,
};
use tracekit_schema::Pose;

use crate::episode::{FrameTruth, Sink};
use crate::error::{Error, Result};
use crate::mcap_sink::{
    BASE_FRAME, EE_POSE, GRIPPER, GRIPPER_JOINT, OUTCOME, TASK, TF_STATIC, THIRD_VIEW_FRAME,
    THIRD_VIEW_IMAGE, THIRD_VIEW_INFO, WRIST_FRAME, WRIST_IMAGE, WRIST_INFO, camera_info, raw_pose,
};
use crate::motion::HandState;
use crate::rig::Rig;

/// Collects one episode's messages, then writes `episode_NNNN.bag` through a temporary name.
pub struct BagSink {
    path: PathBuf,
    messages: Vec<TimedMessage>,
    third_info: CameraInfo,
    wrist_info: CameraInfo,
}

impl BagSink {
    pub fn create(path: &Path) -> Result<BagSink> {
        Ok(BagSink {
            path: path.to_path_buf(),
            messages: Vec::new(),
            third_info: CameraInfo::default(),
            wrist_info: CameraInfo::default(),
        })
    }

    fn push(&mut self, topic: &str, t: i64, message: Message) {
        self.messages.push(TimedMessage {
            topic: topic.to_string(),
            log_time_ns: t,
            message,
        });
    }
}

impl Sink for BagSink {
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
        self.push(TF_STATIC, t0, Message::TfMessage(tf));
        self.push(TASK, t0, Message::String(StdString { data: task.into() }));
        Ok(())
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
        self.push(
            THIRD_VIEW_IMAGE,
            stamp_ns,
            Message::CompressedImage(CompressedImage {
                header: header(THIRD_VIEW_FRAME),
                format: "jpeg".into(),
                data: third_view.to_vec(),
            }),
        );
        let mut info = self.third_info.clone();
        info.header.stamp_ns = stamp_ns;
        self.push(THIRD_VIEW_INFO, stamp_ns, Message::CameraInfo(info));
        self.push(
            WRIST_IMAGE,
            stamp_ns,
            Message::CompressedImage(CompressedImage {
                header: header(WRIST_FRAME),
                format: "jpeg".into(),
                data: wrist.to_vec(),
            }),
        );
        let mut info = self.wrist_info.clone();
        info.header.stamp_ns = stamp_ns;
        self.push(WRIST_INFO, stamp_ns, Message::CameraInfo(info));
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
        self.push(EE_POSE, stamp_ns, Message::PoseStamped(msg));
        Ok(())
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
        self.push(GRIPPER, stamp_ns, Message::JointState(msg));
        Ok(())
    }

    fn finish(&mut self, end_ns: i64, success: bool) -> Result<()> {
        let outcome = if success { "success" } else { "failure" };
        self.push(
            OUTCOME,
            end_ns,
            Message::String(StdString {
                data: outcome.into(),
            }),
        );
        let tmp = self.path.with_extension("bag.partial");
        let _ = std::fs::remove_file(&tmp);
        let result = tracekit_convert::rosbag::write_ros1_bag(&tmp, &self.messages);
        if let Err(source) = result {
            let _ = std::fs::remove_file(&tmp);
            return Err(Error::Convert {
                path: self.path.clone(),
                source: Box::new(source),
            });
        }
        self.messages.clear();
        std::fs::rename(&tmp, &self.path).map_err(Error::io(&self.path))
    }
}
