//! Pinhole cameras with optional plumb-bob distortion, and projection into stored images.
//!
//! The camera frame is OpenCV's optical frame: x right, y down, z forward. Pixels follow
//! docs/format.md: origin at the top-left of the image *as stored*, integer coordinates at pixel
//! centres. A camera whose frames are stored flipped (LIBERO renders upside down) records the
//! flip, and [`Camera::project`] returns pixels in the stored image.
//!
//! ```
//! use nalgebra::Vector3;
//! use tracekit_schema::Camera;
//! let cam = Camera::pinhole(320, 240, 200.0, 200.0, 159.5, 119.5);
//! let px = cam.project(&Vector3::new(0.0, 0.0, 2.0)).unwrap();
//! assert_eq!((px.x, px.y), (159.5, 119.5));
//! assert!(cam.project(&Vector3::new(0.0, 0.0, -1.0)).is_none());
//! ```

use nalgebra::{Point2, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::CameraProblem;
use crate::geometry::Pose;
use crate::{Error, Result};

/// Focal lengths and principal point, in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x (integer coordinates at pixel centres).
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

/// Plumb-bob (Brown-Conrady) distortion as ROS CameraInfo and OpenCV store it: k1 k2 p1 p2 k3.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Distortion {
    /// First radial coefficient.
    pub k1: f64,
    /// Second radial coefficient.
    pub k2: f64,
    /// First tangential coefficient.
    pub p1: f64,
    /// Second tangential coefficient.
    pub p2: f64,
    /// Third radial coefficient.
    pub k3: f64,
}

/// How the stored image relates to the image the pinhole model forms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageFlip {
    /// Stored as formed.
    #[default]
    None,
    /// Stored upside down (rows reversed), as LIBERO/robosuite renders.
    Vertical,
    /// Stored mirrored (columns reversed).
    Horizontal,
    /// Both: rotated by 180 degrees.
    Both,
}

/// A calibrated camera. `base_from_camera` is the pose of the optical frame in the robot base
/// frame; without it the camera frame is taken as the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Width of the image, in pixels.
    pub width: u32,
    /// Height of the image, in pixels.
    pub height: u32,
    /// The pinhole.
    pub intrinsics: Intrinsics,
    /// The lens distortion (`None`: none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<Distortion>,
    /// The optical frame (x right, y down, z forward) in the robot base frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_from_camera: Option<Pose>,
    /// How the stored image is flipped relative to the pinhole's.
    #[serde(default)]
    pub flip: ImageFlip,
}

/// A ray in the base frame: all points `origin + s * direction`, `s > 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// The camera centre, metres.
    pub origin: Vector3<f64>,
    /// Unit length.
    pub direction: Vector3<f64>,
}

impl Ray {
    /// The point of the ray at depth `z` along the camera axis is not needed often; this gives
    /// the point at distance `s` along the ray.
    pub fn at(&self, s: f64) -> Vector3<f64> {
        self.origin + self.direction * s
    }
}

const MIN_DEPTH: f64 = 1e-9;

impl Camera {
    /// An undistorted, unflipped pinhole camera at the base origin.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Camera {
        Camera {
            width,
            height,
            intrinsics: Intrinsics { fx, fy, cx, cy },
            distortion: None,
            base_from_camera: None,
            flip: ImageFlip::None,
        }
    }

    /// A pinhole camera from a vertical field of view (radians), square pixels, principal
    /// point at the image centre (as MuJoCo defines its cameras): f = 0.5 H / tan(fovy / 2).
    pub fn from_fovy(width: u32, height: u32, fovy: f64) -> Camera {
        let f = 0.5 * height as f64 / (0.5 * fovy).tan();
        Camera::pinhole(
            width,
            height,
            f,
            f,
            (width as f64 - 1.0) / 2.0,
            (height as f64 - 1.0) / 2.0,
        )
    }

    /// Places the camera in the base frame.
    pub fn with_base_from_camera(mut self, base_from_camera: Pose) -> Camera {
        self.base_from_camera = Some(base_from_camera);
        self
    }

    /// Sets the lens distortion.
    pub fn with_distortion(mut self, distortion: Distortion) -> Camera {
        self.distortion = Some(distortion);
        self
    }

    /// Sets how the stored image is flipped.
    pub fn with_flip(mut self, flip: ImageFlip) -> Camera {
        self.flip = flip;
        self
    }

    /// Checks that the numbers describe a usable camera.
    pub fn check(&self) -> Result<()> {
        let k = &self.intrinsics;
        let finite = [k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite());
        if self.width == 0 || self.height == 0 || !finite || k.fx <= 0.0 || k.fy <= 0.0 {
            return Err(Error::InvalidCamera(CameraProblem::Unusable {
                width: self.width,
                height: self.height,
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            }));
        }
        Ok(())
    }

    /// The pixel (in the stored image) of a point in the base frame, or `None` when the
    /// point is behind the camera. The pixel may lie outside the image: see [`Self::contains`].
    pub fn project(&self, point_in_base: &Vector3<f64>) -> Option<Point2<f64>> {
        let p = match &self.base_from_camera {
            Some(base_from_camera) => base_from_camera.inverse().transform_point(point_in_base),
            None => *point_in_base,
        };
        self.project_camera(&p)
    }

    /// The pixel (in the stored image) of a point in the camera's optical frame.
    pub fn project_camera(&self, point_in_camera: &Vector3<f64>) -> Option<Point2<f64>> {
        // NaN depth is behind too.
        if point_in_camera.z.is_nan() || point_in_camera.z <= MIN_DEPTH {
            return None;
        }
        let x = point_in_camera.x / point_in_camera.z;
        let y = point_in_camera.y / point_in_camera.z;
        let (x, y) = match &self.distortion {
            Some(d) => distort(d, x, y),
            None => (x, y),
        };
        let k = &self.intrinsics;
        let px = Point2::new(k.fx * x + k.cx, k.fy * y + k.cy);
        Some(self.flip_px(px))
    }

    /// Whether a pixel lies inside the stored image (pixel centres at integers).
    pub fn contains(&self, px: &Point2<f64>) -> bool {
        px.x >= -0.5
            && px.y >= -0.5
            && px.x < self.width as f64 - 0.5
            && px.y < self.height as f64 - 0.5
    }

    /// The ray in the base frame of all points that project to `px` (a stored-image pixel).
    pub fn unproject(&self, px: &Point2<f64>) -> Ray {
        let px = self.flip_px(*px);
        let k = &self.intrinsics;
        let (mut x, mut y) = ((px.x - k.cx) / k.fx, (px.y - k.cy) / k.fy);
        if let Some(d) = &self.distortion {
            (x, y) = undistort(d, x, y);
        }
        let direction = Vector3::new(x, y, 1.0).normalize();
        match &self.base_from_camera {
            Some(base_from_camera) => Ray {
                origin: base_from_camera.position,
                direction: base_from_camera.rotation * direction,
            },
            None => Ray {
                origin: Vector3::zeros(),
                direction,
            },
        }
    }

    /// Maps between the pinhole image and the stored image (the flip is its own inverse).
    fn flip_px(&self, px: Point2<f64>) -> Point2<f64> {
        let (w, h) = (self.width as f64 - 1.0, self.height as f64 - 1.0);
        match self.flip {
            ImageFlip::None => px,
            ImageFlip::Vertical => Point2::new(px.x, h - px.y),
            ImageFlip::Horizontal => Point2::new(w - px.x, px.y),
            ImageFlip::Both => Point2::new(w - px.x, h - px.y),
        }
    }
}

fn distort(d: &Distortion, x: f64, y: f64) -> (f64, f64) {
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
    let xd = x * radial + 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
    (xd, yd)
}

/// Inverts [`distort`] by fixed-point iteration (as OpenCV's `undistortPoints`), then a few
/// Newton steps on the residual for accuracy.
fn undistort(d: &Distortion, xd: f64, yd: f64) -> (f64, f64) {
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (d.k1 + r2 * (d.k2 + r2 * d.k3));
        let dx = 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
        let dy = d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
        x = (xd - dx) / radial;
        y = (yd - dy) / radial;
    }
    for _ in 0..5 {
        let (fx, fy) = distort(d, x, y);
        let (ex, ey) = (fx - xd, fy - yd);
        if ex.abs() < 1e-15 && ey.abs() < 1e-15 {
            break;
        }
        // Numerical Jacobian of the distortion.
        let h = 1e-7;
        let (ax, ay) = distort(d, x + h, y);
        let (bx, by) = distort(d, x, y + h);
        let (j00, j10, j01, j11) = ((ax - fx) / h, (ay - fy) / h, (bx - fx) / h, (by - fy) / h);
        let det = j00 * j11 - j01 * j10;
        if det.abs() < 1e-12 {
            break;
        }
        x -= (j11 * ex - j01 * ey) / det;
        y -= (-j10 * ex + j00 * ey) / det;
    }
    (x, y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;
    use proptest::prelude::*;

    fn rig(flip: ImageFlip, distortion: Option<Distortion>) -> Camera {
        let base_from_camera = Pose::new(
            Vector3::new(0.6, -0.4, 0.8),
            UnitQuaternion::from_euler_angles(-2.3, 0.1, 0.6),
        );
        Camera {
            width: 320,
            height: 240,
            intrinsics: Intrinsics {
                fx: 260.0,
                fy: 255.0,
                cx: 161.0,
                cy: 118.5,
            },
            distortion,
            base_from_camera: Some(base_from_camera),
            flip,
        }
    }

    fn flips() -> impl Strategy<Value = ImageFlip> {
        prop_oneof![
            Just(ImageFlip::None),
            Just(ImageFlip::Vertical),
            Just(ImageFlip::Horizontal),
            Just(ImageFlip::Both)
        ]
    }

    proptest! {
        #[test]
        fn project_then_unproject_returns_the_ray(
            flip in flips(),
            distorted in any::<bool>(),
            u in 0.0f64..319.0, v in 0.0f64..239.0, depth in 0.2f64..5.0,
        ) {
            let d = distorted.then_some(Distortion { k1: -0.12, k2: 0.03, p1: 0.001, p2: -0.0015, k3: 0.0 });
            let cam = rig(flip, d);
            let ray = cam.unproject(&Point2::new(u, v));
            let point = ray.at(depth);
            let px = cam.project(&point).expect("in front of the camera");
            prop_assert!((px.x - u).abs() < 1e-6 && (px.y - v).abs() < 1e-6, "{px:?} vs {u},{v}");
        }
    }

    #[test]
    fn behind_the_camera_is_none() {
        let cam = rig(ImageFlip::None, None);
        let ray = cam.unproject(&Point2::new(100.0, 100.0));
        assert!(cam.project(&ray.at(-1.0)).is_none());
        assert!(cam.project(&ray.at(1.0)).is_some());
    }

    #[test]
    fn vertical_flip_mirrors_rows() {
        let cam = Camera::pinhole(320, 240, 200.0, 200.0, 159.5, 119.5);
        let p = Vector3::new(0.1, 0.2, 1.0);
        let a = cam.project(&p).unwrap();
        let b = cam.with_flip(ImageFlip::Vertical).project(&p).unwrap();
        assert_eq!(a.x, b.x);
        assert!((a.y + b.y - 239.0).abs() < 1e-12);
    }

    #[test]
    fn fovy_gives_mujoco_focal_length() {
        let cam = Camera::from_fovy(128, 128, 45f64.to_radians());
        assert!((cam.intrinsics.fy - 64.0 / (22.5f64.to_radians()).tan()).abs() < 1e-9);
    }

    #[test]
    fn contains_uses_pixel_centres() {
        let cam = Camera::pinhole(10, 10, 1.0, 1.0, 0.0, 0.0);
        assert!(cam.contains(&Point2::new(-0.5, 9.4)));
        assert!(!cam.contains(&Point2::new(9.5, 0.0)));
    }
}
