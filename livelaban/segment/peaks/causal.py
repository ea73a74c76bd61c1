"""The fast picker: thresholds from past bins only, a peak confirmed after `fall` bins of fall (madmom's
online peak picking, with a confirmation), online with a fixed lag, and its offline reference.

Bin p is a boundary when, all at once:
- it is the highest of the `pre` bins before it (ties allowed), higher than each of the `fall` bins after
  it, and the last of those lies at least `drop` below it (the stream's end counts as a fall: `flush`
  judges the last bins on the bins that exist);
- it rises more than ``min_peak / 2`` above its dynamic threshold, the mean of the last `window` bins up to
  and including it (fewer at the start of the stream): past bins only, as madmom's online mode has it;
- it comes at least `min_gap` bins after the last boundary (the first one stays, as madmom's ``combine``
  keeps it: no boundary waits for a later, higher one).

The boundary is reported at p + `shift` (a calibration: the end-vote histogram peaks some frames before the
boundary it marks; `bench/tune_segmenter.py` chooses it). With ``locate="centroid"``, at the centre of mass
of bins p − fall .. p + fall instead, each weighted by how far it rises above p's threshold, plus `shift`
(the height stays p's).

Lag: every boundary at bin p is decided when bin p + fall arrives, never later: ``lag = fall`` bins after
the peak bin (the event's latency, counted from its reported frame, is ``fall − shift`` plus the bin's own
lag). The paper's pickers decide when the histogram falls below a threshold centred 50 bins ahead, 50 to 80
bins later.
"""

from __future__ import annotations

import math

import numpy as np

from livelaban.errors import BadFrame
from livelaban.params import check_int, check_number
from livelaban.segment.peaks._base import Peak, Stream, centre, check_locate

Decision = tuple[int, float, int]
"""A boundary with the bin that decided it: (frame, height, decided at bin; the stream's length at its end)."""


class CausalPicker(Stream):
    """Past-only dynamic threshold and a short confirmation, online (see the module docstring).

    Examples:
        >>> picker = CausalPicker(window=4, min_peak=2.0, pre=2, fall=2, min_gap=4)
        >>> hist = [0, 1, 6, 2, 0, 5, 0, 0, 0, 4, 3, 0]
        >>> [(b, f) for f, v in enumerate(hist) for b in picker.process(f, v)] + [(b, 12) for b in picker.flush()]
        [((2, 6.0), 4), ((9, 4.0), 11)]
        >>> causal_peaks(np.array(hist, float), window=4, min_peak=2.0, pre=2, fall=2, min_gap=4)
        [(2, 6.0, 4), (9, 4.0, 11)]
    """

    def __init__(self, *, window: int = 100, min_peak: float = 2.0, pre: int = 5, fall: int = 2,
                 min_gap: int = 30, locate: str = "max", drop: float = 0.0, shift: int = 0) -> None:
        self.window = check_int("window", window, low=1)
        self.min_peak = check_number("min_peak", min_peak, low=0.0)
        self.pre = check_int("pre", pre, low=0)
        self.fall = check_int("fall", fall, low=1)
        self.min_gap = check_int("min_gap", min_gap, low=0)
        self.locate = check_locate(locate)
        self.drop = check_number("drop", drop, low=0.0)
        self.shift = check_int("shift", shift)
        self.lag = self.fall
        self._size = max(self.window, self.pre, self.fall) + self.fall + 1
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        self._start()
        self._buf = [0.0] * self._size  # ring of the newest bins, slot = (bin − first) % size
        self._next = 0  # next bin (counted from the stream's first) to judge
        self._last: int | None = None  # the last boundary's bin (relative), for min_gap

    def _judge(self, j: int, last: int) -> list[Peak]:
        """Judge bin j (relative) with the bins after it up to `last` (at most `fall` of them)."""
        buf, size = self._buf, self._size
        v = buf[j % size]
        if any(buf[q % size] >= v for q in range(j + 1, last + 1)):
            return []
        if last == j + self.fall and v - buf[last % size] < self.drop:
            return []
        if any(buf[q % size] > v for q in range(max(0, j - self.pre), j)):
            return []
        if self._last is not None and j - self._last < self.min_gap:
            return []
        lo = max(0, j - self.window + 1)
        mean = math.fsum(buf[q % size] for q in range(lo, j + 1)) / (j + 1 - lo)
        if not v > mean + self.min_peak / 2:
            return []
        self._last = j
        if self.locate == "max":
            return [(self._first + j + self.shift, v)]
        frames = range(max(0, j - self.fall), last + 1)
        weights = [max(0.0, buf[q % size] - mean) for q in frames]
        return [(self._first + centre(j, frames, weights) + self.shift, v)]

    def process(self, frame: int, value: float) -> list[Peak]:
        """Take bin `frame`; return the boundary it confirmed (bin `frame` − fall), if any."""
        value = self._take(frame, value)
        i = self._n - 1
        self._buf[i % self._size] = value
        j = i - self.fall
        if j < 0:
            return []
        self._next = j + 1
        return self._judge(j, i)

    @property
    def settled(self) -> int:
        """Every boundary at a frame before this one has been reported."""
        end = self._settled_end()
        if end is not None:
            return end
        return self._first + self._next + self.shift - (self.fall if self.locate == "centroid" else 0)

    def flush(self) -> list[Peak]:
        """End of stream: judge the last `fall` bins on the bins that exist (the end counts as a fall), once;
        the state stays (a second `flush` returns nothing, `reset` starts over)."""
        if not self._end():
            return []
        out: list[Peak] = []
        for j in range(self._next, self._n):
            out += self._judge(j, self._n - 1)
        self._next = self._n
        return out

    def peaks_in(self, values: np.ndarray, first_frame: int = 0) -> list[Peak]:
        """The offline picker on a window of bins (its edges taken as the stream's ends); state untouched."""
        found = causal_peaks(values, window=self.window, min_peak=self.min_peak, pre=self.pre, fall=self.fall,
                             min_gap=self.min_gap, locate=self.locate, drop=self.drop, shift=self.shift)
        return [(f + first_frame, h) for f, h, _ in found]


def causal_peaks(hist: np.ndarray, *, window: int = 100, min_peak: float = 2.0, pre: int = 5, fall: int = 2,
                 min_gap: int = 30, locate: str = "max", drop: float = 0.0, shift: int = 0) -> list[Decision]:
    """Offline `CausalPicker` on a whole histogram: (frame, height, decided at bin), the decision bin being
    the peak's + `fall`, or ``len(hist)`` for one the end of the stream confirmed."""
    CausalPicker(window=window, min_peak=min_peak, pre=pre, fall=fall, min_gap=min_gap, locate=locate, drop=drop,
                 shift=shift)  # checks the parameters
    h = np.asarray(hist, dtype=np.float64)
    if h.ndim != 1 or not np.isfinite(h).all():
        raise BadFrame(f"histogram must be 1-D and finite, got shape {h.shape}")
    n = h.size
    # candidates: higher than each of the next `fall` bins and at least as high as the `pre` before
    ok = np.ones(n, dtype=bool)
    for d in range(1, min(fall, n - 1) + 1):
        ok[: n - d] &= h[: n - d] > h[d:]
    for d in range(1, min(pre, n - 1) + 1):
        ok[d:] &= h[d:] >= h[: n - d]
    if fall < n:
        ok[: n - fall] &= h[: n - fall] - h[fall:] >= drop
    out: list[Decision] = []
    last = None
    for p in np.flatnonzero(ok).tolist():
        if last is not None and p - last < min_gap:
            continue
        lo = max(0, p - window + 1)
        mean = math.fsum(h[lo : p + 1].tolist()) / (p + 1 - lo)
        v = float(h[p])
        if not v > mean + min_peak / 2:
            continue
        last = p
        decided = p + fall if p + fall < n else n
        if locate == "max":
            out.append((p + shift, v, decided))
            continue
        frames = range(max(0, p - fall), min(n, p + fall + 1))
        weights = [max(0.0, float(h[q]) - mean) for q in frames]
        out.append((centre(p, frames, weights) + shift, v, decided))
    return out
