//! Decoded ROS messages the converter understands (images, camera info, poses, joint states, TF, strings), independent of the recording format.
