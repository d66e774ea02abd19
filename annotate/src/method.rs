//! The interface every gripper-pixel method implements (projection, ONNX pointer, imported points, camera fit).
