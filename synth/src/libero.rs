//! LIBERO-layout episodes: per-step arrays staged as raw little-endian files, which the CLI
//! packs into `<task>_demo.hdf5` files (`data/demo_N/obs/...`) with the project's h5py (this
//! crate has no HDF5 library).
//!
//! Staging layout, one directory per episode, `REC/.libero/episode_NNNN/`:
//! `agentview_rgb.u8` and `eye_in_hand_rgb.u8` (T x H x W x 3, stored upside down as LIBERO
//! renders), `ee_pos.f64` (T x 3), `ee_ori.f64` (T x 3, axis-angle), `gripper_states.f64`
//! (T x 2: +finger, -finger), `actions.f64` (T x 7: delta position, delta axis-angle, gripper
//! -1 open / +1 close), `dones.u8` (T), `meta.json` (task, file, demo, frames, width,
//! height, success, fps, model_xml).

use std::io::Write;
use std::path::{Path, PathBuf};

use tracekit_schema::Pose;

use crate::episode::{FrameTruth, Sink};
use crate::error::{Error, Result};
use crate::motion::HandState;
use crate::rig::Rig;

/// The staging folder inside the output directory.
pub const STAGING: &str = ".libero";

/// LIBERO's file name for a task: words joined by `_`, then `_demo.hdf5`.
pub fn file_stem(task: &str) -> String {
    let words: Vec<String> = task
        .split_whitespace()
        .map(|w| w.chars().filter(|c| c.is_ascii_alphanumeric()).collect())
        .collect();
    format!("{}_demo", words.join("_"))
}

/// A MuJoCo model holding the agentview camera (MuJoCo cameras look along -z with y up).
pub fn model_xml(rig: &Rig) -> String {
    let pose = rig
        .third_view
        .base_from_camera
        .unwrap_or_else(Pose::identity);
    // OpenCV optical frame -> MuJoCo camera frame: rotate 180 degrees about x.
    let flip = nalgebra::UnitQuaternion::from_axis_angle(
        &nalgebra::Vector3::x_axis(),
        std::f64::consts::PI,
    );
    let q = pose.rotation * flip;
    let fovy_deg = crate::rig::THIRD_VIEW_FOVY_RAD.to_degrees();
    format!(
        "<mujoco model=\"tracekit_synth\">\n  <worldbody>\n    <camera name=\"agentview\" mode=\"fixed\" pos=\"{} {} {}\" quat=\"{} {} {} {}\" fovy=\"{}\"/>\n  </worldbody>\n</mujoco>\n",
        pose.position.x, pose.position.y, pose.position.z, q.w, q.i, q.j, q.k, fovy_deg
    )
}

/// Stages one episode's arrays.
pub struct LiberoSink {
    dir: PathBuf,
    meta: serde_json::Value,
    agentview: Vec<u8>,
    wrist: Vec<u8>,
    poses: Vec<Pose>,
    fingers: Vec<f64>,
}

impl LiberoSink {
    /// Stages demo `demo` of `task` in `dir`.
    pub fn create(dir: &Path, task: &str, demo: usize, fps: f64) -> Result<LiberoSink> {
        std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
        Ok(LiberoSink {
            dir: dir.to_path_buf(),
            meta: serde_json::json!({
                "task": task,
                "file": format!("{}.hdf5", file_stem(task)),
                "demo": demo,
                "fps": fps,
            }),
            agentview: Vec::new(),
            wrist: Vec::new(),
            poses: Vec::new(),
            fingers: Vec::new(),
        })
    }

    fn write(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let path = self.dir.join(name);
        let mut f = std::fs::File::create(&path).map_err(Error::io(&path))?;
        f.write_all(bytes).map_err(Error::io(&path))
    }
}

fn f64_bytes(values: impl Iterator<Item = f64>) -> Vec<u8> {
    values.flat_map(f64::to_le_bytes).collect()
}

impl Sink for LiberoSink {
    fn start(&mut self, _start_ns: i64, _task: &str, rig: &Rig) -> Result<()> {
        self.meta["width"] = rig.third_view.width.into();
        self.meta["height"] = rig.third_view.height.into();
        self.meta["model_xml"] = model_xml(rig).into();
        Ok(())
    }

    fn frame(
        &mut self,
        _stamp_ns: i64,
        third_view: &[u8],
        wrist: &[u8],
        _truth: &FrameTruth,
        hand: &HandState,
    ) -> Result<()> {
        // LIBERO stores raw pixels: decode the frames the cameras sent.
        let a = image::load_from_memory(third_view)?.to_rgb8();
        let w = image::load_from_memory(wrist)?.to_rgb8();
        self.agentview.extend_from_slice(a.as_raw());
        self.wrist.extend_from_slice(w.as_raw());
        self.poses.push(hand.pose);
        self.fingers.push(hand.finger_m);
        Ok(())
    }

    fn pose(&mut self, _stamp_ns: i64, _pose: &Pose) -> Result<()> {
        Ok(())
    }

    fn gripper(&mut self, _stamp_ns: i64, _finger_m: f64) -> Result<()> {
        Ok(())
    }

    fn finish(&mut self, _end_ns: i64, success: bool) -> Result<()> {
        let n = self.poses.len();
        self.meta["frames"] = n.into();
        self.meta["success"] = success.into();
        self.write("agentview_rgb.u8", &self.agentview)?;
        self.write("eye_in_hand_rgb.u8", &self.wrist)?;
        self.write(
            "ee_pos.f64",
            &f64_bytes(self.poses.iter().flat_map(|p| p.xyz())),
        )?;
        self.write(
            "ee_ori.f64",
            &f64_bytes(self.poses.iter().flat_map(|p| {
                let v = p.rotation.scaled_axis();
                [v.x, v.y, v.z]
            })),
        )?;
        self.write(
            "gripper_states.f64",
            &f64_bytes(self.fingers.iter().flat_map(|&f| [f, -f])),
        )?;
        let actions = (0..n).flat_map(|t| {
            let next = (t + 1).min(n - 1);
            let d = self.poses[t].delta_to(&self.poses[next]).to_array();
            // Command: close when the fingers are closing or closed.
            let closing = self.fingers[next] < self.fingers[t] - 1e-6
                || self.fingers[next] < crate::motion::gripper::FINGER_OPEN_M * 0.9;
            let g = if closing { 1.0 } else { -1.0 };
            [d[0], d[1], d[2], d[3], d[4], d[5], g]
        });
        self.write("actions.f64", &f64_bytes(actions))?;
        let mut dones = vec![0u8; n];
        if success && n > 0 {
            dones[n - 1] = 1;
        }
        self.write("dones.u8", &dones)?;
        let meta = serde_json::to_vec_pretty(&self.meta).map_err(|source| Error::Json {
            path: self.dir.join("meta.json"),
            source,
        })?;
        self.write("meta.json", &meta)
    }
}
