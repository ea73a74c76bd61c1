"""What every picker shares: the checks of `locate`, the centroid, and the bin-by-bin bookkeeping."""

from __future__ import annotations

import math

from livelaban.errors import BadFrame, InvariantError
from livelaban.params import check_choice
from livelaban.stage import Peak

LOCATES = ("max", "centroid")
NOT_STARTED = -(2**62)  # `settled` before the first bin: nothing is settled yet

__all__ = ["LOCATES", "NOT_STARTED", "Peak", "centre", "check_locate", "Stream"]


def check_locate(locate: str) -> str:
    return check_choice("locate", locate, LOCATES)


def centre(peak: int, frames, weights) -> int:
    """The weighted mean of `frames` (weights >= 0), rounded half up; `peak` when all weights are 0.

    Sums are exactly rounded (`math.fsum`) and taken relative to `peak`, so online and offline agree."""
    total = math.fsum(weights)
    if not total > 0.0:
        return peak
    offset = math.fsum(w * (f - peak) for f, w in zip(frames, weights)) / total
    return peak + math.floor(offset + 0.5)


class Stream:
    """Frame bookkeeping shared by the pickers: bins arrive one by one, consecutive, finite, until `flush`.

    Bins out of order, or a bin after `flush`, break the caller's contract (`InvariantError`); a value
    that is not finite is bad input (`BadFrame`, the bin is not taken). `flush` ends the stream once and
    keeps the state: `settled` then covers every bin, a second `flush` returns nothing, `reset` starts over.
    """

    def _start(self) -> None:
        self._first = 0  # the stream's first bin, once a bin was taken (`_n` > 0)
        self._n = 0
        self._ended = False

    def _take(self, frame: int, value: float) -> float:
        frame = int(frame)
        if self._ended:
            raise InvariantError(f"bin {frame}: the picker was flushed (reset() starts a new stream)")
        if self._n == 0:
            self._first = frame
        elif frame != self._first + self._n:
            raise InvariantError(f"bin {frame}: expected bin {self._first + self._n} (bins must arrive in order)")
        value = float(value)
        if not math.isfinite(value):
            raise BadFrame(f"bin {frame}: histogram value must be finite, got {value!r}")
        self._n += 1
        return value

    def _end(self) -> bool:
        """Mark the end of the stream; False when it was marked already (the second `flush` drains nothing)."""
        if self._ended:
            return False
        self._ended = True
        return True

    def _settled_end(self) -> int | None:
        """`settled` before the first bin and after the end; None while the stream runs."""
        if self._n == 0:
            return NOT_STARTED
        return self._first + self._n if self._ended else None
