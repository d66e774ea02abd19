//! tracekit-synth: synthetic teleoperation recordings of tabletop tasks with ground truth
//! (rendered third-view and wrist images, end-effector poses, gripper, task labels) written as
//! ROS 2 MCAP, ROS 1 bags or LIBERO HDF5, for the demo and the tests.
