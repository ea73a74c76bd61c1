"""The phrase level: a second boundary stream above the gestures, online (decision 28).

Input, per model frame k, the whole-body descriptor row of `livelaban.segment.wholebody` (posture and Effort
of the marker cloud, no marker names); and, from the segmenter, its final gesture boundaries and how far it
has settled (`Picker.settled`: no gesture boundary before that frame can come any more).

1. Two-window test. For a candidate frame c, the left window holds the rows c − W .. c − 1 and the right
   one c .. c + W − 1. The novelty of c is the mean over the descriptor's columns of
   ``(mean_L − mean_R)² / (var_L + var_R + floor²)`` — how far apart the two windows' distributions sit,
   in units of their own spread, so that a walk (which swings) does not differ from itself. A column with
   fewer than half its rows valid in either window is left out; with no column left the novelty is NaN.
   It is known at frame c + W − 1.
2. Peaks. c is a phrase boundary when its novelty is at least `threshold`, higher than every novelty of the
   `radius` frames before it and at least every one of the `radius` frames after it, and at least
   `min_gap` frames after the previous phrase boundary. Decided at c + W − 1 + radius: the provisional
   `Phrase` (at frame c).
3. Snap. The final `Phrase` sits at the final gesture boundary nearest c within `snap` frames (the earlier
   on a tie), else at c; it is decided once the gesture level has settled past c + snap (at once when
   there is no gesture level: `snap_to_gestures=False`).

`pick_phrases_offline` computes the same events from the whole take at once (a loop over candidates, not
a stream); the test `tests/test_phrases.py` holds the two equal, frames and decision frames.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from livelaban.config import PhrasesConfig, ResampleConfig
from livelaban.errors import InvariantError
from livelaban.output.events import Phrase
from livelaban.params import check_int, check_number
from livelaban.segment.wholebody import N_COLUMNS

# floor of each column's spread (the same units as the column): below it two windows count as equally still
FLOOR = np.array([0.05, 0.02, 0.02, 0.02, 0.05, 0.1, 0.1, 0.3, 0.3, 0.3])


def novelty(left: np.ndarray, right: np.ndarray, floor: np.ndarray = FLOOR) -> float:
    """The two-window statistic of the module docstring for windows `[W, D]` (NaN rows allowed)."""
    w = left.shape[0]
    if not (np.isnan(left).any() or np.isnan(right).any()):  # the usual case, without the nan-functions
        ml, mr = left.mean(axis=0), right.mean(axis=0)
        vl, vr = left.var(axis=0), right.var(axis=0)
        return float(np.mean((ml - mr) ** 2 / (vl + vr + floor ** 2)))
    n_l = (~np.isnan(left)).sum(axis=0)
    n_r = (~np.isnan(right)).sum(axis=0)
    ok = (2 * n_l >= w) & (2 * n_r >= w)
    if not ok.any():
        return math.nan
    lo, ro = left[:, ok], right[:, ok]
    ml, mr = np.nanmean(lo, axis=0), np.nanmean(ro, axis=0)
    vl, vr = np.nanvar(lo, axis=0), np.nanvar(ro, axis=0)
    return float(np.mean((ml - mr) ** 2 / (vl + vr + floor[ok] ** 2)))


def _is_peak(before: Sequence[float] | np.ndarray, value: float, after: Sequence[float] | np.ndarray,
             threshold: float) -> bool:
    if math.isnan(value) or value < threshold:
        return False
    return all(not (v >= value) for v in before) and all(not (v > value) for v in after)


def _snap(c: int, gestures: Sequence[int], snap: int) -> int:
    near = [g for g in gestures if abs(g - c) <= snap]
    return min(near, key=lambda g: (abs(g - c), g)) if near else c


@dataclass(frozen=True)
class PhraseSettings:
    """The picker's settings (config.yaml `phrases:`; docs/config.md)."""

    window: int = PhrasesConfig.window
    threshold: float = PhrasesConfig.threshold
    radius: int = PhrasesConfig.radius
    min_gap: int = PhrasesConfig.min_gap
    snap: int = PhrasesConfig.snap

    def __post_init__(self) -> None:
        check_int("phrases.window", self.window, low=2)
        check_number("phrases.threshold", self.threshold, low=0.0)
        check_int("phrases.radius", self.radius, low=0)
        check_int("phrases.min_gap", self.min_gap, low=1)
        check_int("phrases.snap", self.snap, low=0)


class PhrasePicker:
    """Descriptor rows ``(k, row)`` in, `Phrase` events out (provisional, then final): a `Stage`.

    `gesture(frame)` tells it a final gesture boundary, `settle(frame)` how far the gesture level has
    settled; the chain calls both before the model frame they belong to. `settled` is the first frame at
    which a final phrase boundary can still appear (segments before it know their phrase).
    """

    def __init__(self, settings: PhraseSettings | None = None, *, rate_hz: float = ResampleConfig.rate_hz,
                 time_origin_s: float = 0.0, performer: str = "0", snap_to_gestures: bool = True) -> None:
        self.settings = settings or PhraseSettings()
        check_number("rate_hz", rate_hz, low=0.0, strict_low=True)
        self.rate_hz, self.time_origin_s, self.performer = float(rate_hz), float(time_origin_s), performer
        self.snap_to_gestures = snap_to_gestures
        self.reset()

    @property
    def lag(self) -> int:
        """Frames from a phrase boundary to its provisional decision."""
        return self.settings.window - 1 + self.settings.radius

    def reset(self) -> None:
        s = self.settings
        self._k = -1
        self._rows: deque[np.ndarray] = deque(maxlen=2 * s.window)
        self._nov: deque[tuple[int, float]] = deque()  # (c, novelty) of candidates still needed
        self._next_c = s.window  # the next candidate to decide
        self._last_peak: int | None = None
        self._pending: deque[tuple[int, float]] = deque()  # provisional (c, strength) awaiting their snap
        self._gestures: deque[int] = deque()  # final gesture boundaries that a pending phrase may snap to
        self._gesture_settled = -math.inf
        self._flushed = False
        self.n_final = 0

    def _time(self, f: int) -> float:
        return self.time_origin_s + f / self.rate_hz

    @property
    def settled(self) -> int:
        heads = [c for c, _ in self._pending] + [self._next_c]
        return min(heads) - self.settings.snap

    def gesture(self, frame: int) -> None:
        self._gestures.append(int(frame))

    def settle(self, frame: float) -> None:
        self._gesture_settled = max(self._gesture_settled, frame)

    def process(self, item: tuple[int, np.ndarray], /) -> list[Phrase]:
        k, row = item
        if self._flushed:
            raise InvariantError(f"phrase frame {k} after flush(): reset() starts anew")
        if k != self._k + 1:
            raise InvariantError(f"phrase frames must be consecutive: expected {self._k + 1}, got {k}")
        row = np.asarray(row, dtype=np.float64)
        if row.shape != (N_COLUMNS,):
            raise InvariantError(f"phrase rows must have {N_COLUMNS} columns, got {row.shape}")
        self._k = k
        self._rows.append(row)
        s = self.settings
        out: list[Phrase] = []
        if len(self._rows) == 2 * s.window:
            rows = np.array(self._rows)
            self._nov.append((k - s.window + 1, novelty(rows[:s.window], rows[s.window:])))
            out += self._decide(final=False)
        return out + self._resolve(k)

    def _decide(self, *, final: bool) -> list[Phrase]:
        """Decide every candidate whose `radius` frames after it are known (all of them at the stream end)."""
        s, out = self.settings, []
        while self._nov:
            i = self._next_c - self._nov[0][0]  # the deque holds consecutive candidates
            if i >= len(self._nov) or (not final and self._nov[-1][0] < self._next_c + s.radius):
                break
            c, v = self._nov[i]
            vals = [x for _, x in self._nov]
            before = vals[max(0, i - s.radius):i]
            after = vals[i + 1:i + 1 + s.radius]
            gap_ok = self._last_peak is None or c - self._last_peak >= s.min_gap
            if gap_ok and _is_peak(before, v, after, s.threshold):
                self._last_peak = c
                self._pending.append((c, v))
                out.append(Phrase(c, self._time(c), v, self._k, "provisional", self.performer))
            self._next_c += 1
            while self._nov and self._nov[0][0] < self._next_c - s.radius:
                self._nov.popleft()
        return out

    def _resolve(self, k: int, *, end: bool = False) -> list[Phrase]:
        s, out = self.settings, []
        while self._pending:
            c, v = self._pending[0]
            if self.snap_to_gestures and not end and not self._gesture_settled > c + s.snap:
                break
            self._pending.popleft()
            f = _snap(c, self._gestures, s.snap) if self.snap_to_gestures else c
            self.n_final += 1
            out.append(Phrase(f, self._time(f), v, k, "final", self.performer, self.n_final))
        horizon = (self._pending[0][0] if self._pending else self._next_c) - s.snap
        while self._gestures and self._gestures[0] < horizon:
            self._gestures.popleft()
        return out

    def flush(self) -> list[Phrase]:
        """End of stream: the candidates that wait for frames that will not come are decided with what is
        known, and every provisional phrase boundary is made final (the gesture level has flushed too)."""
        if self._flushed:
            return []
        self._flushed = True
        out = self._decide(final=True)
        self._next_c = max(self._next_c, self._k + 1)
        return out + self._resolve(self._k, end=True)


def novelty_offline(rows: np.ndarray, window: int) -> np.ndarray:
    """The novelty of every frame of `rows` `[m, N_COLUMNS]` (NaN where a window would leave the take)."""
    m, w = len(rows), window
    nov = np.full(m, np.nan)
    for c in range(w, m - w + 1):
        nov[c] = novelty(rows[c - w:c], rows[c:c + w])
    return nov


def pick_phrases_offline(rows: np.ndarray, settings: PhraseSettings | None = None, *,
                         gestures: Sequence[tuple[int, int]] = (), settled: Sequence[float] | None = None,
                         rate_hz: float = ResampleConfig.rate_hz, performer: str = "0", nov: np.ndarray | None = None) -> list[Phrase]:
    """`PhrasePicker`'s events from a whole take: `rows` `[m, N_COLUMNS]`; `gestures` the final gesture
    boundaries as (frame, model frame at which the phrase level knew it); `settled[k]` the gesture level's
    settled frame as known at frame k (None: no gesture level, nothing snaps). `nov`: the novelty of `rows`
    if known already (`novelty_offline`)."""
    s = settings or PhraseSettings()
    m, w = len(rows), s.window
    if nov is None:
        nov = novelty_offline(rows, w)
    last = m - w  # the last candidate with a novelty
    out: list[Phrase] = []
    last_peak = None
    pending: list[tuple[int, float, int]] = []
    for c in range(w, last + 1):
        hi = min(c + s.radius, last)
        decided = hi + w - 1 if c + s.radius <= last else m - 1
        before = nov[max(w, c - s.radius):c]
        after = nov[c + 1:hi + 1]
        if (last_peak is None or c - last_peak >= s.min_gap) and _is_peak(before, nov[c], after, s.threshold):
            last_peak = c
            out.append(Phrase(c, c / rate_hz, float(nov[c]), decided, "provisional", performer))
            pending.append((c, float(nov[c]), decided))
    n = 0
    prev_decided = -1
    for c, v, decided in pending:
        if settled is None:
            f, at = c, decided
        else:
            at = next((k for k in range(decided, m) if settled[k] > c + s.snap), m - 1)
            at = max(at, prev_decided)  # finals come out in order
            f = _snap(c, [g for g, known in gestures if known <= at], s.snap)
        prev_decided = at
        n += 1
        out.append(Phrase(f, f / rate_hz, v, at, "final", performer, n))
    return sorted(out, key=lambda p: (p.decided_at, p.status != "provisional", p.frame))  # the stream's order
