//! Gripper pixels by projecting the end-effector tool point with the calibrated third-view
//! camera (simulation and calibrated rigs; the paper's method in simulation).
//!
//! The tool point of a step is `ee_position + ee_rotation * tool_offset` (the offset is fixed
//! in the end-effector frame; zero by default, when the state's pose is the tool point). It is
//! projected with [`tracekit_schema::Camera`]: extrinsic, pinhole, plumb-bob distortion, and the
//! stored image's flip. A point behind the camera gives no pixel; a point in front of the
//! camera but outside the image is returned as projected and the quality stage marks it
//! invalid (`outside`), never clamped.

use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use tracekit_schema::{Camera, CameraMeta, Pose, Step};

use crate::error::{Error, Result, StateProblem};
use crate::method::{EpisodeInput, FramePoint, PointMethod};

/// Settings of [`Projection`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ProjectionOptions {
    /// Tool point in the end-effector frame (m).
    pub tool_offset: [f64; 3],
}

impl ProjectionOptions {
    /// No tool offset: the end-effector position itself is projected.
    pub fn new() -> Self {
        Self::default()
    }

    /// The tool point in the end-effector frame, metres.
    pub fn tool_offset(mut self, offset: [f64; 3]) -> Self {
        self.tool_offset = offset;
        self
    }
}

/// Projection of the tool point with a calibrated camera.
#[derive(Debug, Clone)]
pub struct Projection {
    camera: Camera,
    camera_from_base: Pose,
    tool_offset: Vector3<f64>,
}

impl Projection {
    /// For the camera `camera` of the dataset at `dataset` (named in errors). Fails when the
    /// camera has no calibration or no extrinsic, naming the camera and the alternatives.
    pub fn new(dataset: &Path, camera: &CameraMeta, options: &ProjectionOptions) -> Result<Self> {
        let Some(calibration) = camera.calibration else {
            return Err(Error::MissingCalibration {
                dataset: dataset.to_path_buf(),
                camera: camera.name.clone(),
            });
        };
        let Some(base_from_camera) = calibration.base_from_camera else {
            return Err(Error::MissingExtrinsic {
                dataset: dataset.to_path_buf(),
                camera: camera.name.clone(),
            });
        };
        calibration.check()?;
        if calibration.width != camera.width || calibration.height != camera.height {
            return Err(Error::CalibrationSize {
                dataset: dataset.to_path_buf(),
                camera: camera.name.clone(),
                image: (camera.width, camera.height),
                calibration: (calibration.width, calibration.height),
            });
        }
        if options.tool_offset.iter().any(|v| !v.is_finite()) {
            return Err(Error::ToolOffsetNotFinite {
                offset: options.tool_offset,
            });
        }
        Ok(Self::from_camera(calibration, base_from_camera, options))
    }

    fn from_camera(camera: Camera, base_from_camera: Pose, options: &ProjectionOptions) -> Self {
        Self {
            camera,
            camera_from_base: base_from_camera.inverse(),
            tool_offset: Vector3::from(options.tool_offset),
        }
    }

    /// The tool point of a state (`observation.state`) in the base frame.
    pub fn tool_point(&self, state: &[f32; 8]) -> Option<Vector3<f64>> {
        let p = Vector3::new(
            f64::from(state[0]),
            f64::from(state[1]),
            f64::from(state[2]),
        );
        if !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        if self.tool_offset == Vector3::zeros() {
            return Some(p);
        }
        let q = Quaternion::new(
            f64::from(state[6]),
            f64::from(state[3]),
            f64::from(state[4]),
            f64::from(state[5]),
        );
        if !q.coords.iter().all(|v| v.is_finite()) || q.norm() < 1e-6 {
            return None;
        }
        Some(p + UnitQuaternion::from_quaternion(q) * self.tool_offset)
    }

    /// The stored-image pixel of a base-frame point, `None` behind the camera.
    pub fn project(&self, point_in_base: &Vector3<f64>) -> Option<[f64; 2]> {
        let p = self.camera_from_base.transform_point(point_in_base);
        self.camera.project_camera(&p).map(|px| [px.x, px.y])
    }

    fn point_of(&self, episode: i64, frame: i64, step: &Step) -> Result<FramePoint> {
        let tool = self.tool_point(&step.state).ok_or(Error::BadState {
            episode,
            frame,
            problem: StateProblem::Pose(step.state),
        })?;
        Ok(match self.project(&tool) {
            Some(px) => FramePoint::found(px, 1.0),
            None => FramePoint::missing(),
        })
    }
}

impl PointMethod for Projection {
    fn name(&self) -> &str {
        "projection"
    }

    fn needs_images(&self) -> bool {
        false
    }

    fn points(&self, episode: &EpisodeInput<'_>) -> Result<Vec<FramePoint>> {
        episode
            .steps
            .iter()
            .zip(episode.frame_indices)
            .map(|(step, frame)| self.point_of(episode.episode_index(), *frame, step))
            .collect()
    }

    fn info(&self) -> serde_json::Value {
        serde_json::json!({ "tool_offset": self.tool_offset.as_slice() })
    }
}

/// Parses `x,y,z` (metres).
pub fn parse_tool_offset(text: &str) -> Result<[f64; 3]> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .map_err(|source| Error::ToolOffsetNumber {
                    text: text.to_string(),
                    value: v.to_string(),
                    source,
                })
        })
        .collect::<Result<_>>()?;
    match values[..] {
        [x, y, z] if [x, y, z].iter().all(|v| v.is_finite()) => Ok([x, y, z]),
        _ => Err(Error::ToolOffsetShape {
            text: text.to_string(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracekit_schema::{CameraRole, Distortion, ImageFlip};

    /// A camera 1 m above the base origin looking straight down (optical z = -base z).
    fn overhead(flip: ImageFlip, distortion: Option<Distortion>) -> Camera {
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let mut cam = Camera::pinhole(320, 240, 250.0, 250.0, 159.5, 119.5)
            .with_base_from_camera(Pose::new(Vector3::new(0.0, 0.0, 1.0), rotation))
            .with_flip(flip);
        cam.distortion = distortion;
        cam
    }

    fn meta(calibration: Option<Camera>) -> CameraMeta {
        CameraMeta {
            name: "third_view".into(),
            role: CameraRole::ThirdView,
            width: 320,
            height: 240,
            encoding: "jpeg".into(),
            calibration,
        }
    }

    fn state(p: [f32; 3], q_xyzw: [f32; 4]) -> [f32; 8] {
        [
            p[0], p[1], p[2], q_xyzw[0], q_xyzw[1], q_xyzw[2], q_xyzw[3], 0.0,
        ]
    }

    #[test]
    fn projects_through_the_centre_and_off_axis() {
        let m = meta(Some(overhead(ImageFlip::None, None)));
        let proj = Projection::new(Path::new("ds"), &m, &ProjectionOptions::new()).unwrap();
        let centre = proj
            .tool_point(&state([0.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]))
            .unwrap();
        let [cx, cy] = proj.project(&centre).unwrap();
        assert!(
            (cx - 159.5).abs() < 1e-9 && (cy - 119.5).abs() < 1e-9,
            "{cx} {cy}"
        );
        // 0.1 m along base x at 0.5 m depth: +50 px in x; base y maps to -optical y.
        let off = proj
            .tool_point(&state([0.1, 0.1, 0.5], [0.0, 0.0, 0.0, 1.0]))
            .unwrap();
        let [x, y] = proj.project(&off).unwrap();
        assert!(
            (x - 209.5).abs() < 1e-5 && (y - 69.5).abs() < 1e-5,
            "{x} {y}"
        );
    }

    #[test]
    fn flip_and_distortion_are_applied() {
        let point = Vector3::new(0.1, 0.1, 0.5);
        let plain = Projection::from_camera(
            overhead(ImageFlip::None, None),
            overhead(ImageFlip::None, None).base_from_camera.unwrap(),
            &ProjectionOptions::new(),
        );
        let flipped_cam = overhead(ImageFlip::Vertical, None);
        let flipped = Projection::from_camera(
            flipped_cam,
            flipped_cam.base_from_camera.unwrap(),
            &ProjectionOptions::new(),
        );
        let [x, y] = plain.project(&point).unwrap();
        let [fx, fy] = flipped.project(&point).unwrap();
        assert_eq!(fx, x);
        assert!((fy - (239.0 - y)).abs() < 1e-9);
        let d = Distortion {
            k1: -0.2,
            ..Distortion::default()
        };
        let distorted_cam = overhead(ImageFlip::None, Some(d));
        let distorted = Projection::from_camera(
            distorted_cam,
            distorted_cam.base_from_camera.unwrap(),
            &ProjectionOptions::new(),
        );
        let [dx, dy] = distorted.project(&point).unwrap();
        // Barrel distortion pulls the point towards the centre: r^2 = 0.08, factor 0.984.
        assert!((dx - (159.5 + 50.0 * 0.984)).abs() < 1e-9, "{dx}");
        assert!((dy - (119.5 - 50.0 * 0.984)).abs() < 1e-9, "{dy}");
        // The same numbers as the schema's own projection.
        let same = distorted_cam.project(&point).unwrap();
        assert!((same.x - dx).abs() < 1e-9 && (same.y - dy).abs() < 1e-9);
    }

    #[test]
    fn tool_offset_rotates_with_the_end_effector() {
        let m = meta(Some(overhead(ImageFlip::None, None)));
        let proj = Projection::new(
            Path::new("ds"),
            &m,
            &ProjectionOptions::new().tool_offset([0.0, 0.0, 0.1]),
        )
        .unwrap();
        // Rotated 90 degrees about base y: the ee's z axis points along base x.
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let tool = proj
            .tool_point(&state([0.0, 0.0, 0.5], [0.0, s, 0.0, s]))
            .unwrap();
        assert!((tool - Vector3::new(0.1, 0.0, 0.5)).norm() < 1e-6, "{tool}");
    }

    #[test]
    fn behind_the_camera_is_missing_and_outside_is_kept_unclamped() {
        let m = meta(Some(overhead(ImageFlip::None, None)));
        let proj = Projection::new(Path::new("ds"), &m, &ProjectionOptions::new()).unwrap();
        let record = tracekit_schema::EpisodeRecord {
            episode_index: 4,
            task_index: 0,
            length: 2,
            success: true,
            source: "x".into(),
            start_time_ns: 0,
            steps_file: "steps/part-00000.parquet".into(),
        };
        let step = |p: [f32; 3]| Step {
            timestamp: 0.0,
            time_ns: 0,
            images: vec![],
            state: state(p, [0.0, 0.0, 0.0, 1.0]),
            action: [0.0; 7],
            joints: None,
        };
        // Above the camera (z = 1.5 > 1): behind it. Far to the side: in front, outside.
        let steps = vec![step([0.0, 0.0, 1.5]), step([3.0, 0.0, 0.5])];
        let input = EpisodeInput {
            record: &record,
            camera: &m,
            camera_index: 0,
            steps: &steps,
            frame_indices: &[0, 1],
        };
        let points = proj.points(&input).unwrap();
        assert_eq!(points[0], FramePoint::missing());
        let [x, _] = points[1].point_px.unwrap();
        assert!(x > 320.0, "not clamped: {x}");
        // A NaN state is an error naming the episode and frame.
        let bad = vec![step([f32::NAN, 0.0, 0.5])];
        let input = EpisodeInput {
            steps: &bad,
            frame_indices: &[0],
            ..input
        };
        let err = proj.points(&input).unwrap_err().to_string();
        assert!(err.contains("episode 4 frame 0"), "{err}");
    }

    #[test]
    fn missing_calibration_names_the_camera() {
        let err = Projection::new(
            Path::new("/data/ds"),
            &meta(None),
            &ProjectionOptions::new(),
        )
        .unwrap_err();
        assert!(matches!(err, Error::MissingCalibration { .. }), "{err}");
        let err = err.to_string();
        assert!(err.contains("`third_view`"), "{err}");
        // The alternatives are the command line's to name.
        assert!(!err.contains("--method"), "{err}");
        let mut no_extrinsic = overhead(ImageFlip::None, None);
        no_extrinsic.base_from_camera = None;
        let err = Projection::new(
            Path::new("/data/ds"),
            &meta(Some(no_extrinsic)),
            &ProjectionOptions::new(),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("base_from_camera"), "{err}");
    }

    #[test]
    fn tool_offset_parsing() {
        assert_eq!(parse_tool_offset("0, 0,0.1").unwrap(), [0.0, 0.0, 0.1]);
        assert_eq!(parse_tool_offset("-0.01,0,0").unwrap(), [-0.01, 0.0, 0.0]);
        assert!(parse_tool_offset("1,2").is_err());
        assert!(parse_tool_offset("a,b,c").is_err());
        assert!(parse_tool_offset("1,2,inf").is_err());
    }
}
