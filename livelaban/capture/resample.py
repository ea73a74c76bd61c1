"""Online resampling of the model points to the model rate (30 Hz), with short gaps bridged.

Policy (the numbers are `config.yaml` `resample.*`):
- Model frame k is the instant ``t0 + k / rate_hz``, t0 the first source frame's time; frames are made up
  to the last source time. Each point is interpolated linearly in time between the source samples around
  the instant (a sample exactly at the instant is taken as is). Source times may be irregular and may jump
  (a dropped source frame is just a longer interval); any rate works (30-360 Hz, 69.99 Hz).
- Per point, a NaN run is bridged linearly when the valid samples around it are at most
  ``max_gap_s + 1.25 / source_rate_hz`` apart: gaps of up to `max_gap_s` of missing source time (default
  0.2 s: 10 missing frames at 50 Hz, 24 at 120 Hz), with a quarter source period for timestamp jitter.
  Longer gaps stay NaN in every model frame inside them, and the scorer rates no segment that holds a NaN
  frame. Points are never extrapolated: before a point's first valid sample it is NaN.
- The centroid (row 4) is recomputed after interpolation as the mean of wrist, elbow and shoulder.
- A source time that is not after the previous one, not finite, or more than an hour later (a clock
  reset, not a gap) raises `BadFrame` and leaves the state as it was: the caller counts and skips the
  frame, or calls `reset()` for a new take.
- A model frame is emitted once every point's value is known. Without gaps that is when the first source
  frame at or after its instant arrives; inside a gap it waits until the gap ends or outgrows the bridge,
  so frame k is out at the latest when source time passes ``t0 + (k + lag) / rate_hz``:
  ``lag = ceil((max_gap_s + 1.25 / source_rate_hz) * rate_hz)`` model frames (7 at 50 Hz, defaults).

`resample_offline` computes the same frames the direct way (search the valid samples around each instant);
both use one formula in float64, ``p_a + (p_b - p_a) * ((t - t_a) / (t_b - t_a))``, so they agree exactly.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from livelaban.config import ResampleConfig as _RC  # the one source of the defaults
from livelaban.errors import BadFrame
from livelaban.params import check_number

_JITTER_PERIODS = 1.25  # bridge span = max_gap_s + this many source periods
_MAX_JUMP_S = 3600.0  # a larger forward jump in source time is refused (a clock reset, not a gap)


def bridge_span_s(max_gap_s: float, source_rate_hz: float) -> float:
    """Longest time between two valid samples of a point that is still bridged by interpolation."""
    return max_gap_s + _JITTER_PERIODS / source_rate_hz


def _check_rates(source_rate_hz: float, rate_hz: float, max_gap_s: float) -> None:
    check_number("source_rate_hz", source_rate_hz, low=0.0, strict_low=True)
    check_number("rate_hz", rate_hz, low=0.0, strict_low=True)
    check_number("max_gap_s", max_gap_s, low=0.0)


class Resampler:
    """Source-rate model points → model-rate points, online; short gaps bridged, long gaps NaN.

    Args:
        source_rate_hz: the source's nominal rate (sets the jitter allowance of the gap bridge).
        rate_hz: the model rate.
        max_gap_s: longest run of missing samples of a point that is bridged.

    `process((t_s, points))` returns ``[(k, points[5, 3] float32), ...]``, usually zero or one item (several
    when the source is slower than the model or a gap ends). `flush()` ends the stream. `lag` is public.

    Examples:
        >>> r = Resampler(source_rate_hz=60.0)
        >>> p = np.zeros((5, 3), dtype=np.float32)
        >>> [k for i in range(5) for k, _ in r.process((i / 60.0, p + i))]
        [0, 1, 2]
        >>> r.lag
        7
    """

    def __init__(self, *, source_rate_hz: float, rate_hz: float = _RC.rate_hz,
                 max_gap_s: float = _RC.max_gap_s) -> None:
        _check_rates(source_rate_hz, rate_hz, max_gap_s)
        self.source_rate_hz = float(source_rate_hz)
        self.rate_hz = float(rate_hz)
        self.max_gap_s = float(max_gap_s)
        self.span_s = bridge_span_s(self.max_gap_s, self.source_rate_hz)
        self.lag = math.ceil(self.span_s * self.rate_hz)
        self.reset()

    def reset(self) -> None:
        self._t0: float | None = None
        self._t_prev = -math.inf
        self._k_next = 0  # the next model frame to open
        self._last_t = np.full(4, np.nan)  # per point: time of its last valid sample
        self._last_p = np.full((4, 3), np.nan)  # ... and its position (float64)
        self._prev_clean = False  # the previous source frame had all 4 points, so _last_t == _t_prev
        self._pending: deque[list] = deque()  # [k, instant_s, values[4, 3] f64, done[4] bool], in k order

    def instant_s(self, k: int) -> float:
        """Source time of model frame k (NaN before the first frame)."""
        return math.nan if self._t0 is None else self._t0 + k / self.rate_hz

    def process(self, sample: tuple[float, np.ndarray], /) -> list[tuple[int, np.ndarray]]:
        """Take one source frame ``(t_s, points[5, 3])`` and return the model frames now complete."""
        t_s, points = sample
        t = float(t_s)
        if not math.isfinite(t) or (self._t0 is not None and not self._t_prev < t <= self._t_prev + _MAX_JUMP_S):
            raise BadFrame(
                f"source time {t_s!r} s must be finite, after the previous frame's {self._t_prev!r} s "
                f"and at most {_MAX_JUMP_S:g} s later (reset() for a new take)"
            )
        if getattr(points, "shape", None) != (5, 3):
            raise BadFrame(f"resampler: points must be [5, 3], got {getattr(points, 'shape', type(points))}")
        p = points[:4].astype(np.float64)
        if self._t0 is None:
            self._t0 = t
        clean = not math.isnan(p.sum())  # NaN marks an occluded point; drivers refuse infinities
        out: list[tuple[int, np.ndarray]] = []

        if clean and self._prev_clean and not self._pending and t - self._t_prev <= self.span_s:
            # Fast path: every point valid now and at the previous frame; the same arithmetic as below.
            t_a, p_a = self._t_prev, self._last_p
            k = self._k_next
            tau = self._t0 + k / self.rate_hz
            while tau <= t:
                vals = p if tau == t else p_a + (p - p_a) * ((tau - t_a) / (t - t_a))
                out.append((k, _finish(vals)))
                k += 1
                tau = self._t0 + k / self.rate_hz
            self._k_next = k
            self._last_t.fill(t)
            self._last_p = p  # p is this call's own copy
        else:
            valid: np.ndarray = np.asarray(~np.isnan(p).any(axis=1))
            for item in self._pending:  # frames opened earlier, waiting for points inside a gap
                self._resolve(item, t, p, valid)
            while True:
                tau = self._t0 + self._k_next / self.rate_hz
                if tau > t:
                    break
                item = [self._k_next, tau, np.full((4, 3), np.nan), np.zeros(4, dtype=bool)]
                self._resolve(item, t, p, valid)
                self._pending.append(item)
                self._k_next += 1
            while self._pending and self._pending[0][3].all():
                k, _, vals, _ = self._pending.popleft()
                out.append((k, _finish(vals)))
            self._last_t[valid] = t
            self._last_p[valid] = p[valid]
        self._prev_clean = clean
        self._t_prev = t
        return out

    def _resolve(self, item: list, t: float, p: np.ndarray, valid: np.ndarray) -> None:
        """Settle what the source frame at `t` settles of one open model frame (points not yet known)."""
        _, tau, vals, done = item
        for j in range(4):
            if done[j]:
                continue
            t_a = self._last_t[j]
            if valid[j] and tau == t:
                vals[j] = p[j]
                done[j] = True
            elif math.isnan(t_a):  # no sample before: never extrapolate
                done[j] = True
            elif valid[j]:
                if t - t_a <= self.span_s:
                    p_a = self._last_p[j]
                    vals[j] = p_a + (p[j] - p_a) * ((tau - t_a) / (t - t_a))
                done[j] = True
            elif t - t_a > self.span_s:  # the gap outgrew the bridge: stays NaN
                done[j] = True

    def flush(self) -> list[tuple[int, np.ndarray]]:
        """End of stream: the frames still waiting inside a gap, with those points NaN (no sample follows)."""
        out = []
        while self._pending:
            k, _, vals, _ = self._pending.popleft()
            out.append((k, _finish(vals)))
        return out


def _finish(vals: np.ndarray) -> np.ndarray:
    """[4, 3] float64 → [5, 3] float32 with the centroid (the same sums as `resample_offline`)."""
    out = np.empty((5, 3), dtype=np.float32)
    out[:4] = vals
    out[4] = vals[:3].sum(axis=0) / 3.0
    return out


def resample_offline(
    times_s: np.ndarray,
    points: np.ndarray,
    *,
    rate_hz: float = _RC.rate_hz,
    max_gap_s: float = _RC.max_gap_s,
    source_rate_hz: float | None = None,
) -> np.ndarray:
    """Whole-take reference of `Resampler`: `[n]` times and `[n, 5, 3]` points → `[m, 5, 3]` float32.

    `source_rate_hz` defaults to one over the median source interval.
    """
    times = np.asarray(times_s, dtype=np.float64)
    pts = np.asarray(points)
    if times.ndim != 1 or pts.shape != (times.shape[0], 5, 3):
        raise BadFrame(f"resample_offline: expected [n] times and [n, 5, 3] points, got {times.shape} {pts.shape}")
    if times.shape[0] == 0:
        return np.empty((0, 5, 3), dtype=np.float32)
    if not np.isfinite(times).all() or (np.diff(times) <= 0).any():
        raise BadFrame("resample_offline: times must be finite and strictly increasing")
    if source_rate_hz is None:
        source_rate_hz = 1.0 / float(np.median(np.diff(times))) if times.shape[0] > 1 else rate_hz
    _check_rates(source_rate_hz, rate_hz, max_gap_s)
    span = bridge_span_s(float(max_gap_s), float(source_rate_hz))
    t0, t_last = float(times[0]), float(times[-1])
    m = int((t_last - t0) * rate_hz) + 2
    while m > 0 and t0 + (m - 1) / rate_hz > t_last:
        m -= 1
    taus = t0 + np.arange(m) / float(rate_hz)

    vals = np.full((m, 4, 3), np.nan)
    p64 = pts[:, :4].astype(np.float64)
    for j in range(4):
        ok = ~np.isnan(p64[:, j]).any(axis=1)
        vt, vp = times[ok], p64[ok, j]
        if vt.shape[0] == 0:
            continue
        ia = np.searchsorted(vt, taus, side="right") - 1  # last valid sample at or before the instant
        has_a = ia >= 0
        ia_c = np.clip(ia, 0, None)
        exact = has_a & (vt[ia_c] == taus)
        ib = ia_c + 1
        has_b = has_a & (ib < vt.shape[0])
        ib_c = np.clip(ib, 0, vt.shape[0] - 1)
        t_a, t_b = vt[ia_c], vt[ib_c]
        bridge = has_b & ~exact & (t_b - t_a <= span)
        p_a, p_b = vp[ia_c], vp[ib_c]
        with np.errstate(invalid="ignore", divide="ignore"):
            interp = p_a + (p_b - p_a) * ((taus - t_a) / (t_b - t_a))[:, None]
        vals[bridge, j] = interp[bridge]
        vals[exact, j] = p_a[exact]
    out = np.empty((m, 5, 3), dtype=np.float32)
    out[:, :4] = vals
    out[:, 4] = vals[:, :3].sum(axis=1) / 3.0
    return out
