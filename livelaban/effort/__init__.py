"""Effort: what the nets see and the nets themselves.

`kinematics` (per-frame series) → `features` (the paper's Table 4 per candidate segment) → `model` (the
ONNX ensemble rating Space, Time, Weight, Flow); `descriptors` (Larboulette & Gibet's computable Effort
descriptors, a check on the model).
"""
