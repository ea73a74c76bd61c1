"""The boundary histogram: votes per model frame over a sliding window that knows which bins are final.

A rated candidate segment [s, e] votes at s and at e. Bin f is FINAL once every segment that can vote on it
has been rated: the last of them is [f, f + 100], rated when frame f + 100 + 5 is in (DESIGN.md), so with
the default ``final_lag = 105`` bin f is final when `advance(f + 105)` is called.

Votes are summed in fixed point (multiples of ``2**-24``): hard votes are exact integers, soft votes are
resolved to 6e-8, and a bin's value does not depend on the order its votes arrived in. So the histogram
built frame by frame equals the offline one exactly, whatever order the scorer rates segments in.

Memory is one preallocated ring of `capacity` bins: a session of any length uses the same memory.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from livelaban.errors import InvariantError
from livelaban.params import check_int

_SCALE = float(2**24)  # fixed-point ticks per vote unit


class VoteError(InvariantError, ValueError):
    """A vote or read for a bin the histogram cannot take (already final, dropped, out of the window), or
    frames going back: the scorer broke the histogram's contract, never bad input (`InvariantError`)."""


def _ticks(weight: float) -> int:
    # Python's round() and np.rint both round half to even; weight * 2**24 is exact in float64.
    return int(round(weight * _SCALE))


class BoundaryHistogram:
    """Votes per model frame over a sliding window of `capacity` bins; bins become final `final_lag` late.

    Bins ``[n_final, n_final + capacity)`` may be voted on (bins before `n_final` are final); bins are
    kept until the ring needs their slot, so recent final bins can still be read.

    Examples:
        >>> h = BoundaryHistogram(capacity=16, final_lag=3)
        >>> h.add(2); h.add(2, 0.5); h.add(4)
        >>> h.advance(4)
        (0, array([0., 0.]))
        >>> h.advance(7)
        (2, array([1.5, 0. , 1. ]))
        >>> h.value(7)
        0.0
    """

    def __init__(self, *, capacity: int = 512, final_lag: int = 105) -> None:
        check_int("final_lag", final_lag, low=0)
        check_int("capacity", capacity, low=final_lag + 1)
        self.capacity, self.final_lag = capacity, final_lag
        self.reset()

    def reset(self) -> None:
        """Forget every vote: an empty histogram at frame 0."""
        self._bins = np.zeros(self.capacity, dtype=np.int64)  # ring of ticks, slot = frame % capacity
        self._top = 0  # one past the highest frame whose slot is in use; kept: [_top - capacity, _top)
        self._final = 0  # bins < _final are final (and were returned by advance)
        self._t = -1  # last frame passed to advance

    @property
    def n_final(self) -> int:
        """Number of final bins: bins 0 .. n_final − 1 are final."""
        return self._final

    @property
    def first_kept(self) -> int:
        """The oldest bin still held (readable by `value`)."""
        return max(0, self._top - self.capacity)

    def _claim(self, frame: int) -> None:
        """Make the ring cover `frame` (>= _top), dropping the oldest (final) bins."""
        n_new = frame + 1 - self._top
        if n_new == 1:
            self._bins[frame % self.capacity] = 0
        elif n_new >= self.capacity:
            self._bins[:] = 0
        else:
            slots = np.arange(self._top, frame + 1) % self.capacity
            self._bins[slots] = 0
        self._top = frame + 1

    def _check_vote(self, frame: int) -> None:
        if frame < 0:
            raise VoteError(f"vote for bin {frame}: frames start at 0")
        if frame < self._final:
            state = "dropped" if frame < self.first_kept else "already final"
            raise VoteError(
                f"vote for bin {frame}: bin is {state} (bins < {self._final} are final at frame {self._t})"
            )
        if frame >= self._final + self.capacity:
            raise VoteError(
                f"vote for bin {frame}: beyond the window (capacity {self.capacity}, "
                f"open bins from {self._final})"
            )

    def add(self, frame: int, weight: float = 1.0) -> None:
        """Add a vote of `weight` (finite, >= 0) to bin `frame`."""
        frame = int(frame)
        if not (math.isfinite(weight) and weight >= 0.0):
            raise VoteError(f"vote for bin {frame}: weight must be finite and >= 0, got {weight!r}")
        self._check_vote(frame)
        if frame >= self._top:
            self._claim(frame)
        self._bins[frame % self.capacity] += _ticks(weight)

    def add_many(self, frames: np.ndarray, weights: np.ndarray | float = 1.0) -> None:
        """Add many votes at once (same result as `add` for each pair; all are checked first)."""
        frames = np.asarray(frames, dtype=np.int64).ravel()
        w = np.broadcast_to(np.asarray(weights, dtype=np.float64), frames.shape)
        if frames.size == 0:
            return
        bad = ~(np.isfinite(w) & (w >= 0.0))
        if bad.any():
            i = int(np.argmax(bad))
            raise VoteError(f"vote for bin {int(frames[i])}: weight must be finite and >= 0, got {w[i]!r}")
        self._check_vote(int(frames.min()))
        self._check_vote(int(frames.max()))
        top = int(frames.max())
        if top >= self._top:
            self._claim(top)
        np.add.at(self._bins, frames % self.capacity, np.rint(w * _SCALE).astype(np.int64))

    def advance(self, t: int) -> tuple[int, np.ndarray]:
        """Model frame `t` has been processed: return the bins that just became final.

        Returns ``(first_frame, values)``: bins ``first_frame ..`` in order, final from now on; `values` is
        empty when none became final. Bin f becomes final at ``t = f + final_lag``.
        """
        t = int(t)
        if t < self._t:
            raise VoteError(f"advance({t}) after advance({self._t}): frames must not go back")
        self._t = t
        first = self._final
        stop = max(first, t - self.final_lag + 1)
        self._final = stop
        return first, self._read(first, stop)

    def flush(self) -> tuple[int, np.ndarray]:
        """End of stream: no more votes will come, so every bin up to the last frame (or vote) is final.

        Returns the bins that became final, as `advance` does; votes after this raise.
        """
        first = self._final
        stop = max(first, self._t + 1, self._top)
        self._final = stop
        return first, self._read(first, stop)

    def _read(self, start: int, stop: int) -> np.ndarray:
        out = np.zeros(max(0, stop - start), dtype=np.float64)
        hi = min(stop, self._top)  # bins >= _top have no votes yet
        if hi == start + 1:
            out[0] = self._bins[start % self.capacity] / _SCALE
        elif hi > start:
            slots = np.arange(start, hi) % self.capacity
            out[: hi - start] = self._bins[slots] / _SCALE
        return out

    def _check_read(self, start: int, stop: int) -> None:
        if start < self.first_kept or start < 0:
            raise VoteError(f"bin {start} was dropped (bins kept from {self.first_kept})")
        if stop > self._final + self.capacity:
            raise VoteError(
                f"bin {stop - 1} is beyond the window "
                f"(capacity {self.capacity}, open bins from {self._final})"
            )

    def value(self, frame: int) -> float:
        """The current value of bin `frame`, final or partial."""
        frame = int(frame)
        self._check_read(frame, frame + 1)
        return float(self._read(frame, frame + 1)[0])

    def values(self, start: int, stop: int) -> np.ndarray:
        """Current values of bins ``start .. stop − 1`` (final and partial alike), a new array."""
        start, stop = int(start), int(stop)
        if stop < start:
            raise VoteError(f"values({start}, {stop}): stop before start")
        if stop > start:
            self._check_read(start, stop)
        return self._read(start, stop)


def histogram_offline(votes: Iterable[tuple[int, float]], n_frames: int) -> np.ndarray:
    """The `n_frames` bins of a whole recording from (frame, weight) votes, summed as the online one sums."""
    pairs = list(votes)
    out = np.zeros(n_frames, dtype=np.int64)
    if pairs:
        frames = np.fromiter((p[0] for p in pairs), dtype=np.int64, count=len(pairs))
        weights = np.fromiter((p[1] for p in pairs), dtype=np.float64, count=len(pairs))
        bad = (frames < 0) | (frames >= n_frames)
        if bad.any():
            raise VoteError(f"vote for bin {int(frames[np.argmax(bad)])}: outside 0 .. {n_frames - 1}")
        badw = ~(np.isfinite(weights) & (weights >= 0.0))
        if badw.any():
            raise VoteError(f"weight must be finite and >= 0, got {weights[np.argmax(badw)]!r}")
        np.add.at(out, frames, np.rint(weights * _SCALE).astype(np.int64))
    return out / _SCALE


def segment_votes(starts, ends, weights, *, start_weight: float = 1.0) -> list[tuple[int, float]]:
    """The (frame, weight) votes of rated segments [starts[i], ends[i]] with vote weights `weights`: each with a
    weight > 0 votes `start_weight` × its weight at its start and its weight at its end (`Segmenter`)."""
    s = np.asarray(starts, dtype=np.int64).ravel()
    e = np.asarray(ends, dtype=np.int64).ravel()
    w = np.asarray(weights, dtype=np.float64).ravel()
    if not s.shape == e.shape == w.shape:
        raise VoteError(f"starts, ends and weights must have the same length, got {s.size}, {e.size}, {w.size}")
    keep = w > 0
    sw = float(start_weight)
    return list(zip(s[keep].tolist(), (w[keep] * sw).tolist())) + list(zip(e[keep].tolist(), w[keep].tolist()))
