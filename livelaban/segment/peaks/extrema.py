"""The paper's pruned extrema picker (section 4.2, Fig. 7a), online and lagged, with its offline reference."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from livelaban.config import PeaksConfig as _PC  # the one source of the defaults
from livelaban.errors import BadFrame
from livelaban.params import check_int, check_number
from livelaban.segment.peaks._base import Peak, Stream, centre, check_locate

_REACH = max(1, _PC.window // 2)  # the extrema centroid's reach, as make_picker sets it


class ExtremaPicker(Stream):
    """Local maxima and minima pruned until consecutive ones differ by at least `prune`, online.

    The pruning rule (a hysteresis walk, "zigzag"): from the start, a maximum survives when a later bin
    lies at least `prune` below it before any bin rises above it, and a minimum survives when a later bin
    lies at least `prune` above it before any bin falls below it; surviving maxima and minima alternate,
    each is the highest (lowest) bin between its surviving neighbours, the first one on ties, and
    consecutive ones differ by at least `prune`. The stream's first bin counts as preceded by a low, so a
    peak at the very start survives once the fall after it is seen. At the end of the stream, `flush()`
    reports the maximum still pending if it rose at least `prune` above the last surviving minimum (the
    end counts as followed by a low). Boundaries are the surviving maxima; with ``locate="centroid"``, the
    centre of mass of the run of bins around each surviving maximum that lie above ``maximum − prune``
    (weights: their height above that floor), no further than `reach` bins from the maximum.

    Lag: a maximum at bin p is decided by the first later bin at least `prune` below it, at the earliest
    the next bin, so ``lag = 1``; the actual delay depends on how fast the histogram falls (unbounded on a
    slow decline) and is carried by each event.

    Examples:
        >>> picker = ExtremaPicker(prune=3.0)
        >>> hist = [0, 4, 2, 5, 1, 1, 7, 6]
        >>> [b for f, v in enumerate(hist) for b in picker.process(f, v)] + picker.flush()
        [(3, 5.0), (6, 7.0)]
        >>> extrema_peaks(np.array(hist, float), prune=3.0)
        [(3, 5.0), (6, 7.0)]
    """

    def __init__(self, *, prune: float = _PC.prune, locate: str = _PC.locate, reach: int = _REACH) -> None:
        self.prune = check_number("prune", prune, low=0.0, strict_low=True)
        self.locate = check_locate(locate)
        self.reach = check_int("reach", reach, low=1)
        self.lag = 1
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        self._start()
        self._state = 0  # 0: no extremum survives yet; +1: seeking a maximum; −1: seeking a minimum
        self._mx_f = self._mn_f = 0
        self._mx = -math.inf
        self._mn = math.inf
        self._recent: deque = deque(maxlen=self.reach)  # centroid: the last `reach` bins
        self._left: list = []  # centroid: the bins before the pending maximum (at most `reach`)
        self._right: list = []  # centroid: the bins after it (at most `reach`), all above its floor

    def _set_max(self, f: int, v: float) -> None:
        self._mx, self._mx_f = v, f
        if self.locate == "centroid":
            self._left, self._right = list(self._recent), []

    def _report(self) -> Peak:
        if self.locate == "max":
            return self._mx_f, self._mx
        mx, prune = self._mx, self.prune
        left = []
        for v in reversed(self._left):
            if not mx - v < prune:
                break
            left.append(v)
        right = []
        for v in self._right:
            if not mx - v < prune:
                break
            right.append(v)
        frames = [*range(-len(left), 0), 0, *range(1, len(right) + 1)]
        weights = [prune - (mx - v) for v in (*reversed(left), mx, *right)]
        return self._mx_f + centre(0, frames, weights), mx

    def process(self, frame: int, value: float) -> list[Peak]:
        """Take bin `frame`; return the maximum it confirmed, if any."""
        v = self._take(frame, value)
        f = self._first + self._n - 1
        out: list[Peak] = []
        at_max = False  # this bin is the pending maximum
        if self._state == 0:
            if v > self._mx:
                self._set_max(f, v)
                at_max = True
            if v < self._mn:
                self._mn, self._mn_f = v, f
            if self._mx - v >= self.prune:
                out.append(self._report())
                self._state, self._mn, self._mn_f = -1, v, f
            elif v - self._mn >= self.prune:
                self._state = 1
                self._set_max(f, v)
                at_max = True
        elif self._state == 1:
            if v > self._mx:
                self._set_max(f, v)
                at_max = True
            elif self._mx - v >= self.prune:
                out.append(self._report())
                self._state, self._mn, self._mn_f = -1, v, f
        else:
            if v < self._mn:
                self._mn, self._mn_f = v, f
            elif v - self._mn >= self.prune:
                self._state = 1
                self._set_max(f, v)
                at_max = True
        if self.locate == "centroid":
            if not at_max and self._state != -1 and len(self._right) < self.reach:
                self._right.append(v)
            self._recent.append(v)
        return out

    @property
    def settled(self) -> int:
        """Every boundary at a frame before this one has been reported: a maximum still to be confirmed is the
        pending one or a later one (while seeking a minimum, one after the last minimum); with the centroid,
        it may lie up to `reach` bins before that maximum, never at or before the last surviving minimum."""
        end = self._settled_end()
        if end is not None:
            return end
        if self._state == -1:
            return self._mn_f
        if self.locate == "max":
            return self._mx_f
        low = self._mn_f if self._state == 1 else self._first
        return max(low, self._mx_f - self.reach)

    def flush(self) -> list[Peak]:
        """End of stream: the pending maximum if it rose `prune` above the last minimum, once; the state stays
        (a second `flush` returns nothing, `reset` starts over)."""
        if not self._end():
            return []
        return [self._report()] if self._state == 1 else []

    def peaks_in(self, values: np.ndarray, first_frame: int = 0) -> list[Peak]:
        """The offline picker on a window of bins (its edges taken as the stream's ends); state untouched."""
        peaks = extrema_peaks(values, prune=self.prune, locate=self.locate, reach=self.reach)
        return [(f + first_frame, v) for f, v in peaks]


def turning_points(hist: np.ndarray) -> np.ndarray:
    """Indices of the local maxima and minima (plateaus at their first bin), both ends included, in order."""
    h = np.asarray(hist, dtype=np.float64)
    if h.size == 0:
        return np.zeros(0, dtype=np.int64)
    idx = np.flatnonzero(np.r_[True, np.diff(h) != 0])  # first bin of each run of equal values
    if idx.size <= 2:
        return idx
    slope = np.sign(np.diff(h[idx]))
    inner = idx[1:-1][slope[:-1] != slope[1:]]
    return np.r_[idx[0], inner, idx[-1]]


def pruned_extrema(hist: np.ndarray, *, prune: float = _PC.prune) -> list[tuple[int, float, int]]:
    """The surviving maxima and minima as (frame, height, +1 for a maximum / −1 for a minimum), in order.

    Lists the local extrema (`turning_points`), then walks them once: the pending extremum is kept until
    the next one lies `prune` beyond it the other way (see `ExtremaPicker` for the rule and both ends; a
    minimum pending at the end is listed when it fell `prune` below the last maximum). The points the
    paper's Fig. 7(a) joins with lines.
    """
    prune = check_number("prune", prune, low=0.0, strict_low=True)
    h = np.asarray(hist, dtype=np.float64)
    if h.ndim != 1 or not np.isfinite(h).all():
        raise BadFrame(f"histogram must be 1-D and finite, got shape {h.shape}")
    pts = turning_points(h)
    if pts.size == 0:
        return []
    out: list[tuple[int, float, int]] = []
    hi = lo = int(pts[0])  # highest and lowest turning point since the last survivor
    seeking = 0
    for p in pts[1:].tolist():
        v = h[p]
        if seeking >= 0 and v > h[hi]:
            hi = p
        if seeking <= 0 and v < h[lo]:
            lo = p
        if seeking >= 0 and h[hi] - v >= prune:
            out.append((hi, float(h[hi]), 1))
            seeking, lo = -1, p
        elif seeking <= 0 and v - h[lo] >= prune:
            out.append((lo, float(h[lo]), -1))
            seeking, hi = 1, p
    if seeking == 1:
        out.append((hi, float(h[hi]), 1))
    elif seeking == -1:
        out.append((lo, float(h[lo]), -1))
    return out


def extrema_peaks(hist: np.ndarray, *, prune: float = _PC.prune, locate: str = _PC.locate,
                  reach: int = _REACH) -> list[Peak]:
    """Offline pruned extrema on a whole histogram: the surviving maxima as (frame, height), each at its
    maximum or at its centroid (see `ExtremaPicker`)."""
    check_locate(locate)
    check_int("reach", reach, low=1)
    maxima = [(f, v) for f, v, kind in pruned_extrema(hist, prune=prune) if kind == 1]
    if locate == "max":
        return maxima
    h = np.asarray(hist, dtype=np.float64)
    out: list[Peak] = []
    prune = float(prune)
    for p, v in maxima:  # a bin is in the run when v - bin < prune, as the online picker tests it
        lo = p
        while lo - 1 >= max(0, p - reach) and v - float(h[lo - 1]) < prune:
            lo -= 1
        hi = p
        while hi + 1 <= min(h.size - 1, p + reach) and v - float(h[hi + 1]) < prune:
            hi += 1
        frames = range(lo - p, hi - p + 1)
        weights = [prune - (v - float(h[j])) for j in range(lo, hi + 1)]
        out.append((p + centre(0, frames, weights), v))
    return out
