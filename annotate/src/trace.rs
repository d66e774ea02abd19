//! Trace sampling: K future gripper pixels per step, with frames and validity masks.
