"""A minimum spacing between boundaries, around any picker, online and offline."""

from __future__ import annotations

import numpy as np

from livelaban.params import check_int
from livelaban.stage import Peak, Picker


def spaced_peaks(peaks: list[Peak], *, min_gap: int) -> list[Peak]:
    """Offline: boundaries (in frame order) closer than `min_gap` frames to the last one kept are merged into
    it, the higher of the two staying (ties: the earlier), so kept boundaries are at least `min_gap` apart."""
    check_int("min_gap", min_gap, low=0)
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
        >>> from livelaban.segment.peaks import ExtremaPicker, extrema_peaks
        >>> spaced = SpacedPicker(picker=ExtremaPicker(prune=3.0), min_gap=5)
        >>> hist = [0, 4, 0, 6, 0, 0, 0, 0, 0, 5, 0, 0]
        >>> [b for f, v in enumerate(hist) for b in spaced.process(f, v)] + spaced.flush()
        [(3, 6.0), (9, 5.0)]
        >>> spaced_peaks(extrema_peaks(np.array(hist, float), prune=3.0), min_gap=5)
        [(3, 6.0), (9, 5.0)]
    """

    def __init__(self, *, picker: Picker, min_gap: int) -> None:
        self.picker = picker
        self.min_gap = check_int("min_gap", min_gap, low=0)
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
        """End of stream: what the inner picker still holds, merged, and the held boundary; the state stays
        (a second `flush` returns nothing, `reset` starts over)."""
        out = self._merge(self.picker.flush())
        if self._pending is not None:
            out.append(self._pending)
            self._pending = None
        return out

    def peaks_in(self, values: np.ndarray, first_frame: int = 0) -> list[Peak]:
        """The offline picker on a window of bins (its edges taken as the stream's ends); state untouched."""
        inner = self.picker.peaks_in(values, first_frame)  # type: ignore[attr-defined]
        return spaced_peaks(inner, min_gap=self.min_gap)
