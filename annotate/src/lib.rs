//! tracekit-annotate: finds the gripper's pixel in every third-view frame of a dataset (by
//! camera projection, an ONNX pointing model, imported points, or a fitted camera) and builds
//! each step's visual reasoning trace into the `annotations/` sidecar.

pub mod card;
pub mod error;
pub mod fit;
pub mod frames;
pub mod import;
mod lm;
pub mod method;
pub mod pnp;
pub mod pointer;
pub mod projection;
pub mod quality;
pub mod stage;
pub mod trace;
