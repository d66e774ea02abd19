//! MuJoCo XML (MJCF) camera definitions: intrinsics and extrinsics of the LIBERO/robosuite
//! agentview camera.
//!
//! A MuJoCo camera looks down its own -z axis with +y up and +x right; tracekit cameras use
//! the OpenCV optical frame (x right, y down, z forward), so the optical frame is the MuJoCo
//! camera frame turned by 180 degrees about its x axis. The pose is composed through the
//! camera's parent bodies into the MuJoCo world frame, which is the frame LIBERO and robosuite
//! report `ee_pos` in: for these files "base" means the world frame.
//!
//! Intrinsics follow MuJoCo: square pixels, principal point at the image centre, and
//! `f = 0.5 H / tan(fovy / 2)` with `fovy` in degrees (45 when absent), whatever the
//! compiler's angle unit.
//!
//! ```
//! use tracekit_convert::mjcf;
//! use tracekit_schema::ImageFlip;
//! let xml = r#"<mujoco><worldbody>
//!   <camera name="agentview" pos="0.5 0 1.35" quat="0.653098 0.271041 0.271041 0.653098"/>
//! </worldbody></mujoco>"#;
//! let cam = mjcf::find_camera(xml, "agentview").unwrap();
//! let camera = cam.to_camera(128, 128, ImageFlip::Vertical);
//! assert!((camera.intrinsics.fx - 154.51).abs() < 0.01);
//! ```

use nalgebra::{Matrix3, Quaternion, Rotation3, Unit, UnitQuaternion, Vector3};
use tracekit_schema::{Camera, ImageFlip, Pose};

/// MuJoCo's default vertical field of view, degrees.
pub const DEFAULT_FOVY_DEG: f64 = 45.0;

/// What is wrong with an MJCF document.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MjcfError {
    /// The document does not parse as XML.
    #[error("not valid XML: {0}")]
    Xml(#[source] roxmltree::Error),
    /// The model has no `<worldbody>`.
    #[error("no <worldbody> in the model")]
    NoWorldbody,
    /// The model has no camera of that name.
    #[error("no camera named {name:?} in the model (cameras: {})", available.join(", "))]
    NoCamera {
        /// The camera asked for.
        name: String,
        /// The cameras the model has.
        available: Vec<String>,
    },
    /// An attribute of an element does not parse or is out of range.
    #[error("<{element}{}> attribute {attribute}={value:?}: {problem}", name.as_ref().map(|n| format!(" name={n:?}")).unwrap_or_default())]
    BadAttribute {
        /// The element (`camera`, `body`).
        element: String,
        /// Its `name` attribute, if it has one.
        name: Option<String>,
        /// The attribute.
        attribute: String,
        /// The attribute's text.
        value: String,
        /// What is wrong with it.
        problem: AttributeProblem,
    },
}

/// What is wrong with an attribute's value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AttributeProblem {
    /// A number does not parse.
    #[error("{0}")]
    Number(#[source] std::num::ParseFloatError),
    /// A number is NaN or infinite.
    #[error("not finite")]
    NotFinite,
    /// The attribute has another count of numbers than it needs.
    #[error("expected {expected} numbers")]
    Count {
        /// Numbers needed.
        expected: usize,
    },
    /// A camera's `fovy` is not strictly between 0 and 180 degrees.
    #[error("must be in (0, 180) degrees")]
    FieldOfView,
    /// A `quat` of zero length.
    #[error("zero quaternion")]
    ZeroQuaternion,
    /// An `axisangle` or `zaxis` of zero length.
    #[error("zero axis")]
    ZeroAxis,
    /// An `xyaxes` whose x axis has zero length.
    #[error("zero x axis")]
    ZeroXAxis,
    /// An `xyaxes` whose y axis is parallel to its x axis.
    #[error("y axis parallel to x")]
    ParallelAxes,
}

/// A camera of an MJCF model.
#[derive(Debug, Clone, PartialEq)]
pub struct MjcfCamera {
    /// The camera's `name` attribute.
    pub name: String,
    /// The MuJoCo camera frame (-z forward, +y up) in the world frame.
    pub world_from_mujoco_camera: Pose,
    /// Vertical field of view, degrees.
    pub fovy_deg: f64,
    /// The body the camera is attached to (`None`: the world body).
    pub body: Option<String>,
}

impl MjcfCamera {
    /// The OpenCV optical frame (x right, y down, z forward) in the world frame.
    pub fn world_from_camera(&self) -> Pose {
        let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        self.world_from_mujoco_camera
            .compose(&Pose::new(Vector3::zeros(), flip))
    }

    /// The camera as tracekit stores it for images of `width` x `height` pixels stored with
    /// `flip` (LIBERO: [`ImageFlip::Vertical`]).
    pub fn to_camera(&self, width: u32, height: u32, flip: ImageFlip) -> Camera {
        Camera::from_fovy(width, height, self.fovy_deg.to_radians())
            .with_base_from_camera(self.world_from_camera())
            .with_flip(flip)
    }
}

/// Every camera of the model, with its pose composed through its parent bodies.
pub fn cameras(xml: &str) -> Result<Vec<MjcfCamera>, MjcfError> {
    let doc = roxmltree::Document::parse(xml).map_err(MjcfError::Xml)?;
    let root = doc.root_element();
    let degrees = root
        .descendants()
        .find(|n| n.has_tag_name("compiler"))
        .and_then(|c| c.attribute("angle"))
        .map(|a| a != "radian")
        .unwrap_or(true); // MJCF's default angle unit is degrees
    let mut out = Vec::new();
    let mut found_world = false;
    for world in root.descendants().filter(|n| n.has_tag_name("worldbody")) {
        found_world = true;
        walk(world, Pose::identity(), None, degrees, &mut out)?;
    }
    if !found_world {
        return Err(MjcfError::NoWorldbody);
    }
    Ok(out)
}

/// The camera called `name` (e.g. `agentview`).
pub fn find_camera(xml: &str, name: &str) -> Result<MjcfCamera, MjcfError> {
    let all = cameras(xml)?;
    let available: Vec<String> = all.iter().map(|c| c.name.clone()).collect();
    all.into_iter()
        .find(|c| c.name == name)
        .ok_or_else(|| MjcfError::NoCamera {
            name: name.to_string(),
            available,
        })
}

fn walk(
    node: roxmltree::Node<'_, '_>,
    world_from_node: Pose,
    body: Option<&str>,
    degrees: bool,
    out: &mut Vec<MjcfCamera>,
) -> Result<(), MjcfError> {
    for child in node.children().filter(|n| n.is_element()) {
        match child.tag_name().name() {
            "body" => {
                let local = local_pose(child, degrees)?;
                let name = child.attribute("name");
                walk(
                    child,
                    world_from_node.compose(&local),
                    name.or(body),
                    degrees,
                    out,
                )?;
            }
            "camera" => {
                let local = local_pose(child, degrees)?;
                let fovy_deg = match child.attribute("fovy") {
                    Some(v) => parse_f64s::<1>(child, "fovy", v)?[0],
                    None => DEFAULT_FOVY_DEG,
                };
                if !(fovy_deg > 0.0 && fovy_deg < 180.0) {
                    return Err(bad(
                        child,
                        "fovy",
                        &fovy_deg.to_string(),
                        AttributeProblem::FieldOfView,
                    ));
                }
                out.push(MjcfCamera {
                    name: child.attribute("name").unwrap_or_default().to_string(),
                    world_from_mujoco_camera: world_from_node.compose(&local),
                    fovy_deg,
                    body: body.map(str::to_string),
                });
            }
            _ => {}
        }
    }
    Ok(())
}

fn bad(
    node: roxmltree::Node<'_, '_>,
    attribute: &str,
    value: &str,
    problem: AttributeProblem,
) -> MjcfError {
    MjcfError::BadAttribute {
        element: node.tag_name().name().to_string(),
        name: node.attribute("name").map(str::to_string),
        attribute: attribute.to_string(),
        value: value.to_string(),
        problem,
    }
}

fn parse_f64s<const N: usize>(
    node: roxmltree::Node<'_, '_>,
    attribute: &str,
    value: &str,
) -> Result<[f64; N], MjcfError> {
    let parsed: Result<Vec<f64>, _> = value.split_whitespace().map(str::parse::<f64>).collect();
    let parsed = parsed.map_err(|e| bad(node, attribute, value, AttributeProblem::Number(e)))?;
    if parsed.iter().any(|v| !v.is_finite()) {
        return Err(bad(node, attribute, value, AttributeProblem::NotFinite));
    }
    parsed.try_into().map_err(|_| {
        bad(
            node,
            attribute,
            value,
            AttributeProblem::Count { expected: N },
        )
    })
}

/// `pos` and the orientation (`quat` w x y z, `axisangle`, `xyaxes`, `zaxis` or `euler` xyz)
/// of a body or camera relative to its parent.
fn local_pose(node: roxmltree::Node<'_, '_>, degrees: bool) -> Result<Pose, MjcfError> {
    let position = match node.attribute("pos") {
        Some(v) => Vector3::from(parse_f64s::<3>(node, "pos", v)?),
        None => Vector3::zeros(),
    };
    let angle = |a: f64| if degrees { a.to_radians() } else { a };
    let rotation = if let Some(v) = node.attribute("quat") {
        let [w, x, y, z] = parse_f64s::<4>(node, "quat", v)?;
        let q = Quaternion::new(w, x, y, z);
        if q.norm() < 1e-9 {
            return Err(bad(node, "quat", v, AttributeProblem::ZeroQuaternion));
        }
        UnitQuaternion::from_quaternion(q)
    } else if let Some(v) = node.attribute("axisangle") {
        let [x, y, z, a] = parse_f64s::<4>(node, "axisangle", v)?;
        let axis = Unit::try_new(Vector3::new(x, y, z), 1e-12)
            .ok_or_else(|| bad(node, "axisangle", v, AttributeProblem::ZeroAxis))?;
        UnitQuaternion::from_axis_angle(&axis, angle(a))
    } else if let Some(v) = node.attribute("xyaxes") {
        let [a, b, c, d, e, f] = parse_f64s::<6>(node, "xyaxes", v)?;
        let x = Vector3::new(a, b, c);
        let y = Vector3::new(d, e, f);
        let x = x
            .try_normalize(1e-12)
            .ok_or_else(|| bad(node, "xyaxes", v, AttributeProblem::ZeroXAxis))?;
        let y = (y - x * x.dot(&y))
            .try_normalize(1e-12)
            .ok_or_else(|| bad(node, "xyaxes", v, AttributeProblem::ParallelAxes))?;
        let z = x.cross(&y);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ))
    } else if let Some(v) = node.attribute("zaxis") {
        let z = Vector3::from(parse_f64s::<3>(node, "zaxis", v)?);
        let z = z
            .try_normalize(1e-12)
            .ok_or_else(|| bad(node, "zaxis", v, AttributeProblem::ZeroAxis))?;
        UnitQuaternion::rotation_between(&Vector3::z(), &z).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        })
    } else if let Some(v) = node.attribute("euler") {
        // MJCF's default eulerseq "xyz": rotations about the moving axes x, then y, then z.
        let [a, b, c] = parse_f64s::<3>(node, "euler", v)?;
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), angle(a))
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle(b))
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle(c))
    } else {
        UnitQuaternion::identity()
    };
    Ok(Pose::new(position, rotation))
}

/// An MJCF document with one world-body camera at `world_from_camera` (OpenCV optical frame)
/// whose vertical field of view matches `camera`'s focal length; used by the LIBERO writer.
pub fn model_with_camera(name: &str, camera: &Camera, world_from_camera: &Pose) -> String {
    let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let mj = world_from_camera.compose(&Pose::new(Vector3::zeros(), flip));
    let q = mj.rotation.quaternion();
    let p = mj.position;
    let fovy_deg = (2.0 * (0.5 * camera.height as f64 / camera.intrinsics.fy).atan()).to_degrees();
    format!(
        "<mujoco model=\"tracekit\">\n  <compiler angle=\"radian\"/>\n  <worldbody>\n    \
         <camera mode=\"fixed\" name=\"{name}\" pos=\"{} {} {}\" quat=\"{} {} {} {}\" fovy=\"{}\"/>\n  \
         </worldbody>\n</mujoco>\n",
        p.x, p.y, p.z, q.w, q.i, q.j, q.k, fovy_deg
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    const MODEL: &str = r#"<mujoco model="t"><compiler angle="radian"/>
      <worldbody>
        <camera name="top" pos="0 0 2"/>
        <body name="arm" pos="1 0 0" quat="0.7071068 0 0 0.7071068">
          <body name="hand" pos="0 1 0">
            <camera name="wrist" pos="0 0 0.1" fovy="75"/>
          </body>
        </body>
      </worldbody></mujoco>"#;

    #[test]
    fn poses_compose_through_parent_bodies() {
        let cams = cameras(MODEL).unwrap();
        assert_eq!(cams.len(), 2);
        let wrist = &cams[1];
        assert_eq!(wrist.body.as_deref(), Some("hand"));
        assert_eq!(wrist.fovy_deg, 75.0);
        // arm at x=1 turned 90 degrees about z: the hand's local +y is world -x.
        let p = wrist.world_from_mujoco_camera.position;
        assert!((p - Vector3::new(0.0, 0.0, 0.1)).norm() < 1e-6, "{p}");
        assert_eq!(cams[0].fovy_deg, DEFAULT_FOVY_DEG);
    }

    #[test]
    fn a_camera_looking_down_sees_the_origin_at_the_centre() {
        let top = find_camera(MODEL, "top").unwrap();
        let camera = top.to_camera(64, 48, ImageFlip::None);
        let px = camera.project(&Vector3::new(0.0, 0.0, 0.0)).unwrap();
        assert!((px.x - 31.5).abs() < 1e-9 && (px.y - 23.5).abs() < 1e-9);
        // MuJoCo's +y (image up) is world +y for this camera: a point at +y is above the centre.
        let up = camera.project(&Vector3::new(0.0, 0.5, 0.0)).unwrap();
        assert!(up.y < 23.5, "{up}");
        let right = camera.project(&Vector3::new(0.5, 0.0, 0.0)).unwrap();
        assert!(right.x > 31.5, "{right}");
    }

    #[test]
    fn errors_name_the_problem() {
        assert!(matches!(
            find_camera(MODEL, "agentview"),
            Err(MjcfError::NoCamera { available, .. }) if available == ["top", "wrist"]
        ));
        let bad = r#"<mujoco><worldbody><camera name="c" pos="0 0"/></worldbody></mujoco>"#;
        let err = cameras(bad).unwrap_err().to_string();
        assert!(err.contains("pos") && err.contains("3 numbers"), "{err}");
        assert!(matches!(cameras("<mujoco>"), Err(MjcfError::Xml(_))));
        assert_eq!(cameras("<mujoco/>"), Err(MjcfError::NoWorldbody));
    }

    #[test]
    fn written_models_read_back() {
        let cam = Camera::pinhole(320, 240, 250.0, 250.0, 159.5, 119.5);
        let pose = Pose::new(
            Vector3::new(0.4, -0.2, 0.9),
            UnitQuaternion::from_euler_angles(2.1, -0.3, 0.7),
        );
        let xml = model_with_camera("agentview", &cam, &pose);
        let back = find_camera(&xml, "agentview")
            .unwrap()
            .to_camera(320, 240, ImageFlip::Vertical);
        assert!((back.intrinsics.fy - 250.0).abs() < 1e-6);
        let b = back.base_from_camera.unwrap();
        assert!((b.position - pose.position).norm() < 1e-9);
        assert!(b.rotation.angle_to(&pose.rotation) < 1e-9);
        assert_eq!(back.flip, ImageFlip::Vertical);
    }
}
