"""The whole body at the model rate, with no marker names: the cloud sampler and its posture/Effort descriptor.

The phrase level (`livelaban.segment.phrases`) looks at every marker or joint the stream has, not only the
arm's five model points, and it must work on any marker set. So nothing here reads a name: the markers are
a cloud of points, and the descriptor of a model frame is made of quantities that do not change when the
markers are renumbered or the performer turns about the vertical axis (decision 28):

| column | what | unit |
|---|---|---|
| 0 `height` | centroid height above the floor (the mean lowest marker over the first frames) | body sizes |
| 1 `spread_up` | standard deviation of the markers' heights | body sizes |
| 2, 3 `spread_major`, `spread_minor` | square roots of the horizontal covariance's eigenvalues | body sizes |
| 4 `top` | highest marker above the centroid | body sizes |
| 5 `travel` | horizontal speed of the centroid | body sizes / s |
| 6 `bounce` | vertical speed of the centroid, absolute | body sizes / s |
| 7 `weight` | log RMS speed of the markers about the centroid (kinetic energy, Larboulette & Gibet 2015) | log |
| 8 `time` | log RMS acceleration about the centroid | log |
| 9 `flow` | log RMS jerk about the centroid | log |

The body size is the mean RMS distance of the markers from their centroid over the first `scale_frames`
valid frames (causal: it is the running mean until then, fixed after). Speeds are differences of
consecutive model frames over the markers valid in both (a marker that appears or vanishes moves no
centroid). A frame with fewer than 3 valid markers has a NaN row, and so have the speeds next to it.

`CloudSampler` brings the source frames to the model instants ``t0 + k / rate_hz`` by linear interpolation
between the source frames around each instant (a marker NaN on either side is NaN); `describe_offline` is
the descriptor of a whole take at once, `BodyDescriptor` the same frame by frame (equal to the last bit).
"""

from __future__ import annotations

import math

import numpy as np

from livelaban.config import PhrasesConfig, ResampleConfig
from livelaban.errors import BadFrame
from livelaban.params import check_int, check_number

COLUMNS = ("height", "spread_up", "spread_major", "spread_minor", "top", "travel", "bounce", "weight", "time",
           "flow")
N_COLUMNS = len(COLUMNS)
_MIN_MARKERS = 3
_LOG_FLOOR = 1e-3  # body sizes per s (per s², s³): the log of a still body stays finite


def _axes(up_axis: str) -> tuple[int, list[int]]:
    u = "xyz".index(up_axis)
    return u, [a for a in range(3) if a != u]


def _posture(p: np.ndarray, u: int, h: list[int]) -> tuple[np.ndarray, float, float, np.ndarray]:
    """One frame's unscaled posture: (centroid [3], RMS radius, lowest height, [spread_up, major, minor, top])."""
    ok = ~np.isnan(p).any(axis=1)
    if int(ok.sum()) < _MIN_MARKERS:
        nan = float("nan")
        return np.full(3, np.nan), nan, nan, np.full(4, np.nan)
    q = p[ok]
    c = q.mean(axis=0)
    r = q - c
    radius = float(np.sqrt((r * r).sum(axis=1).mean()))
    hv = r[:, h]
    cov = hv.T @ hv / len(q)
    ev = np.linalg.eigvalsh(cov)  # ascending
    shape = np.array([np.sqrt((r[:, u] ** 2).mean()), np.sqrt(max(ev[1], 0.0)), np.sqrt(max(ev[0], 0.0)),
                      r[:, u].max()])
    return c, radius, float(q[:, u].min()), shape


def _rel_motion(cur: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """Per-marker displacement about the centroid of the markers valid in both frames ([n, 3], NaN elsewhere)."""
    both = ~(np.isnan(cur).any(axis=1) | np.isnan(prev).any(axis=1))
    out = np.full(cur.shape, np.nan)
    if int(both.sum()) >= _MIN_MARKERS:
        d = cur[both] - prev[both]
        out[both] = d - d.mean(axis=0)
    return out


def _rms(x: np.ndarray) -> float:
    ok = ~np.isnan(x).any(axis=1)
    if int(ok.sum()) < _MIN_MARKERS:
        return float("nan")
    return float(np.sqrt((x[ok] ** 2).sum(axis=1).mean()))


class BodyDescriptor:
    """Model-rate marker clouds in, descriptor rows (`COLUMNS`) out, one per frame: a `Stage` of lag 0.

    Args:
        up_axis: the stream's vertical axis.
        rate_hz: the model rate (speeds are per second).
        scale_frames: valid frames over which the body size and the floor are averaged.
    """

    lag = 0

    def __init__(self, *, up_axis: str = "z", rate_hz: float = ResampleConfig.rate_hz,
                 scale_frames: int = PhrasesConfig.scale_frames) -> None:
        check_number("rate_hz", rate_hz, low=0.0, strict_low=True)
        check_int("scale_frames", scale_frames, low=1)
        self.u, self.h = _axes(up_axis)
        self.rate_hz, self.scale_frames = float(rate_hz), scale_frames
        self.reset()

    def reset(self) -> None:
        self._n_scale = 0
        self._sum_radius = 0.0
        self._sum_floor = 0.0
        self._prev: np.ndarray | None = None  # the previous cloud (float64)
        self._d1: list[np.ndarray] = []  # the last 3 displacements about the centroid, newest last

    def process(self, cloud: np.ndarray, /) -> list[np.ndarray]:
        p = np.asarray(cloud, dtype=np.float64)
        c, radius, low, shape = _posture(p, self.u, self.h)
        if not math.isnan(radius) and radius > 0 and self._n_scale < self.scale_frames:
            self._n_scale += 1
            self._sum_radius += radius
            self._sum_floor += low
        row = np.full(N_COLUMNS, np.nan)
        if self._n_scale and not math.isnan(radius):
            size = self._sum_radius / self._n_scale
            floor = self._sum_floor / self._n_scale
            row[0] = (c[self.u] - floor) / size
            row[1:5] = shape / size
            if self._prev is not None:
                prev = self._prev
                d1 = self._d1 = (self._d1 + [_rel_motion(p, prev)])[-3:]
                both = ~(np.isnan(p).any(axis=1) | np.isnan(prev).any(axis=1))
                if int(both.sum()) >= _MIN_MARKERS:  # the centroid's motion over the markers valid in both
                    dc = (p[both] - prev[both]).mean(axis=0) * self.rate_hz / size
                    row[5] = float(np.hypot(dc[self.h[0]], dc[self.h[1]]))
                    row[6] = abs(float(dc[self.u]))
                scale = self.rate_hz / size
                row[7] = math.log(_LOG_FLOOR + _rms(d1[-1]) * scale)
                if len(d1) >= 2:
                    row[8] = math.log(_LOG_FLOOR + _rms(d1[-1] - d1[-2]) * scale * self.rate_hz)
                if len(d1) >= 3:
                    row[9] = math.log(_LOG_FLOOR + _rms(d1[-1] - 2 * d1[-2] + d1[-3]) * scale * self.rate_hz ** 2)
        else:
            self._d1 = (self._d1 + [np.full(p.shape, np.nan)])[-3:] if self._prev is not None else self._d1
        self._prev = p
        return [row]

    def flush(self) -> list[np.ndarray]:
        return []


def describe_offline(clouds: np.ndarray, *, up_axis: str = "z", rate_hz: float = ResampleConfig.rate_hz,
                     scale_frames: int = PhrasesConfig.scale_frames) -> np.ndarray:
    """The descriptor of every model frame of `clouds` `[m, n, 3]`: `[m, N_COLUMNS]` (as `BodyDescriptor`)."""
    d = BodyDescriptor(up_axis=up_axis, rate_hz=rate_hz, scale_frames=scale_frames)
    rows = [d.process(c)[0] for c in clouds]
    return np.array(rows).reshape(len(rows), N_COLUMNS)


class CloudSampler:
    """Source frames ``(t_s, positions[n, 3])`` in, model frames ``(k, cloud[n, 3])`` out, at ``t0 + k / rate``.

    Model frame k is made when the first source frame at or after its instant arrives, by linear
    interpolation between that frame and the one before (a marker NaN in either is NaN): lag 0 on a clean
    stream, the source period at most. Times that do not increase raise `BadFrame` (the state unchanged).
    """

    lag = 0

    def __init__(self, *, rate_hz: float = ResampleConfig.rate_hz) -> None:
        check_number("rate_hz", rate_hz, low=0.0, strict_low=True)
        self.rate_hz = float(rate_hz)
        self.reset()

    def reset(self) -> None:
        self._t0: float | None = None
        self._t_prev = -math.inf
        self._p_prev: np.ndarray | None = None
        self._k = 0

    def process(self, item: tuple[float, np.ndarray], /) -> list[tuple[int, np.ndarray]]:
        t_s, positions = item
        t = float(t_s)
        if not math.isfinite(t) or t <= self._t_prev:
            raise BadFrame(f"cloud sampler: source time {t_s!r} s must be finite and after {self._t_prev!r} s")
        p = np.asarray(positions, dtype=np.float64)
        if self._t0 is None:
            self._t0 = t
        out = []
        tau = self._t0 + self._k / self.rate_hz
        while tau <= t:
            if tau == t or self._p_prev is None:
                vals = p.copy()
            else:
                a = self._p_prev
                vals = a + (p - a) * ((tau - self._t_prev) / (t - self._t_prev))
            out.append((self._k, vals))
            self._k += 1
            tau = self._t0 + self._k / self.rate_hz
        self._t_prev, self._p_prev = t, p
        return out

    def flush(self) -> list[tuple[int, np.ndarray]]:
        return []
