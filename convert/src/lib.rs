//! tracekit-convert: readers for teleoperation recordings (MCAP, ROS 1 and ROS 2 bags, LIBERO
//! HDF5) and the conversion core that aligns them in time, computes absolute end-effector
//! state and delta-pose actions, filters no-ops and failed demos, and writes a tracekit
//! dataset through `tracekit-schema`.

pub mod align;
pub mod cdr;
pub mod episode;
pub mod error;
pub mod hdf5;
pub mod inspect;
pub mod mcap;
pub mod messages;
pub mod mjcf;
pub mod pipeline;
pub mod profile;
pub mod python;
pub mod rosbag;
pub mod rosbag2;
pub mod shard;
pub mod spill;
pub mod write;
