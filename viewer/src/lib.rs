//! tracekit-viewer: logs annotated episodes to Rerun (images with the trace drawn over them,
//! the gripper point, state and action plots, calibration) for a visual audit.
