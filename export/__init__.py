"""Offline tooling (training, ONNX export). Never imported on the robot path."""
