//! The layout the viewer opens with: the third view with the trace drawn over it on the left,
//! the other cameras under it; the 3-D base frame, the plots and the episode card on the right.

use rerun::blueprint::{
    Blueprint, ContainerLike, Horizontal, Spatial2DView, Spatial3DView, Tabs, TextDocumentView,
    TimeSeriesView, Vertical,
};
use tracekit_schema::DatasetMeta;

use crate::log::paths;

/// The blueprint for a dataset described by `meta`.
pub fn blueprint(meta: &DatasetMeta) -> Blueprint {
    let third_view = meta.third_view().map(|c| c.name.clone());
    let third_name = third_view.as_deref().unwrap_or("third view");
    let others: Vec<ContainerLike> = meta
        .cameras
        .iter()
        .filter(|c| Some(&c.name) != third_view.as_ref())
        .map(|c| {
            Spatial2DView::new(c.name.clone())
                .with_origin(paths::camera_image(&c.name))
                .into()
        })
        .collect();

    let mut left: Vec<ContainerLike> = vec![
        Spatial2DView::new(format!("{third_name}: trace and gripper point"))
            .with_origin(paths::THIRD_VIEW_IMAGE)
            .into(),
    ];
    let left = if others.is_empty() {
        Vertical::new(left)
    } else {
        left.push(Horizontal::new(others).into());
        Vertical::new(left).with_row_shares([3.0, 2.0])
    };

    let plots = Tabs::new([
        TimeSeriesView::new("end-effector position")
            .with_origin(format!("{}/position", paths::STATE))
            .into(),
        TimeSeriesView::new("end-effector orientation")
            .with_origin(format!("{}/orientation", paths::STATE))
            .into(),
        TimeSeriesView::new("action")
            .with_origin(paths::ACTION)
            .into(),
        TimeSeriesView::new("annotation confidence")
            .with_origin(paths::CONFIDENCE)
            .into(),
    ]);
    let right = Vertical::new([
        Spatial3DView::new("base frame: end-effector path and camera")
            .with_origin(paths::WORLD)
            .into(),
        plots.into(),
        TimeSeriesView::new("gripper: state and command")
            .with_origin(paths::GRIPPER_SERIES)
            .into(),
        TextDocumentView::new("episode")
            .with_origin(paths::EPISODE)
            .into(),
    ])
    .with_row_shares([3.0, 2.0, 1.5, 2.0]);

    Blueprint::new(Horizontal::new([left.into(), right.into()]).with_column_shares([1.4, 1.0]))
        .with_auto_views(false)
}
