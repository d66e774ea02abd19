//! ROS 1 bags and ROS 2 bag folders through the Python `rosbags` library embedded with pyo3.
