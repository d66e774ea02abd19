//! MuJoCo XML (MJCF) camera definitions: intrinsics and extrinsics of the LIBERO/robosuite agentview camera.
