//! Writing ROS 2 MCAP recordings (CDR encoders with their ros2msg schemas), used by the synthetic recorder.
