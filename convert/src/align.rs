//! Time alignment of streams to the third-view camera clock: nearest frames, pose interpolation, gripper hold.
