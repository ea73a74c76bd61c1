"""Capture: a driver's frames made into the model's frames.

`frame` (Frame, StreamInfo, the model's points) → `markers` (system names → model points) → `resample`
(any rate → 30 Hz, gaps bridged or flagged) → `normalize` (sternum origin, sagittal plane, body scale) →
`ring` (the last W frames by absolute index).
"""
