//! `dataset.json`: what a dataset holds (fps, cameras with calibration, the names of the state
//! and action components) and where it came from.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::camera::Camera;
use crate::error::DatasetProblem;
use crate::format::{DATASET_JSON, FORMAT_NAME, FORMAT_VERSION};
use crate::{Error, Result};

/// The names of `observation.state`'s components.
pub const STATE_NAMES: [&str; 8] = [
    "ee_x", "ee_y", "ee_z", "ee_qx", "ee_qy", "ee_qz", "ee_qw", "gripper",
];
/// The names of `action`'s components.
pub const ACTION_NAMES: [&str; 7] = ["d_x", "d_y", "d_z", "d_rx", "d_ry", "d_rz", "gripper_cmd"];

/// The contents of `dataset.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    /// [`crate::format::FORMAT_NAME`].
    pub format: String,
    /// [`crate::format::FORMAT_VERSION`].
    pub version: u32,
    /// Steps per second (the third-view camera's frame rate after alignment).
    pub fps: f64,
    /// In the order of the step table's image columns.
    pub cameras: Vec<CameraMeta>,
    /// Names of `observation.state`'s components.
    pub state_names: Vec<String>,
    /// Names of `action`'s components.
    pub action_names: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    /// Names of `observation.joints`' components, when the steps have joints.
    pub joint_names: Option<Vec<String>>,
    #[serde(default)]
    /// Where the dataset came from.
    pub provenance: Provenance,
    /// Per camera, how its frames were matched to the steps when the dataset was converted
    /// (absent in datasets that do not record it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub camera_timing: Vec<CameraTiming>,
}

/// How one camera's frames met the steps, over the episodes converted into a dataset: the
/// camera's measured frame rate and the largest time offset of a frame a step uses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraTiming {
    /// The camera's name.
    pub camera: String,
    /// Frame rate (1 / mean interval between frames without gaps), lowest and highest over the episodes.
    pub rate_hz_min: f64,
    /// Highest frame rate over the episodes.
    pub rate_hz_max: f64,
    /// Largest |frame stamp - step time| of a frame stored with a step, milliseconds (0 for the
    /// reference camera, whose frames are the steps).
    pub max_offset_ms: f64,
}

impl CameraTiming {
    /// Fold `other` (the same camera, more episodes) into `self`.
    pub fn merge(&mut self, other: &CameraTiming) {
        self.rate_hz_min = self.rate_hz_min.min(other.rate_hz_min);
        self.rate_hz_max = self.rate_hz_max.max(other.rate_hz_max);
        self.max_offset_ms = self.max_offset_ms.max(other.max_offset_ms);
    }

    /// Merge `timing` into `into`, camera by camera (new cameras are appended).
    pub fn merge_all(into: &mut Vec<CameraTiming>, timing: &[CameraTiming]) {
        for t in timing {
            match into.iter_mut().find(|c| c.camera == t.camera) {
                Some(c) => c.merge(t),
                None => into.push(t.clone()),
            }
        }
    }
}

/// What a camera is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraRole {
    /// The fixed camera that sees the workspace: the traces live in its images.
    ThirdView,
    /// The camera on the end effector.
    Wrist,
    /// Any other camera.
    Other,
}

/// One camera of the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraMeta {
    /// Used in the column name `observation.images.<name>`.
    pub name: String,
    /// What the camera is for.
    pub role: CameraRole,
    /// Width of the stored images, in pixels.
    pub width: u32,
    /// Height of the stored images, in pixels.
    pub height: u32,
    /// `jpeg` or `png`: how the stored bytes are encoded.
    pub encoding: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    /// The calibration, when known (a calibrated third view lets projection find the gripper).
    pub calibration: Option<Camera>,
}

/// Where a dataset came from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Provenance {
    /// The program that wrote the dataset (`tracekit`).
    pub tool: String,
    /// Its version.
    pub tool_version: String,
    /// The command line that made it.
    pub command: String,
    /// The recordings it was made from.
    pub sources: Vec<String>,
}

impl DatasetMeta {
    /// A description with the default state/action names and this crate as the tool.
    pub fn new(fps: f64, cameras: Vec<CameraMeta>) -> DatasetMeta {
        DatasetMeta {
            format: FORMAT_NAME.to_string(),
            version: FORMAT_VERSION,
            fps,
            cameras,
            state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
            action_names: ACTION_NAMES.iter().map(|s| s.to_string()).collect(),
            joint_names: None,
            provenance: Provenance {
                tool: "tracekit".to_string(),
                tool_version: env!("CARGO_PKG_VERSION").to_string(),
                command: String::new(),
                sources: Vec::new(),
            },
            camera_timing: Vec::new(),
        }
    }

    /// The first third-view camera.
    pub fn third_view(&self) -> Option<&CameraMeta> {
        self.third_view_index().map(|i| &self.cameras[i])
    }

    /// The index in `cameras` of the first third-view camera.
    pub fn third_view_index(&self) -> Option<usize> {
        self.cameras
            .iter()
            .position(|c| c.role == CameraRole::ThirdView)
    }

    /// The camera called `name`.
    pub fn camera(&self, name: &str) -> Option<&CameraMeta> {
        self.cameras.iter().find(|c| c.name == name)
    }

    /// The cameras' names, in column order.
    pub fn camera_names(&self) -> Vec<String> {
        self.cameras.iter().map(|c| c.name.clone()).collect()
    }

    /// The description of this dataset continued by episodes described by `later` (a resumed
    /// convert, or the next shard of a merge), as one run over all of them would describe it.
    /// A run takes fps, cameras, calibration and names from its first episode, so those stay
    /// `self`'s; the sources are `self`'s followed by `later`'s new ones, and the command is
    /// `later`'s (the last that wrote). A field that summarises the episodes (a count, a
    /// largest offset) must be combined here: resume and merge both come through this.
    pub fn absorb(&self, later: &DatasetMeta) -> DatasetMeta {
        let mut out = self.clone();
        for s in &later.provenance.sources {
            if !out.provenance.sources.contains(s) {
                out.provenance.sources.push(s.clone());
            }
        }
        out.provenance.command = later.provenance.command.clone();
        CameraTiming::merge_all(&mut out.camera_timing, &later.camera_timing);
        out
    }

    /// Reads `DIR/dataset.json` and checks format name and version.
    pub fn load(dir: &Path) -> Result<DatasetMeta> {
        let path = dir.join(DATASET_JSON);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                Error::NotADataset {
                    path: dir.to_path_buf(),
                    problem: DatasetProblem::NoDatasetJson,
                }
            } else {
                Error::io("reading", &path, e)
            }
        })?;
        let meta: DatasetMeta = serde_json::from_str(&text).map_err(|source| Error::Json {
            path: path.clone(),
            source,
        })?;
        if meta.format != FORMAT_NAME || meta.version != FORMAT_VERSION {
            return Err(Error::UnsupportedFormat {
                path,
                found: meta.format,
                version: meta.version,
                expected: FORMAT_NAME,
                expected_version: FORMAT_VERSION,
            });
        }
        meta.check(&path)?;
        Ok(meta)
    }

    /// Writes `DIR/dataset.json` atomically.
    pub fn save(&self, dir: &Path) -> Result<()> {
        crate::fsio::save_json_without_newline(&dir.join(DATASET_JSON), self)
    }

    fn check(&self, path: &Path) -> Result<()> {
        let bad = |problem: DatasetProblem| Error::NotADataset {
            path: path.to_path_buf(),
            problem,
        };
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(bad(DatasetProblem::Fps { fps: self.fps }));
        }
        if self.state_names.len() != crate::format::STATE_DIM {
            return Err(bad(DatasetProblem::StateNames {
                found: self.state_names.len(),
            }));
        }
        if self.action_names.len() != crate::format::ACTION_DIM {
            return Err(bad(DatasetProblem::ActionNames {
                found: self.action_names.len(),
            }));
        }
        for c in &self.cameras {
            if let Some(cal) = &c.calibration {
                cal.check().map_err(|e| match e {
                    Error::InvalidCamera(problem) => bad(DatasetProblem::Calibration {
                        camera: c.name.clone(),
                        problem: Box::new(problem),
                    }),
                    other => other,
                })?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn measured_rates_read_back_exactly() {
        let dir = tempfile::tempdir().unwrap();
        // Frame rates as measured from median periods; the default JSON float parse reads
        // these one ulp off.
        for fps in [30.014156777327162, 29.998582866945366, 1e9 / 33_366_700.0] {
            let meta = DatasetMeta::new(fps, Vec::new());
            meta.save(dir.path()).unwrap();
            let text = std::fs::read(dir.path().join(DATASET_JSON)).unwrap();
            let back = DatasetMeta::load(dir.path()).unwrap();
            assert_eq!(back.fps.to_bits(), fps.to_bits());
            back.save(dir.path()).unwrap();
            assert_eq!(std::fs::read(dir.path().join(DATASET_JSON)).unwrap(), text);
        }
    }

    #[test]
    fn absorb_keeps_the_description_and_adds_sources() {
        let mut a = DatasetMeta::new(30.0, Vec::new());
        a.provenance.sources = vec!["x".into(), "y".into()];
        a.provenance.command = "first".into();
        let mut b = DatasetMeta::new(29.0, Vec::new());
        b.provenance.sources = vec!["y".into(), "z".into()];
        b.provenance.command = "second".into();
        a.camera_timing = vec![CameraTiming {
            camera: "wrist".into(),
            rate_hz_min: 15.0,
            rate_hz_max: 15.1,
            max_offset_ms: 30.0,
        }];
        b.camera_timing = vec![CameraTiming {
            camera: "wrist".into(),
            rate_hz_min: 14.9,
            rate_hz_max: 15.0,
            max_offset_ms: 33.0,
        }];
        let c = a.absorb(&b);
        assert_eq!(c.fps, 30.0);
        assert_eq!(
            c.camera_timing,
            [CameraTiming {
                camera: "wrist".into(),
                rate_hz_min: 14.9,
                rate_hz_max: 15.1,
                max_offset_ms: 33.0,
            }]
        );
        assert_eq!(c.provenance.sources, ["x", "y", "z"]);
        assert_eq!(c.provenance.command, "second");
    }
}
