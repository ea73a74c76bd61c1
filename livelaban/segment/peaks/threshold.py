"""The paper's dual dynamic threshold picker (section 4.2), online and lagged, with its offline reference."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from livelaban.config import PeaksConfig as _PC  # the one source of the defaults
from livelaban.errors import BadFrame
from livelaban.params import check_int, check_number
from livelaban.segment.peaks._base import Peak, Stream, centre, check_locate


def _window_mean(values) -> float:
    # fsum is exactly rounded, so the mean is the same whatever order a ring holds the window in.
    return math.fsum(values) / len(values)


class ThresholdPicker(Stream):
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
        self.window = check_int("window", window, low=2)
        self.min_peak = check_number("min_peak", min_peak, low=0.0)
        self.locate = check_locate(locate)
        self.half = window // 2
        # the threshold of bin f: the mean of bins f − behind .. f + ahead (those that exist)
        self.behind = self.ahead = self.half
        self.lag = self.ahead
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        self._start()
        self._size = self.behind + self.ahead + 1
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
        return self._first + centre(self._peak_i, frames, weights), self._peak_v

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
        j = i - self.ahead  # the bin whose window is now complete
        out: list[Peak] = []
        if j >= 0:
            out = self._judge(j, max(0, j - self.behind), i)
            self._next = j + 1
        return out

    @property
    def settled(self) -> int:
        """Every boundary at a frame before this one has been reported (none will come from the bins so far)."""
        end = self._settled_end()
        if end is not None:
            return end
        return self._first + (self._open_i if self._open else self._next)

    def flush(self) -> list[Peak]:
        """End of stream: judge the last bins on the bins that exist and close an open excursion, once; the
        state stays (a second `flush` returns nothing, `reset` starts over)."""
        if not self._end():
            return []
        out: list[Peak] = []
        last = self._n - 1
        for j in range(self._next, self._n):
            out += self._judge(j, max(0, j - self.behind), last)
        self._next = self._n
        if self._open:
            out.append(self._report())
            self._open = False
        return out

    def peaks_in(self, values: np.ndarray, first_frame: int = 0) -> list[Peak]:
        """The offline picker on a window of bins (its edges taken as the stream's ends); state untouched."""
        peaks = threshold_peaks(values, window=self.window, min_peak=self.min_peak, locate=self.locate)
        return [(f + first_frame, v) for f, v in peaks]


def dynamic_threshold(hist: np.ndarray, *, window: int = _PC.window) -> np.ndarray:
    """Per bin f, the mean of the bins f − window//2 .. f + window//2 that exist (the dynamic threshold)."""
    h = np.asarray(hist, dtype=np.float64)
    behind = ahead = window // 2
    n = h.size
    return np.array([_window_mean(h[max(0, f - behind) : min(n, f + ahead + 1)].tolist()) for f in range(n)])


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
        return centre(p, frames, weights), float(h[p])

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
