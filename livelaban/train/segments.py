"""Features of a normalised take's segments for training, clipped to the frames whose kinematics are complete.

The one place the training steps (`pipeline`, `miscut`) turn segment boundaries into feature rows.
"""

from __future__ import annotations

import numpy as np

from livelaban.effort import kinematics
from livelaban.effort.features import batch_features


def valid_range(n_frames: int) -> tuple[int, int]:
    """First and last frame of a take whose kinematics rows are complete (the filters' support)."""
    return kinematics.BACK - 1, n_frames - kinematics.LAG - 1


def segment_features(points, starts, ends, select, counter: dict | None = None) -> np.ndarray:
    """Features [len(starts), len(select)] of one normalised take's segments, clipped to its valid frames.

    `counter["clipped"]` counts the segments whose start or end had to be clipped (too few rest frames).
    """
    lo, hi = valid_range(len(points))
    starts, ends = np.asarray(starts), np.asarray(ends)
    s = np.clip(starts, lo, hi - 1)
    e = np.clip(ends, s + 1, hi)
    if counter is not None:
        counter["clipped"] = counter.get("clipped", 0) + int(np.sum((s != starts) | (e != ends)))
        counter["segments"] = counter.get("segments", 0) + len(s)
    return np.asarray(batch_features(points, s, e, select=select), dtype=np.float64)
