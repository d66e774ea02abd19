//! ROS 2 CDR (and ROS 1) decoders for the handful of message types the converter reads.
