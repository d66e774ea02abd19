//! Poses, pose deltas and interpolation: the geometry every stage shares.
//!
//! A [`Pose`] is a position in metres and a unit quaternion; on disk the quaternion is stored
//! xyzw. The action of a step is the [`PoseDelta`] from its pose to the next one: the position
//! difference in the base frame and the rotation `R_next * R_t^-1` as an axis-angle vector.
//!
//! ```
//! use tracekit_schema::{Pose, StampedPose};
//! use tracekit_schema::interpolate;
//! let a = StampedPose { time_ns: 0, pose: Pose::identity() };
//! let b = StampedPose { time_ns: 10, pose: Pose::from_xyz_xyzw([1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap() };
//! assert!((interpolate(&a, &b, 5).position.x - 0.5).abs() < 1e-12);
//! ```

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::PoseProblem;
use crate::{Error, Result};

/// How far a stored quaternion's norm may be from 1 before it is rejected.
pub const UNIT_QUATERNION_TOLERANCE: f64 = 1e-3;

/// A rigid transform: a position (metres) and an orientation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position, metres.
    pub position: Vector3<f64>,
    /// Orientation.
    pub rotation: UnitQuaternion<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Pose::identity()
    }
}

impl Pose {
    /// No translation, no rotation.
    pub fn identity() -> Self {
        Pose {
            position: Vector3::zeros(),
            rotation: UnitQuaternion::identity(),
        }
    }

    /// A pose from a position (metres) and an orientation.
    pub fn new(position: Vector3<f64>, rotation: UnitQuaternion<f64>) -> Self {
        Pose { position, rotation }
    }

    /// A pose from a position and an xyzw quaternion as they are stored. Rejects non-finite
    /// values and quaternions whose norm is not within [`UNIT_QUATERNION_TOLERANCE`] of 1;
    /// accepted quaternions are normalised.
    pub fn from_xyz_xyzw(position: [f64; 3], xyzw: [f64; 4]) -> Result<Self> {
        if position.iter().chain(xyzw.iter()).any(|v| !v.is_finite()) {
            return Err(Error::InvalidPose(PoseProblem::NonFinite {
                position,
                xyzw,
            }));
        }
        let q = Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]);
        let norm = q.norm();
        if (norm - 1.0).abs() > UNIT_QUATERNION_TOLERANCE {
            return Err(Error::InvalidPose(PoseProblem::NotUnit { xyzw, norm }));
        }
        Ok(Pose {
            position: Vector3::from(position),
            rotation: UnitQuaternion::from_quaternion(q),
        })
    }

    /// The quaternion as stored on disk: x, y, z, w.
    pub fn xyzw(&self) -> [f64; 4] {
        let q = self.rotation.quaternion();
        [q.i, q.j, q.k, q.w]
    }

    /// The position as stored on disk: x, y, z (metres).
    pub fn xyz(&self) -> [f64; 3] {
        [self.position.x, self.position.y, self.position.z]
    }

    /// `self * other`: the pose of `other`'s frame expressed in `self`'s parent frame
    /// (`a_from_c = a_from_b.compose(&b_from_c)`).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::from_isometry(&(self.to_isometry() * other.to_isometry()))
    }

    /// The inverse transform (`b_from_a` from `a_from_b`).
    pub fn inverse(&self) -> Pose {
        Pose::from_isometry(&self.to_isometry().inverse())
    }

    /// Maps a point of this pose's frame into the parent frame.
    pub fn transform_point(&self, point: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * point + self.position
    }

    /// The pose as a nalgebra isometry.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.position), self.rotation)
    }

    /// A pose from a nalgebra isometry.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Pose {
        Pose {
            position: iso.translation.vector,
            rotation: iso.rotation,
        }
    }

    /// The motion from this pose to `next`, as a step's action stores it.
    pub fn delta_to(&self, next: &Pose) -> PoseDelta {
        let rotation = next.rotation * self.rotation.inverse();
        PoseDelta {
            position: next.position - self.position,
            rotation: rotation.scaled_axis(),
        }
    }
}

/// The motion between two poses: position difference (base frame, metres) and rotation
/// difference `R_next * R_t^-1` as an axis-angle vector (radians).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseDelta {
    /// Position difference, base frame, metres.
    pub position: Vector3<f64>,
    /// Rotation difference as an axis-angle vector, radians.
    pub rotation: Vector3<f64>,
}

impl PoseDelta {
    /// The pose reached by applying this delta to `pose` (the inverse of [`Pose::delta_to`]).
    pub fn apply_to(&self, pose: &Pose) -> Pose {
        Pose {
            position: pose.position + self.position,
            rotation: UnitQuaternion::from_scaled_axis(self.rotation) * pose.rotation,
        }
    }

    /// dx, dy, dz, rx, ry, rz.
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.position.x,
            self.position.y,
            self.position.z,
            self.rotation.x,
            self.rotation.y,
            self.rotation.z,
        ]
    }

    /// A delta from dx, dy, dz, rx, ry, rz (the inverse of [`PoseDelta::to_array`]).
    pub fn from_array(a: [f64; 6]) -> PoseDelta {
        PoseDelta {
            position: Vector3::new(a[0], a[1], a[2]),
            rotation: Vector3::new(a[3], a[4], a[5]),
        }
    }
}

/// A pose at a time on the recording clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    /// Time on the recording clock, nanoseconds.
    pub time_ns: i64,
    /// The pose at that time.
    pub pose: Pose,
}

/// The pose at `time_ns` between two stamped poses: linear in position, spherical-linear in
/// rotation (shortest arc). Times outside `[a, b]` are clamped to the nearer end: this never
/// extrapolates.
pub fn interpolate(a: &StampedPose, b: &StampedPose, time_ns: i64) -> Pose {
    let span = b.time_ns - a.time_ns;
    let t = if span <= 0 {
        0.0
    } else {
        ((time_ns - a.time_ns) as f64 / span as f64).clamp(0.0, 1.0)
    };
    lerp_slerp(&a.pose, &b.pose, t)
}

/// Position lerp and rotation slerp at fraction `t` in `[0, 1]` from `a` to `b`.
pub fn lerp_slerp(a: &Pose, b: &Pose, t: f64) -> Pose {
    let position = a.position + (b.position - a.position) * t;
    // Take the shorter arc: q and -q are the same rotation.
    let qa = a.rotation;
    let mut qb = b.rotation;
    if qa.quaternion().dot(qb.quaternion()) < 0.0 {
        qb = UnitQuaternion::new_unchecked(-qb.into_inner());
    }
    let rotation = qa
        .try_slerp(&qb, t, 1e-9)
        .unwrap_or_else(|| UnitQuaternion::new_normalize(qa.lerp(&qb, t)));
    Pose { position, rotation }
}

/// Serialised form of a pose: position and xyzw quaternion, as `dataset.json` stores it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseRecord {
    /// x, y, z, metres.
    pub position: [f64; 3],
    /// The quaternion x, y, z, w.
    pub xyzw: [f64; 4],
}

impl Serialize for Pose {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        PoseRecord {
            position: self.xyz(),
            xyzw: self.xyzw(),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Pose {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let r = PoseRecord::deserialize(d)?;
        Pose::from_xyz_xyzw(r.position, r.xyzw).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn pose_strategy() -> impl Strategy<Value = Pose> {
        (
            prop::array::uniform3(-2.0f64..2.0),
            prop::array::uniform3(-3.0f64..3.0),
        )
            .prop_map(|(p, r)| {
                Pose::new(
                    Vector3::from(p),
                    UnitQuaternion::from_scaled_axis(Vector3::from(r)),
                )
            })
    }

    proptest! {
        #[test]
        fn compose_then_invert_is_identity(a in pose_strategy(), b in pose_strategy()) {
            let ab = a.compose(&b);
            let back = a.inverse().compose(&ab);
            prop_assert!((back.position - b.position).norm() < 1e-9);
            prop_assert!(back.rotation.angle_to(&b.rotation) < 1e-9);
            let id = a.compose(&a.inverse());
            prop_assert!(id.position.norm() < 1e-9);
            prop_assert!(id.rotation.angle() < 1e-9);
        }

        #[test]
        fn delta_then_apply_returns_next(a in pose_strategy(), b in pose_strategy()) {
            let d = a.delta_to(&b);
            prop_assert!(d.rotation.norm() <= std::f64::consts::PI + 1e-9);
            let c = d.apply_to(&a);
            prop_assert!((c.position - b.position).norm() < 1e-9);
            prop_assert!(c.rotation.angle_to(&b.rotation) < 1e-7);
        }

        #[test]
        fn interpolation_hits_ends_and_stays_between(a in pose_strategy(), b in pose_strategy(), f in 0.0f64..1.0) {
            let sa = StampedPose { time_ns: 100, pose: a };
            let sb = StampedPose { time_ns: 1100, pose: b };
            let p0 = interpolate(&sa, &sb, 100);
            let p1 = interpolate(&sa, &sb, 1100);
            prop_assert!((p0.position - a.position).norm() < 1e-12);
            prop_assert!(p1.rotation.angle_to(&b.rotation) < 1e-7);
            let t = 100 + (f * 1000.0) as i64;
            let pm = interpolate(&sa, &sb, t);
            let total = a.rotation.angle_to(&b.rotation);
            prop_assert!(pm.rotation.angle_to(&a.rotation) <= total + 1e-7);
            prop_assert!(pm.rotation.angle_to(&b.rotation) <= total + 1e-7);
        }
    }

    #[test]
    fn rejects_non_unit_and_nan_quaternions() {
        assert!(Pose::from_xyz_xyzw([0.0; 3], [0.0, 0.0, 0.0, 2.0]).is_err());
        assert!(Pose::from_xyz_xyzw([f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_err());
        let p = Pose::from_xyz_xyzw([1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0005]).unwrap();
        assert!((p.rotation.quaternion().norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn interpolation_never_extrapolates() {
        let a = StampedPose {
            time_ns: 0,
            pose: Pose::identity(),
        };
        let b = StampedPose {
            time_ns: 10,
            pose: Pose::new(Vector3::new(1.0, 0.0, 0.0), UnitQuaternion::identity()),
        };
        assert_eq!(interpolate(&a, &b, 20).position.x, 1.0);
        assert_eq!(interpolate(&a, &b, -5).position.x, 0.0);
    }

    #[test]
    fn delta_of_a_quarter_turn_about_z() {
        let a = Pose::identity();
        let b = Pose::new(
            Vector3::new(0.1, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let d = a.delta_to(&b);
        assert!((d.rotation - Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)).norm() < 1e-12);
        assert!((d.position.x - 0.1).abs() < 1e-12);
    }
}
