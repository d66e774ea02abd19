//! LIBERO-layout episodes: per-step arrays staged as raw little-endian files while episodes
//! are recorded in parallel, then [`pack`]ed task by task into `<task>_demo.hdf5` files
//! (`data/demo_N/obs/...`) through convert's [`LiberoWriter`], the one LIBERO writer.
//!
//! Staging layout, one directory per episode, `REC/.libero/episode_NNNN/`:
//! `agentview_rgb.u8` and `eye_in_hand_rgb.u8` (T x H x W x 3, stored upside down as LIBERO
//! renders), `ee_pos.f64` (T x 3), `ee_ori.f64` (T x 3, axis-angle), `gripper_states.f64`
//! (T x 2: +finger, -finger), `actions.f64` (T x 7: delta position, delta axis-angle, gripper
//! -1 open / +1 close), `dones.u8` (T), `meta.json` (task, file, demo, frames, width,
//! height, success, fps, camera: the episode's third view with `base_from_camera`).

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Deserialize;
use tracekit_convert::{LiberoDemo, LiberoStep, LiberoWriteOptions, LiberoWriter};
use tracekit_schema::{Camera, ImageFlip, Pose};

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
        std::fs::create_dir_all(dir).map_err(Error::io("creating", dir))?;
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
        let mut f = std::fs::File::create(&path).map_err(Error::io("creating", &path))?;
        f.write_all(bytes).map_err(Error::io("writing", &path))
    }
}

fn f64_bytes(values: impl Iterator<Item = f64>) -> Vec<u8> {
    values.flat_map(f64::to_le_bytes).collect()
}

impl Sink for LiberoSink {
    fn start(&mut self, _start_ns: i64, _task: &str, rig: &Rig) -> Result<()> {
        self.meta["width"] = rig.third_view.width.into();
        self.meta["height"] = rig.third_view.height.into();
        self.meta["camera"] =
            serde_json::to_value(rig.third_view).map_err(|source| Error::Json {
                path: self.dir.join("meta.json"),
                source,
            })?;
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

/// What `meta.json` of a staged episode holds.
#[derive(Deserialize)]
struct Staged {
    task: String,
    file: String,
    demo: usize,
    frames: usize,
    width: u32,
    height: u32,
    success: bool,
    fps: f64,
    camera: Camera,
}

/// Packs the episodes staged in `out/`[`STAGING`] into one LIBERO file per task (`out/<file>`,
/// demos in their `demo` order) through [`LiberoWriter`], removes the staging folder and
/// returns the bytes written. On an error the staging folder is removed too, and no file of
/// the failing task is left behind.
pub fn pack(out: &Path) -> Result<u64> {
    let staging = out.join(STAGING);
    let packed = pack_staged(out, &staging);
    let removed = std::fs::remove_dir_all(&staging).map_err(Error::io("removing", &staging));
    let bytes = packed?;
    removed?;
    Ok(bytes)
}

fn pack_staged(out: &Path, staging: &Path) -> Result<u64> {
    let mut by_file: std::collections::BTreeMap<String, Vec<(Staged, PathBuf)>> =
        std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(staging).map_err(Error::io("listing", staging))? {
        let dir = entry.map_err(Error::io("listing", staging))?.path();
        let meta_path = dir.join("meta.json");
        let meta: Staged = tracekit_schema::fsio::load_json(&meta_path)?;
        by_file
            .entry(meta.file.clone())
            .or_default()
            .push((meta, dir));
    }
    let mut bytes = 0;
    for (file, mut demos) in by_file {
        demos.sort_by_key(|(m, _)| m.demo);
        let first = &demos[0].0;
        let path = out.join(&file);
        let options = LiberoWriteOptions::new(first.task.clone())
            .fps(first.fps)
            // The staged frames are stored as LIBERO stores them already.
            .flip(ImageFlip::None)
            .deflate(None);
        let convert_err = |source| Error::Convert {
            path: path.clone(),
            source: Box::new(source),
        };
        let mut writer = LiberoWriter::create(&path, options).map_err(convert_err)?;
        for (meta, dir) in &demos {
            let demo = read_demo(meta, dir)?;
            let index = writer.write_demo(&demo).map_err(convert_err)?;
            debug_assert_eq!(index, meta.demo, "demos of a file are numbered from 0");
        }
        writer.finish().map_err(convert_err)?;
        bytes += std::fs::metadata(&path)
            .map_err(Error::io("reading the size of", &path))?
            .len();
    }
    Ok(bytes)
}

/// One staged episode as the writer's demo.
fn read_demo(meta: &Staged, dir: &Path) -> Result<LiberoDemo> {
    let (t, w, h) = (meta.frames, meta.width, meta.height);
    let read = |name: &str, len: usize| -> Result<Vec<u8>> {
        let path = dir.join(name);
        let bytes = std::fs::read(&path).map_err(Error::io("reading", &path))?;
        if bytes.len() != len {
            return Err(Error::Staged {
                path,
                expected: len,
                found: bytes.len(),
            });
        }
        Ok(bytes)
    };
    let f64s = |name: &str, k: usize| -> Result<Vec<f64>> {
        Ok(read(name, t * k * 8)?
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap_or_default()))
            .collect())
    };
    let frame = (w * h * 3) as usize;
    let agentview = read("agentview_rgb.u8", t * frame)?;
    let wrist = read("eye_in_hand_rgb.u8", t * frame)?;
    let (pos, ori) = (f64s("ee_pos.f64", 3)?, f64s("ee_ori.f64", 3)?);
    let fingers = f64s("gripper_states.f64", 2)?;
    let actions = f64s("actions.f64", 7)?;
    let image = |bytes: &[u8], i: usize| {
        image::RgbImage::from_raw(w, h, bytes[i * frame..(i + 1) * frame].to_vec())
            .unwrap_or_default()
    };
    let steps = (0..t)
        .map(|i| {
            let rotation = nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::new(
                ori[3 * i],
                ori[3 * i + 1],
                ori[3 * i + 2],
            ));
            let position = nalgebra::Vector3::new(pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]);
            let mut action = [0.0; 7];
            action.copy_from_slice(&actions[7 * i..7 * i + 7]);
            LiberoStep {
                ee_pose: Pose::new(position, rotation),
                gripper: 1.0 - fingers[2 * i] / tracekit_convert::FINGER_OPEN_M,
                joints: Vec::new(),
                action,
                agentview: image(&agentview, i),
                eye_in_hand: image(&wrist, i),
            }
        })
        .collect();
    Ok(LiberoDemo {
        steps,
        success: meta.success,
        camera: Some(meta.camera),
    })
}
