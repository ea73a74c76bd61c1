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
lag). Sooner with bounds on the bins still open (`look_ahead`, which the segmenter gives from the votes
still to come): a peak is decided as soon as it is final and the bins after it can no longer rise to it,
0 to `fall` bins after its own bin. The boundaries are the same either way; only when they are decided
moves, and `causal_peaks(..., bounds=...)` is the offline reference of that too. The paper's pickers
decide when the histogram falls below a threshold centred 50 bins ahead, 50 to 80 bins later.

Used twice: on the end votes (the provisional picker, `peaks.causal_provisional`) and on every vote with
bounds (the fast final picker, `peaks.method: causal`, `peaks.causal`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from livelaban.errors import BadFrame, InvariantError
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
        self.ahead = self.fall  # open bins `look_ahead` uses
        self._size = max(self.window, self.pre, self.fall) + self.fall + 1
        self.reset()

    def reset(self) -> None:
        """Forget the stream."""
        self._start()
        self._buf = [0.0] * self._size  # ring of the newest bins, slot = (bin − first) % size
        self._next = 0  # next bin (counted from the stream's first) to judge
        self._last: int | None = None  # the last boundary's bin (relative), for min_gap
        self._ahead: dict[int, tuple[float, float]] = {}  # open bins (relative): (low, high) from look_ahead

    def _known(self, q: int) -> tuple[float, float] | None:
        """Bin q's value as far as it is known: (low, high); equal for a final bin, the bounds `look_ahead`
        gave for a bin still open, None for a bin not seen (or past the stream's end)."""
        if q < self._n:
            v = self._buf[q % self._size]
            return v, v
        return self._ahead.get(q)

    def _verdict(self, j: int) -> bool | None:
        """Whether final bin j (relative) is a boundary: True or False when the bins known so far settle it,
        None when the bins after it are not known well enough yet (the stream's end counts as a fall)."""
        buf, size = self._buf, self._size
        v = buf[j % size]
        if any(buf[q % size] > v for q in range(max(0, j - self.pre), j)):
            return False
        if self._last is not None and j - self._last < self.min_gap:
            return False
        lo = max(0, j - self.window + 1)
        mean = math.fsum(buf[q % size] for q in range(lo, j + 1)) / (j + 1 - lo)
        if not v > mean + self.min_peak / 2:
            return False
        unsure = False
        for q in range(j + 1, j + self.fall + 1):
            known = self._known(q)
            if known is None:
                if self._ended:
                    break  # past the end: the end falls
                return None
            low, high = known
            if low >= v:
                return False
            if high >= v:
                unsure = True
            if q == j + self.fall:  # the full fall is there: it must drop far enough
                if v - low < self.drop:
                    return False
                if v - high < self.drop:
                    unsure = True
        if unsure or (self.locate == "centroid" and not self._ended and j + self.fall >= self._n):
            return None  # the centroid is placed by the bins after the peak: they must be final
        return True

    def _peak(self, j: int) -> Peak:
        buf, size = self._buf, self._size
        v = buf[j % size]
        if self.locate == "max":
            return self._first + j + self.shift, v
        lo = max(0, j - self.window + 1)
        mean = math.fsum(buf[q % size] for q in range(lo, j + 1)) / (j + 1 - lo)
        frames = range(max(0, j - self.fall), min(j + self.fall, self._n - 1) + 1)
        weights = [max(0.0, buf[q % size] - mean) for q in frames]
        return self._first + centre(j, frames, weights) + self.shift, v

    def _advance(self) -> list[Peak]:
        """Judge the final bins in order while the bins after them settle it."""
        out: list[Peak] = []
        while self._next < self._n:
            j = self._next
            verdict = self._verdict(j)
            if verdict is None:
                break
            if verdict:
                self._last = j
                out.append(self._peak(j))
            self._next = j + 1
        return out

    def process(self, frame: int, value: float) -> list[Peak]:
        """Take final bin `frame`; return the boundaries now decided (bin `frame` − fall at the latest)."""
        value = self._take(frame, value)
        i = self._n - 1
        self._buf[i % self._size] = value
        bounds = self._ahead.pop(i, None)
        if bounds is not None and not bounds[0] <= value <= bounds[1]:
            raise InvariantError(f"bin {frame}: final value {value!r} outside the bounds {bounds} look_ahead gave")
        return self._advance()

    def look_ahead(self, frame: int, low: Sequence[float], high: Sequence[float]) -> list[Peak]:
        """Bounds on the bins still open after the final ones: bin ``frame + k`` (the first one that is not
        final yet, and those after it) will end between ``low[k]`` and ``high[k]``. A peak whose fall they
        already settle is decided now, before those bins are final; return the boundaries decided.

        The bounds must hold (the votes still to come, `IncrementalScorer.votes_to_come`); a final bin outside its
        bounds is a broken contract (`InvariantError`). With ``locate="centroid"`` the bins after a peak
        place it, so it waits for them to be final; bounds then serve only to reject."""
        first = int(frame) - self._first
        if self._ended or first != self._n:
            raise InvariantError(f"look_ahead at bin {frame}: the next bin to come is {self._first + self._n}")
        self._ahead = {first + k: (float(a), float(b))
                       for k, (a, b) in enumerate(zip(low[: self.fall], high[: self.fall]))}
        return self._advance()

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
        self._ahead = {}
        return self._advance()

    def peaks_in(self, values: np.ndarray, first_frame: int = 0) -> list[Peak]:
        """The offline picker on a window of bins (its edges taken as the stream's ends); state untouched."""
        found = causal_peaks(values, window=self.window, min_peak=self.min_peak, pre=self.pre, fall=self.fall,
                             min_gap=self.min_gap, locate=self.locate, drop=self.drop, shift=self.shift)
        return [(f + first_frame, h) for f, h, _ in found]


Bounds = Callable[[int], tuple[Sequence[float], Sequence[float]]]
"""`bounds(d)`: (low, high) of bins d, d + 1, ... as they stand when bins 0 .. d − 1 are final."""


def causal_peaks(hist: np.ndarray, *, window: int = 100, min_peak: float = 2.0, pre: int = 5, fall: int = 2,
                 min_gap: int = 30, locate: str = "max", drop: float = 0.0, shift: int = 0,
                 bounds: Bounds | None = None) -> list[Decision]:
    """Offline `CausalPicker` on a whole histogram: (frame, height, decided at bin), the decision bin being
    the peak's + `fall`, or ``len(hist)`` for one the end of the stream confirmed.

    With `bounds` (what `look_ahead` is given online, as a function of the number of final bins), the
    decision bin is the newest final bin when the boundary is decided: bins are judged in order, each once
    the bins after it settle it (`_settles`), so a boundary is decided when it and every bin before it are
    settled; the boundaries are the same as without."""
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
    past = np.ones(n, dtype=bool)
    for d in range(1, min(pre, n - 1) + 1):
        past[d:] &= h[d:] >= h[: n - d]
    ok &= past
    if fall < n:
        ok[: n - fall] &= h[: n - fall] - h[fall:] >= drop
    found: list[tuple[int, float, float]] = []  # (peak bin, height, its threshold)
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
        found.append((p, v, mean))
    decided = {p: (p + fall if p + fall < n else n) for p, _, _ in found}
    if bounds is not None:
        decided = _decision_bins(h, past, [p for p, _, _ in found], bounds, window=window, min_peak=min_peak,
                                 fall=fall, min_gap=min_gap, drop=drop, centroid=locate == "centroid")
    out: list[Decision] = []
    for p, v, mean in found:
        if locate == "max":
            out.append((p + shift, v, decided[p]))
            continue
        frames = range(max(0, p - fall), min(n, p + fall + 1))
        weights = [max(0.0, float(h[q]) - mean) for q in frames]
        out.append((centre(p, frames, weights) + shift, v, decided[p]))
    return out


def _decision_bins(h: np.ndarray, past: np.ndarray, peaks: list[int], bounds: Bounds, *, window: int,
                   min_peak: float, fall: int, min_gap: int, drop: float, centroid: bool) -> dict[int, int]:
    """The decision bin of each of `peaks` (the boundaries found on the final histogram `h`) when open bins
    have `bounds`: bin j is settled at the first d (bins < d final) at which its verdict cannot change, and
    judged once every bin before it is; reported as d − 1, or ``len(h)`` when only the end settles it."""
    n = h.size
    accepted = set(peaks)
    out: dict[int, int] = {}
    judged = 0  # the d at which every bin so far was judged
    last = None
    for j in range(n):
        settle = j + 1
        v = float(h[j])
        maybe = bool(past[j]) and (last is None or j - last >= min_gap)
        if maybe:
            lo = max(0, j - window + 1)
            maybe = v > math.fsum(h[lo : j + 1].tolist()) / (j + 1 - lo) + min_peak / 2
        if maybe:
            settle = _settles(h, j, v, bounds, fall=fall, drop=drop, centroid=centroid)
        judged = max(judged, settle)
        if j in accepted:
            last = j
            out[j] = judged - 1 if judged <= n else n
    return out


def _settles(h: np.ndarray, j: int, v: float, bounds: Bounds, *, fall: int, drop: float, centroid: bool) -> int:
    """The first d (bins < d final, those from d on within `bounds(d)`) at which the fall after bin j is
    settled, j passing the past conditions; ``len(h) + 1`` when only the stream's end settles it."""
    n = h.size
    for d in range(j + 1, min(j + fall + 1, n) + 1):
        low, high = bounds(d) if d < n else ((), ())
        verdict: bool | None = True
        for q in range(j + 1, j + fall + 1):
            if q >= n:  # past the stream's end: open (unknown) until the end is known, then a fall
                if d < n:
                    verdict = None
                break
            lo_q, hi_q = (h[q], h[q]) if q < d else (low[q - d], high[q - d])
            if lo_q >= v:
                verdict = False
                break
            if hi_q >= v:
                verdict = None
            if q == j + fall:
                if v - lo_q < drop:
                    verdict = False
                    break
                if v - hi_q < drop:
                    verdict = None
        if verdict is False:
            return d
        if verdict and not (centroid and j + fall >= d):
            return d if j + fall < n else n + 1
    return n + 1
