//! CoViS-Net inference through ONNX Runtime (issue 5; not yet built).
