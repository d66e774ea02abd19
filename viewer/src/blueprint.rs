//! The layout the viewer opens with, sized for a 1600x1000 window: the third view with the
//! trace drawn over it on the left, the other cameras and the episode card under it; the 3-D
//! base frame, the plots and the gripper plot on the right. The time panel opens paused on
//! `frame_index`, collapsed to its scrubber; the selection panel starts collapsed, so the
//! views get the width.
//!
//! The SDK's [`Blueprint`] describes containers, views and panels; view properties it has no
//! builder for (the 3-D eye) are logged into the same blueprint store
//! before the blueprint is activated, so the viewer never shows a half-configured layout.

use rerun::blueprint::components::{Eye3DKind, PanelState, PlayState};
use rerun::blueprint::{
    Blueprint, BlueprintActivation, ContainerLike, Horizontal, SelectionPanel, Spatial2DView,
    Spatial3DView, Tabs, TextDocumentView, TimePanel, TimeSeriesView, Vertical,
};
use rerun::external::re_log_types::{BlueprintActivationCommand, StoreKind};
use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
use rerun::log::LogMsg;
use rerun::{AsComponents, EntityPath, RecordingStream, RecordingStreamBuilder};
use tracekit_schema::DatasetMeta;

use crate::error::{Error, Result};
use crate::log::{TIMELINE_FRAME, paths};

/// Vertical field of view of the viewer's 3-D eye (radians), used to frame the scene.
const EYE_FOV_Y: f32 = 55.0 * std::f32::consts::PI / 180.0;
/// Direction from the scene to the eye in the base frame (x forward, z up): in front of the
/// robot, to its right and above, so the path's spread in all three axes shows.
const EYE_DIRECTION: [f32; 3] = [1.0, -1.3, 0.9];
/// How much room is left around the framed scene (1 = the bounding sphere touches the edges).
const FRAMING_MARGIN: f32 = 1.1;

/// The region of the base frame the 3-D view is framed on: the end-effector path and the
/// third-view camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Framing {
    min: [f32; 3],
    max: [f32; 3],
}

impl Framing {
    /// The bounds of the finite points of `points`; `None` when there are none.
    pub fn around(points: impl IntoIterator<Item = [f32; 3]>) -> Option<Framing> {
        let mut framing: Option<Framing> = None;
        for p in points
            .into_iter()
            .filter(|p| p.iter().all(|v| v.is_finite()))
        {
            let f = framing.get_or_insert(Framing { min: p, max: p });
            f.min = std::array::from_fn(|i| f.min[i].min(p[i]));
            f.max = std::array::from_fn(|i| f.max[i].max(p[i]));
        }
        framing
    }

    /// The centre of the bounds, where the eye looks and orbits.
    pub fn look_target(&self) -> [f32; 3] {
        std::array::from_fn(|i| 0.5 * (self.min[i] + self.max[i]))
    }

    /// The eye position: along [`EYE_DIRECTION`] from the centre, far enough that the
    /// bounding sphere fits the vertical field of view with a margin.
    pub fn eye_position(&self) -> [f32; 3] {
        let centre = self.look_target();
        let half: [f32; 3] = std::array::from_fn(|i| 0.5 * (self.max[i] - self.min[i]));
        // A lone point (or a flat path) still gets a view a few centimetres across.
        let radius = (half[0] * half[0] + half[1] * half[1] + half[2] * half[2])
            .sqrt()
            .max(0.05);
        let distance = FRAMING_MARGIN * radius / (0.5 * EYE_FOV_Y).sin();
        let d = EYE_DIRECTION;
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        std::array::from_fn(|i| centre[i] + distance * d[i] / norm)
    }
}

/// A blueprint and the view properties logged beside it.
pub(crate) struct Layout {
    blueprint: Blueprint,
    properties: Vec<(EntityPath, Box<dyn AsComponents>)>,
}

/// The blueprint path of a view's property `name` (`None` for a container).
fn property_path(view: &ContainerLike, name: &str) -> Option<EntityPath> {
    match view {
        ContainerLike::View(v) => Some(
            v.blueprint_path()
                .join(&EntityPath::from_single_string(name)),
        ),
        _ => None,
    }
}

fn plot(name: &str, origin: impl Into<EntityPath>) -> ContainerLike {
    TimeSeriesView::new(name).with_origin(origin).into()
}

/// The layout for a dataset described by `meta`; `framing` (the first episode's path and
/// camera) places the 3-D eye.
pub(crate) fn blueprint(meta: &DatasetMeta, framing: Option<Framing>) -> Layout {
    let mut properties: Vec<(EntityPath, Box<dyn AsComponents>)> = Vec::new();
    let third_view = meta.third_view().map(|c| c.name.clone());
    let third_name = third_view.as_deref().unwrap_or("third view");
    let mut below: Vec<ContainerLike> = meta
        .cameras
        .iter()
        .filter(|c| Some(&c.name) != third_view.as_ref())
        .map(|c| {
            Spatial2DView::new(c.name.clone())
                .with_origin(paths::camera_image(&c.name))
                .into()
        })
        .collect();
    let cameras_below = below.len();
    below.push(
        TextDocumentView::new("episode")
            .with_origin(paths::EPISODE)
            .into(),
    );
    // The card gets as much width as the other cameras together, at least one camera's.
    let card_share = cameras_below.max(1) as f32;
    let below_shares: Vec<f32> = std::iter::repeat_n(1.0, cameras_below)
        .chain([card_share])
        .collect();
    let left = Vertical::new([
        Spatial2DView::new(format!("{third_name}: trace and gripper point"))
            .with_origin(paths::THIRD_VIEW_IMAGE)
            .into(),
        Horizontal::new(below)
            .with_column_shares(below_shares)
            .into(),
    ])
    .with_row_shares([3.0, 2.0]);

    // Short tab names: all four fit the column's width without a scroll arrow.
    let plots = Tabs::new([
        plot("position", format!("{}/position", paths::STATE)),
        plot("orientation", format!("{}/orientation", paths::STATE)),
        plot("action", paths::ACTION),
        plot("confidence", paths::CONFIDENCE),
    ]);
    let gripper = plot("gripper: state and command", paths::GRIPPER_SERIES);
    let world: ContainerLike = Spatial3DView::new("base frame: end-effector path and camera")
        .with_origin(paths::WORLD)
        .into();
    if let Some(framing) = framing
        && let Some(path) = property_path(&world, "EyeControls3D")
    {
        properties.push((
            path,
            Box::new(
                EyeControls3D::new()
                    .with_kind(Eye3DKind::Orbital)
                    .with_look_target(framing.look_target())
                    .with_position(framing.eye_position())
                    .with_eye_up([0.0, 0.0, 1.0]),
            ),
        ));
    }
    let right = Vertical::new([world, plots.into(), gripper]).with_row_shares([3.0, 2.6, 1.6]);

    let blueprint =
        Blueprint::new(Horizontal::new([left.into(), right.into()]).with_column_shares([1.3, 1.0]))
            .with_auto_views(false)
            .with_auto_layout(false)
            .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
            .with_time_panel(
                TimePanel::new()
                    .with_state(PanelState::Collapsed)
                    .with_timeline(TIMELINE_FRAME)
                    .with_play_state(PlayState::Paused)
                    .with_fps(if meta.fps > 0.0 { meta.fps } else { 30.0 }),
            );
    Layout {
        blueprint,
        properties,
    }
}

impl Layout {
    /// Sends the layout through `rec` and makes it the application's active and default
    /// blueprint.
    pub fn send(&self, rec: &RecordingStream) -> Result<()> {
        let rerun_err = |e: rerun::RecordingStreamError| Error::Blueprint(Box::new(e));
        // The SDK builds the blueprint store's messages; capture them to add the properties.
        let (capture, storage) = RecordingStreamBuilder::new(crate::session::APPLICATION_ID)
            .send_properties(false)
            .memory()
            .map_err(rerun_err)?;
        self.blueprint
            .send(&capture, BlueprintActivation::default())
            .map_err(rerun_err)?;
        capture
            .flush_blocking()
            .map_err(|e| Error::Blueprint(Box::new(e)))?;
        let mut messages = Vec::new();
        let mut activation: Option<BlueprintActivationCommand> = None;
        for msg in storage.take() {
            match msg {
                LogMsg::BlueprintActivationCommand(cmd) => activation = Some(cmd),
                msg if msg.store_id().kind() == StoreKind::Blueprint => messages.push(msg),
                _ => {}
            }
        }
        drop(capture);
        let activation = activation.ok_or(Error::BlueprintActivation)?;

        let (props, prop_storage) = RecordingStreamBuilder::new(crate::session::APPLICATION_ID)
            .recording_id(activation.blueprint_id.recording_id().clone())
            .blueprint()
            .memory()
            .map_err(rerun_err)?;
        // Blueprint stores are read on the "blueprint" timeline, like the SDK's own entries.
        props.set_time_sequence("blueprint", 0);
        for (path, archetype) in &self.properties {
            props
                .log(path.clone(), archetype.as_ref())
                .map_err(rerun_err)?;
        }
        props
            .flush_blocking()
            .map_err(|e| Error::Blueprint(Box::new(e)))?;
        messages.extend(
            prop_storage
                .take()
                .into_iter()
                .filter(|m| matches!(m, LogMsg::ArrowMsg(..))),
        );
        drop(props);
        rec.send_blueprint(messages, activation);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn framing_holds_the_whole_path() {
        let path = [[0.3, -0.2, 0.05], [0.7, 0.25, 0.4], [0.5, 0.0, f32::NAN]];
        let f = Framing::around(path).unwrap();
        let target = f.look_target();
        for (got, want) in target.iter().zip([0.5, 0.025, 0.225]) {
            assert!((got - want).abs() < 1e-6, "{target:?}");
        }
        let eye = f.eye_position();
        let dist = (0..3)
            .map(|i| (eye[i] - target[i]).powi(2))
            .sum::<f32>()
            .sqrt();
        // Every corner of the bounds is inside the vertical field of view seen from the eye.
        let radius = (0..3)
            .map(|i| (0.5 * (f.max[i] - f.min[i])).powi(2))
            .sum::<f32>()
            .sqrt();
        assert!((radius / dist).asin() < 0.5 * EYE_FOV_Y, "{radius} {dist}");
        assert!(eye[2] > target[2], "the eye looks down on the table");
        assert_eq!(Framing::around([[f32::NAN, 0.0, 0.0]]), None);
    }
}
