"""The data every driver yields: `Frame`s of marker positions, and the `StreamInfo` that names them once."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from livelaban.errors import BadFrame
from livelaban.params import check_choice, check_number

UP_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class StreamInfo:
    """What a stream says once, before its frames: who, which markers, how often, which way is up.

    Args:
        performer: id of the performer (skeleton, marker set, subject) the frames belong to.
        marker_names: one name per row of `Frame.positions`, in order.
        rate_hz: nominal source rate; 0 when the source has none (frames carry their own times).
        up_axis: the source's vertical axis, "x", "y" or "z" (C3D labs are mostly Z-up, BVH and ASF/AMC Y-up).
        source: human-readable origin (a path, a host), for messages.
    """

    performer: str
    marker_names: tuple[str, ...]
    rate_hz: float
    up_axis: str = "z"
    source: str = ""

    def __post_init__(self) -> None:
        check_choice("up_axis", self.up_axis, UP_AXES)
        check_number("rate_hz", self.rate_hz, low=0.0)
        if len(set(self.marker_names)) != len(self.marker_names):
            dup = sorted({n for n in self.marker_names if self.marker_names.count(n) > 1})
            raise ValueError(f"duplicate marker names in {self.source or self.performer!r}: {dup}")

    @property
    def n_markers(self) -> int:
        return len(self.marker_names)


@dataclass(frozen=True, eq=False)
class Frame:
    """One capture instant of one performer.

    Args:
        index: the source's frame number (may start anywhere, may jump over dropped frames).
        t_s: the source's timestamp in seconds (file time, or the sender's clock).
        recv_s: `time.monotonic()` when the frame was received or released by the replay clock.
        positions: `[n_markers, 3]` float32 metres, rows in `StreamInfo.marker_names` order, NaN = occluded.
        performer: the `StreamInfo.performer` this frame belongs to.
    """

    index: int
    t_s: float
    recv_s: float
    positions: np.ndarray
    performer: str = "0"

    def check(self, n_markers: int) -> Frame:
        """Raise `BadFrame` unless positions are `[n_markers, 3]` float32 with no infinities."""
        p = self.positions
        if not isinstance(p, np.ndarray) or p.dtype != np.float32 or p.shape != (n_markers, 3):
            shape = getattr(p, "shape", None)
            dtype = getattr(p, "dtype", type(p).__name__)
            raise BadFrame(
                f"frame {self.index}: positions must be float32 [{n_markers}, 3], got {dtype} {shape}"
            )
        if np.isinf(p).any():
            raise BadFrame(f"frame {self.index}: positions hold infinite values")
        return self


@dataclass
class Recording:
    """A whole recorded take in memory, as the file readers return it.

    `positions` is `[n_frames, n_markers, 3]` float32 metres with NaN gaps; frame k has the source index
    `first_frame + k` and the time `(first_frame + k) / rate_hz` unless `times_s` is given.
    """

    marker_names: tuple[str, ...]
    positions: np.ndarray
    rate_hz: float
    first_frame: int = 0
    up_axis: str = "z"
    source: str = ""
    times_s: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.marker_names = tuple(self.marker_names)
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float32)
        if self.positions.ndim != 3 or self.positions.shape[1:] != (len(self.marker_names), 3):
            raise ValueError(
                f"positions must be [n_frames, {len(self.marker_names)}, 3], got {self.positions.shape}"
            )
        check_number("rate_hz", self.rate_hz, low=0.0, strict_low=True)

    @property
    def n_frames(self) -> int:
        return self.positions.shape[0]

    def time_of(self, k: int) -> float:
        """Source time in seconds of the k-th stored frame."""
        if self.times_s is not None:
            return float(self.times_s[k])
        return (self.first_frame + k) / self.rate_hz

    def info(self, performer: str = "0") -> StreamInfo:
        return StreamInfo(performer, self.marker_names, self.rate_hz, self.up_axis, self.source)

# The model's points, in the order every stage after marker mapping uses (paper Table 4a).
MODEL_POINTS = ("wrist", "elbow", "shoulder", "sternum", "centroid")
