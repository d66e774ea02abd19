//! Profiles (TOML) that map recording topics to roles: cameras, end-effector pose, gripper, task label.
