"""The paper's two peak pickers (section 4.2), online and lagged, each with its offline reference.

Both take the histogram one bin at a time, in frame order (`process(frame, value)`), return the boundaries
that bin decided as ``(frame, height)`` pairs, and `flush()` at the end of the stream returns what the
offline reference also reports at the end. `lag` is the number of bins after a peak's bin before it can be
decided at the earliest; the actual delay of each boundary is data-dependent and is carried by the event
(`Boundary.decided_at`).

Provisional boundaries: a second picker instance fed the partial histogram as it stands when its end votes
are complete (bin f read with `BoundaryHistogram.value(f)` at model frame f + 5: segments [s, f] are all
rated, segments [f, e] not yet) decides end-vote peaks about 100 frames before the final picker. Its
histogram is about half as tall, hence ``peaks.provisional_scale`` (`make_pickers`). For peaks visible
now without any look-ahead, `peaks_in(values, first_frame)` runs the offline reference on a window of
bins, treating the window's edges as the stream's ends; calling it each frame on the newest bins gives
candidates that the final picker later confirms or retracts.

Where a boundary sits (``locate``): "max" is the paper's (the highest bin, the first on ties); "centroid" is
the centre of mass of the peak's bins above its floor (threshold picker: the bins of the excursion above
their dynamic threshold; extrema picker: the run of bins around the maximum above ``maximum − prune``), no
further than `reach` bins from the maximum. A hold between two strokes draws a peak at each stroke edge;
the centroid puts one boundary between them instead of on the taller edge. `SpacedPicker` merges boundaries
closer than a minimum gap (the higher one stays).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from livelaban.config import PeaksConfig as _PC  # the one source of the defaults
from livelaban.errors import BadFrame, ConfigError

Peak = tuple[int, float]
_REACH = max(1, _PC.window // 2)  # the extrema centroid's reach, as make_picker sets it
LOCATES = ("max", "centroid")


def _check_locate(locate: str) -> str:
    if locate not in LOCATES:
        raise ConfigError(f"locate must be one of {LOCATES}, got {locate!r}")
    return locate


def _check_int(name: str, value: int, *, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(f"{name} must be an int >= {low}, got {value!r}")
    return value


def _centre(peak: int, frames, weights) -> int:
    """The weighted mean of `frames` (weights >= 0), rounded half up; `peak` when all weights are 0.

    Sums are exactly rounded (`math.fsum`) and taken relative to `peak`, so online and offline agree."""
    total = math.fsum(weights)
    if not total > 0.0:
        return peak
    offset = math.fsum(w * (f - peak) for f, w in zip(frames, weights)) / total
    return peak + math.floor(offset + 0.5)


def _check_number(name: str, value: float, *, low: float, strict: bool) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < low or (strict and value == low):
        op = ">" if strict else ">="
        raise ConfigError(f"{name} must be a finite number {op} {low}, got {value!r}")
    return float(value)


class _Stream:
    """Frame bookkeeping shared by the pickers: bins arrive one by one, consecutive, finite."""

    def _start(self) -> None:
        self._first: int | None = None
        self._n = 0

    def _take(self, frame: int, value: float) -> float:
        frame = int(frame)
        if self._first is None:
            self._first = frame
        elif frame != self._first + self._n:
            raise BadFrame(f"bin {frame}: expected bin {self._first + self._n} (bins must arrive in order)")
        value = float(value)
        if not math.isfinite(value):
            raise BadFrame(f"bin {frame}: histogram value must be finite, got {value!r}")
        self._n += 1
        return value


# ---------------------------------------------------------------------------------------------------------
# Dual dynamic threshold


def _window_mean(values) -> float:
    # fsum is exactly rounded, so the mean is the same whatever order a ring holds the window in.
    return math.fsum(values) / len(values)


class ThresholdPicker(_Stream):
    """The paper's dual dynamic threshold, online.

    The dynamic threshold of bin f is the mean of bins f − h .. f + h, h = ``window // 2`` (the bin and its
    `window` neighbours); near the ends of the stream, the mean of the bins that exist there. The upper
    and lower thresholds are that mean ± ``min_peak / 2``. Starting armed, a bin above its upper threshold
    opens an excursion; the first later bin below its lower threshold closes it, and the boundary is the
    highest bin from the opening bin to the bin before the closing one (ties: the first). An excursion still
    open at the end of the stream is closed there by `flush()`. With ``locate="centroid"`` the boundary is
    instead the centre of mass of the excursion's bins within ``h`` bins of that maximum, each weighted by
    how far it rises above its dynamic threshold (the reported height stays the maximum's).

    Lag: bin f's threshold needs bins up to f + h, so bin f is judged when bin f + h arrives; ``lag = h``.
    A boundary at bin p closed by the fall at bin F > p is decided at bin F + h: (F − p) + lag bins late.

    Examples:
        >>> picker = ThresholdPicker(window=4, min_peak=2.0)
        >>> hist = [0, 0, 1, 6, 2, 0, 0, 0]
        >>> [b for f, v in enumerate(hist) for b in picker.process(f, v)] + picker.flush()
        [(3, 6.0)]
        >>> threshold_peaks(np.array(hist, float), window=4, min_peak=2.0)
        [(3, 6.0)]
    """

    def __init__(self, *, window: int = _PC.window, min_peak: float = _PC.min_peak, locate: str = _PC.locate) -> None:
        if isinstance(window, bool) or not isinstance(window, int) or window < 2:
            raise ConfigError(f"window must be an int >= 2 bins, got {window!r}")
        self.window = window
        self.min_peak = _check_number("min_peak", min_peak, low=0.0, strict=False)
        self.locate = _check_locate(locate)
        self.half = window // 2
        self.lag = self.half
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        self._start()
        self._size = 2 * self.half + 1
        self._buf = np.zeros(self._size)  # ring of the last 2h + 1 bins, slot = (bin − first) % size
        self._next = 0  # next bin (counted from the stream's first) to judge
        self._open = False  # inside an excursion (rose above upper, not yet below lower)
        self._open_i = 0  # the bin (relative) that opened it
        self._peak_i = 0
        self._peak_v = -math.inf
        self._recent: deque = deque(maxlen=self.half)  # centroid: (bin, weight) of the excursion's last h bins
        self._around: list = []  # centroid: (bin, weight) of the excursion's bins within h of its maximum

    def _report(self) -> Peak:
        if self.locate == "max":
            return self._first + self._peak_i, self._peak_v
        frames, weights = zip(*self._around)
        return self._first + _centre(self._peak_i, frames, weights), self._peak_v

    def _judge(self, i: int, lo_i: int, hi_i: int) -> list[Peak]:
        """Judge bin i (relative) against the mean of bins lo_i .. hi_i (all in the ring)."""
        if hi_i - lo_i + 1 == self._size:
            mean = _window_mean(self._buf.tolist())
        else:
            mean = _window_mean(self._buf[np.arange(lo_i, hi_i + 1) % self._size].tolist())
        v = float(self._buf[i % self._size])
        out: list[Peak] = []
        centroid = self.locate == "centroid"
        if self._open:
            if v < mean - self.min_peak / 2:
                out.append(self._report())
                self._open = False
                return out
            w = max(0.0, v - mean)
            if v > self._peak_v:
                self._peak_i, self._peak_v = i, v
                if centroid:
                    self._around = [*self._recent, (i, w)]  # the deque holds bins i - h .. i - 1 at most
            elif centroid and i <= self._peak_i + self.half:
                self._around.append((i, w))
            if centroid:
                self._recent.append((i, w))
        elif v > mean + self.min_peak / 2:
            self._open = True
            self._open_i = self._peak_i = i
            self._peak_v = v
            if centroid:
                w = v - mean
                self._recent.clear()
                self._recent.append((i, w))
                self._around = [(i, w)]
        return out

    def process(self, frame: int, value: float) -> list[Peak]:
        """Take bin `frame`; return the boundaries it decided (usually none)."""
        value = self._take(frame, value)
        i = self._n - 1
        self._buf[i % self._size] = value
        j = i - self.half  # the bin whose window is now complete
        out: list[Peak] = []
        if j >= 0:
            out = self._judge(j, max(0, j - self.half), i)
            self._next = j + 1
        return out

    @property
    def settled(self) -> int:
        """Every boundary at a frame before this one has been reported (none will come from the bins so far)."""
        if self._first is None:
            return -(2**62)
        return self._first + (self._open_i if self._open else self._next)

    def flush(self) -> list[Peak]:
        """End of stream: judge the last bins on the bins that exist, close an open excursion; reset."""
        out: list[Peak] = []
        last = self._n - 1
        for j in range(self._next, self._n):
            out += self._judge(j, max(0, j - self.half), last)
        if self._open:
            out.append(self._report())
        self.reset()
        return out

    def peaks_in(self, values: np.ndarray, first_frame: int = 0) -> list[Peak]:
        """The offline picker on a window of bins (its edges taken as the stream's ends); state untouched."""
        peaks = threshold_peaks(values, window=self.window, min_peak=self.min_peak, locate=self.locate)
        return [(f + first_frame, v) for f, v in peaks]


def dynamic_threshold(hist: np.ndarray, *, window: int = _PC.window) -> np.ndarray:
    """Per bin f, the mean of the bins f − window//2 .. f + window//2 that exist (the dynamic threshold)."""
    h = np.asarray(hist, dtype=np.float64)
    half = window // 2
    n = h.size
    return np.array([_window_mean(h[max(0, f - half) : min(n, f + half + 1)].tolist()) for f in range(n)])


def threshold_peaks(hist: np.ndarray, *, window: int = _PC.window, min_peak: float = _PC.min_peak,
                    locate: str = _PC.locate) -> list[Peak]:
    """Offline dual dynamic threshold on a whole histogram: boundaries as (frame, height)."""
    ThresholdPicker(window=window, min_peak=min_peak, locate=locate)  # checks the parameters
    h = np.asarray(hist, dtype=np.float64)
    if h.ndim != 1 or not np.isfinite(h).all():
        raise BadFrame(f"histogram must be 1-D and finite, got shape {h.shape}")
    mean = dynamic_threshold(h, window=window)
    upper, lower = mean + min_peak / 2, mean - min_peak / 2
    half = window // 2

    def peak(start: int, stop: int) -> Peak:  # the excursion's bins start .. stop - 1
        p = start + int(np.argmax(h[start:stop]))  # argmax: the first of equal maxima
        if locate == "max":
            return p, float(h[p])
        frames = range(max(start, p - half), min(stop, p + half + 1))
        weights = [max(0.0, float(h[j]) - float(mean[j])) for j in frames]
        return _centre(p, frames, weights), float(h[p])

    peaks: list[Peak] = []
    start = None  # bin where the open excursion began
    for f in range(h.size):
        if start is None:
            if h[f] > upper[f]:
                start = f
        elif h[f] < lower[f]:
            peaks.append(peak(start, f))
            start = None
    if start is not None:
        peaks.append(peak(start, h.size))
    return peaks


# ---------------------------------------------------------------------------------------------------------
# Pruned extrema


class ExtremaPicker(_Stream):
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
        self.prune = _check_number("prune", prune, low=0.0, strict=True)
        self.locate = _check_locate(locate)
        self.reach = _check_int("reach", reach, low=1)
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
        return self._mx_f + _centre(0, frames, weights), mx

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
        if self._first is None:
            return -(2**62)
        if self._state == -1:
            return self._mn_f
        if self.locate == "max":
            return self._mx_f
        low = self._mn_f if self._state == 1 else self._first
        return max(low, self._mx_f - self.reach)

    def flush(self) -> list[Peak]:
        """End of stream: the pending maximum if it rose `prune` above the last minimum; then reset."""
        out = [self._report()] if self._state == 1 else []
        self.reset()
        return out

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
    prune = _check_number("prune", prune, low=0.0, strict=True)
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
    _check_locate(locate)
    _check_int("reach", reach, low=1)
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
        out.append((p + _centre(0, frames, weights), v))
    return out


# ---------------------------------------------------------------------------------------------------------
# Minimum spacing


def spaced_peaks(peaks: list[Peak], *, min_gap: int) -> list[Peak]:
    """Offline: boundaries (in frame order) closer than `min_gap` frames to the last one kept are merged into
    it, the higher of the two staying (ties: the earlier), so kept boundaries are at least `min_gap` apart."""
    _check_int("min_gap", min_gap, low=0)
    out: list[Peak] = []
    for f, h in peaks:
        if out and f - out[-1][0] < min_gap:
            if h > out[-1][1]:
                out[-1] = (f, h)
        else:
            out.append((f, h))
    return out


class SpacedPicker:
    """A picker whose boundaries are at least `min_gap` frames apart (`spaced_peaks`), online.

    A boundary is held until the inner picker has settled `min_gap` frames past it (no later boundary can
    merge with it any more). Lag: the inner picker's settled frame trails the newest bin by ``lag − 1`` at
    least, so ``lag = picker.lag + min_gap − 1`` (the inner lag when `min_gap` is 0).

    Examples:
        >>> spaced = SpacedPicker(picker=ExtremaPicker(prune=3.0), min_gap=5)
        >>> hist = [0, 4, 0, 6, 0, 0, 0, 0, 0, 5, 0, 0]
        >>> [b for f, v in enumerate(hist) for b in spaced.process(f, v)] + spaced.flush()
        [(3, 6.0), (9, 5.0)]
        >>> spaced_peaks(extrema_peaks(np.array(hist, float), prune=3.0), min_gap=5)
        [(3, 6.0), (9, 5.0)]
    """

    def __init__(self, *, picker, min_gap: int) -> None:
        self.picker = picker
        self.min_gap = _check_int("min_gap", min_gap, low=0)
        self.lag = int(picker.lag) + max(0, min_gap - 1)
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        self.picker.reset()
        self._pending: Peak | None = None  # the last boundary kept, not yet reported

    def _merge(self, peaks: list[Peak]) -> list[Peak]:
        out: list[Peak] = []
        for f, h in peaks:
            if self._pending is not None and f - self._pending[0] < self.min_gap:
                if h > self._pending[1]:
                    self._pending = (f, h)
            else:
                if self._pending is not None:
                    out.append(self._pending)
                self._pending = (f, h)
        return out

    def process(self, frame: int, value: float) -> list[Peak]:
        """Take bin `frame`; return the boundaries now certain to stay."""
        out = self._merge(self.picker.process(frame, value))
        if self._pending is not None and self.picker.settled >= self._pending[0] + self.min_gap:
            out.append(self._pending)
            self._pending = None
        return out

    @property
    def settled(self) -> int:
        """Every boundary at a frame before this one has been reported."""
        inner = self.picker.settled
        return inner if self._pending is None else min(inner, self._pending[0])

    def flush(self) -> list[Peak]:
        """End of stream: what the inner picker still holds, merged, and the held boundary; then reset."""
        out = self._merge(self.picker.flush())
        if self._pending is not None:
            out.append(self._pending)
        self.reset()
        return out

    def peaks_in(self, values: np.ndarray, first_frame: int = 0) -> list[Peak]:
        """The offline picker on a window of bins (its edges taken as the stream's ends); state untouched."""
        return spaced_peaks(self.picker.peaks_in(values, first_frame), min_gap=self.min_gap)


def make_picker(method: str, *, window: int = _PC.window, min_peak: float = _PC.min_peak,
                prune: float = _PC.prune, locate: str = _PC.locate, min_gap: int = _PC.min_gap):
    """The picker named by `peaks.method` in the config: "threshold" or "extrema", located by `locate`
    (the extrema picker's centroid reaches ``window // 2`` bins, as the threshold picker's does), wrapped in
    a `SpacedPicker` when `min_gap` > 0."""
    if method == "threshold":
        picker = ThresholdPicker(window=window, min_peak=min_peak, locate=locate)
    elif method == "extrema":
        picker = ExtremaPicker(prune=prune, locate=locate, reach=max(1, window // 2))
    else:
        raise ConfigError(f"peaks.method: expected 'threshold' or 'extrema', got {method!r}")
    if _check_int("min_gap", min_gap, low=0) > 0:
        return SpacedPicker(picker=picker, min_gap=min_gap)
    return picker


def offline_peaks(hist: np.ndarray, cfg) -> list[Peak]:
    """The offline reference of the final picker a `PeaksConfig` makes, on a whole histogram."""
    return make_pickers(cfg)[0].peaks_in(np.asarray(hist, dtype=np.float64))


def make_pickers(cfg):
    """The final picker and, when ``cfg.provisional``, the provisional one, from a `PeaksConfig`.

    The provisional picker runs on the end-vote histogram (see the module docstring); its `min_peak` and
    `prune` are scaled by ``cfg.provisional_scale``; `locate` and `min_gap` are the final picker's.
    """
    kw = {"window": cfg.window, "locate": cfg.locate, "min_gap": cfg.min_gap}
    final = make_picker(cfg.method, min_peak=cfg.min_peak, prune=cfg.prune, **kw)
    if not cfg.provisional:
        return final, None
    scale = _check_number("peaks.provisional_scale", cfg.provisional_scale, low=0.0, strict=True)
    prov = make_picker(cfg.method, min_peak=cfg.min_peak * scale, prune=cfg.prune * scale, **kw)
    return final, prov
