"""Export: the trained policy as ONNX for game engines, with a JSON sidecar describing its
inputs, outputs and character."""
