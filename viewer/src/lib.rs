//! tracekit-viewer: logs annotated episodes to Rerun (images with the trace drawn over them,
//! the gripper point, state and action plots, calibration) for a visual audit.
//!
//! Each selected episode becomes its own Rerun recording with the timelines `frame_index`,
//! `timestamp` and `recording_clock`; all recordings share entity paths ([`log::paths`]) and
//! one blueprint ([`blueprint::blueprint`]), so the viewer's recording list steps through the
//! episodes. Only the selected episodes' row groups and the shown columns are read.
//!
//! ```no_run
//! use std::path::Path;
//! use tracekit_viewer::{Output, Selection, ViewOptions, view};
//!
//! let options = ViewOptions::new().selection(Selection::new().episodes("0..4".parse()?));
//! let summary = view(Path::new("dataset"), &options, &Output::Save("audit.rrd".into()), |_, _| {})?;
//! assert_eq!(summary.episodes, [0, 1, 2, 3]);
//! # Ok::<(), tracekit_viewer::Error>(())
//! ```

pub mod annotations;
pub mod blueprint;
pub mod error;
pub mod frames;
pub mod log;
pub mod rrd;
pub mod select;
pub mod session;

pub use error::{Error, Result};
pub use select::{EpisodeRanges, Selection};
pub use session::{
    APPLICATION_ID, Output, ViewOptions, ViewSummary, default_connect_url, select, view,
};
