//! The cameras: a fixed third-view camera looking down at the table at an angle, and a wrist
//! camera riding on the end effector.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use tracekit_schema::{Camera, ImageFlip, Pose};

use crate::render::GripperLook;

/// Vertical field of view of the third-view camera.
pub const THIRD_VIEW_FOVY_RAD: f64 = 0.85;
/// Vertical field of view of the wrist camera (a wide lens, as wrist cameras have).
pub const WRIST_FOVY_RAD: f64 = 1.3;

/// The two cameras of a rig.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    /// Calibrated, with `base_from_camera`.
    pub third_view: Camera,
    /// Intrinsics only; its pose is `ee_pose * tool_from_wrist` at each frame.
    pub wrist: Camera,
    /// The wrist camera's pose on the end effector.
    pub tool_from_wrist: Pose,
    /// What the gripper looks like.
    pub gripper: GripperLook,
}

/// The pose of a camera at `eye` looking at `target`, as an OpenCV optical frame (x right,
/// y down, z forward), with the base z axis up in the image.
pub fn look_at(eye: Vector3<f64>, target: Vector3<f64>) -> Pose {
    let forward = (target - eye).normalize();
    let right = forward
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::x);
    let down = forward.cross(&right);
    let m = Matrix3::from_columns(&[right, down, forward]);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Pose::new(eye, rotation)
}

impl Rig {
    /// The standard rig for images of `width` x `height` pixels, stored as `flip` says.
    pub fn new(width: u32, height: u32, flip: ImageFlip) -> Rig {
        let base_from_camera = look_at(
            Vector3::new(1.08, 0.28, 0.58),
            Vector3::new(0.52, 0.0, 0.10),
        );
        let third_view = Camera::from_fovy(width, height, THIRD_VIEW_FOVY_RAD)
            .with_base_from_camera(base_from_camera)
            .with_flip(flip);
        let wrist = Camera::from_fovy(width, height, WRIST_FOVY_RAD).with_flip(flip);
        // Beside the palm and above it, tilted so that the fingers show at the bottom.
        let tool_from_wrist = Pose::new(
            Vector3::new(0.0, -0.075, -0.11),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -0.3),
        );
        Rig {
            third_view,
            wrist,
            tool_from_wrist,
            gripper: GripperLook::Magenta,
        }
    }

    /// The same rig with the third-view camera's eye moved by `offset_m` (base frame), still
    /// looking at the same point of the table.
    pub fn with_third_view_moved(&self, offset_m: [f64; 3]) -> Rig {
        let pose = self
            .third_view
            .base_from_camera
            .unwrap_or_else(Pose::identity);
        let target = pose.transform_point(&Vector3::new(0.0, 0.0, 1.0));
        let forward = (target - pose.position).normalize();
        // The point of the table (z = 0.10) the camera looks at.
        let s = if forward.z.abs() > 1e-9 {
            (0.10 - pose.position.z) / forward.z
        } else {
            1.0
        };
        let look = pose.position + forward * s;
        let eye = pose.position + Vector3::new(offset_m[0], offset_m[1], offset_m[2]);
        Rig {
            third_view: self.third_view.with_base_from_camera(look_at(eye, look)),
            ..self.clone()
        }
    }

    /// The wrist camera placed at end-effector pose `ee`.
    pub fn wrist_at(&self, ee: &Pose) -> Camera {
        self.wrist
            .with_base_from_camera(ee.compose(&self.tool_from_wrist))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{WORKSPACE_X, WORKSPACE_Y};

    #[test]
    fn the_workspace_and_the_home_area_are_in_view() {
        let rig = Rig::new(320, 240, ImageFlip::None);
        let cam = &rig.third_view;
        for x in [WORKSPACE_X.0, WORKSPACE_X.1] {
            for y in [WORKSPACE_Y.0, WORKSPACE_Y.1] {
                for z in [0.0, 0.25] {
                    let px = cam.project(&Vector3::new(x, y, z)).unwrap();
                    assert!(cam.contains(&px), "({x}, {y}, {z}) -> {px:?}");
                }
            }
        }
        let home = cam.project(&Vector3::new(0.30, 0.08, 0.30)).unwrap();
        assert!(cam.contains(&home), "{home:?}");
        // Up in the world is up in the image.
        let low = cam.project(&Vector3::new(0.5, 0.0, 0.0)).unwrap();
        let high = cam.project(&Vector3::new(0.5, 0.0, 0.1)).unwrap();
        assert!(high.y < low.y);
    }

    #[test]
    fn the_fingers_show_at_the_bottom_of_the_wrist_image() {
        let rig = Rig::new(320, 240, ImageFlip::None);
        let ee = Pose::new(
            Vector3::new(0.5, 0.0, 0.2),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let cam = rig.wrist_at(&ee);
        let tip = ee.transform_point(&Vector3::new(0.046, 0.0, 0.06));
        let px = cam.project(&tip).unwrap();
        assert!(cam.contains(&px) && px.y > 120.0, "{px:?}");
    }
}
