//! tracekit-viewer: logs annotated episodes to Rerun (images with the trace drawn over them,
//! the gripper point, state and action plots, calibration) for a visual audit.
//!
//! Each selected episode becomes its own Rerun recording with the timelines `frame_index`,
//! `timestamp` and `recording_clock`; all recordings share entity paths ([`paths`]) and one
//! blueprint, so the viewer's recording list steps through the episodes. Only the selected
//! episodes' row groups and the shown columns are read. [`RrdSummary`] reads a written `.rrd`
//! back: its recordings and, per entity, the rows logged.
//!
//! ```no_run
//! use std::path::Path;
//! use tracekit_viewer::{Output, Selection, ViewOptions, view};
//!
//! let options = ViewOptions::new().selection(Selection::new().episodes("0..4".parse()?));
//! let summary = view(Path::new("dataset"), &options, &Output::Save("audit.rrd".into()), &())?;
//! assert_eq!(summary.episodes, [0, 1, 2, 3]);
//! # Ok::<(), tracekit_viewer::Error>(())
//! ```
//!
//! # The public surface
//!
//! Everything a caller uses is re-exported here; [`paths`] (the entity paths every episode
//! uses) is public on purpose, as a namespace of constants. The modules (`annotations`,
//! `blueprint`, `error`, `frames`, `log`, `rrd`, `select`, `session`) are implementation and
//! are to become private.

#![warn(missing_docs)]

mod annotations;
mod blueprint;
mod error;
mod frames;
mod log;
mod rrd;
mod select;
mod session;

pub use error::{Error, RerunError, Result};
pub use log::{PIXEL_CENTRE, TIMELINE_CLOCK, TIMELINE_FRAME, TIMELINE_TIMESTAMP, paths};
pub use rrd::{EntityRows, RecordingSummary, RrdSummary};
pub use select::{EpisodeRanges, Selection};
pub use session::{
    APPLICATION_ID, Output, ViewOptions, ViewSummary, default_connect_url, select, view,
};
