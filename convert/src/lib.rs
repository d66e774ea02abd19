//! tracekit-convert: readers for teleoperation recordings (MCAP, ROS 1 and ROS 2 bags, LIBERO
//! HDF5) and the conversion core that aligns them in time, computes absolute end-effector
//! state and delta-pose actions, filters no-ops and failed demos, and writes a tracekit
//! dataset through `tracekit-schema`.

pub mod error;
pub mod messages;
pub mod cdr;
pub mod mcap;
pub mod inspect;
pub mod profile;
pub mod align;
pub mod episode;
pub mod pipeline;
pub mod write;
pub mod python;
pub mod rosbag;
pub mod mjcf;
pub mod hdf5;
