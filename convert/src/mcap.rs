//! Reading MCAP recordings (ros2/cdr and ros1 profiles) into timestamped messages.
