//! Gripper pointing with an ONNX model through ONNX Runtime (ort, load-dynamic).
