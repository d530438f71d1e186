"""Runtime inference: ONNX sessions, DDIM sampling, history state."""
