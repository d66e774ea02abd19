//! Gripper pixels by projecting the end-effector tool point with the calibrated third-view camera.
