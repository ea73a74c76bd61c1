"""One performer's segmenter: normalised model frames in, boundary and segment events out.

It chains the stages of DESIGN.md and nothing else::

                                  ┌─ limb 1 rows ─ IncrementalScorer ─┐ (× weight 1)
    limbs' points ─ FeatureStream ─┼─ limb 2 rows ─ IncrementalScorer ─┤ (× weight 2)   one histogram pair:
                                  └─ ...                               ├─ BoundaryHistogram (all votes) ── final picker
                                                                       └─ BoundaryHistogram (end votes) ── provisional

Every limb the stream has is a `Voter`: its scorer (with the net of its kind), its votes weighted by the
limb's weight and summed into the performer's one pair of histograms. One feature stream computes every
limb's features together (each limb its own selection, `FeatureStream` with a list of selections: the same
numbers as a stream per limb, computed in one pass over all limbs). The limbs move
in lockstep (one model frame gives every limb the same new segment end), so a bin is final for all of them
at once. A limb whose points are NaN (occluded for longer than the resampler bridges) has its segments
skipped by its scorer: it stops voting, and votes again once its features are valid. A `Segment` event's
Effort is the mean of every limb's ratings of the segments inside it, but for a limb at rest
(`Voter.min_extent`), which neither votes nor rates; a limb with a `Rater` (`livelaban.segment.rater`) is
rated by its rating model, not by its vote model.

Latency, in model frames after a boundary at frame f has happened (stated, not hidden):
- its end votes are complete at f + m + feature lag (m = 5 boundary shift);
- its start votes, and so its final bin, at f + max_len + m + feature lag (105 + lag);
- a picker adds its own `lag` (less its `shift`, when it reports a boundary that many frames after its
  peak bin). `Segmenter.final_lag` and `.provisional_lag` sum these up, from the frame an event reports.

A final picker with `look_ahead` (`CausalPicker`) is also given, every frame, bounds on the bins after the
final ones: each bin's votes so far and at most the votes still to come (`IncrementalScorer.votes_to_come`,
a vote weighing at most `MAX_VOTE`, a start vote `start_weight` of that). It decides a peak as soon as
the bins after it cannot rise to it any more: at the peak bin's own finality when its fall is clear, so its
`lag` does not add (`final_lag` counts 0 for it). The boundaries are those of the final histogram either way.

A provisional boundary is confirmed when a final one is decided within `match_tol` frames of it, and is
retracted once the final picker has settled every frame up to more than `match_tol` past it without one
(`picker.settled`: no boundary before that frame can come any more), so a retracted boundary is never
confirmed later.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from livelaban.config import (  # the one source of the defaults
    ResampleConfig,
    ScorerConfig,
)
from livelaban.errors import ConfigError, InvariantError
from livelaban.output.events import Boundary, Event, Segment
from livelaban.params import check_int, check_number
from livelaban.segment.histogram import BoundaryHistogram
from livelaban.segment.rater import Rater
from livelaban.segment.scorer import MAX_VOTE, IncrementalScorer, ScoredFrame, score_together
from livelaban.stage import Picker, Stage


def distal_extent(distal: np.ndarray) -> float:
    """How far a limb's distal point (wrist, ankle) moves over frames `distal` [n, 3] (model frames, limb
    lengths): the diagonal of its bounding box over the frames where it is present (NaN rows left out), 0.0
    with none. A limb whose extent is under `Voter.min_extent` is at rest (decision 31)."""
    window = distal[~np.isnan(distal).any(axis=1)]
    return float(np.linalg.norm(window.max(axis=0) - window.min(axis=0))) if len(window) else 0.0


def at_rest(extent: float, min_extent: float) -> bool:
    """The rest rule: with `min_extent` > 0, a limb whose distal point's extent is under it neither votes nor
    rates (`Voter.min_extent`)."""
    return min_extent > 0.0 and not extent >= min_extent


def _model_groups(voters: Sequence[Voter]) -> list[list[tuple[int, bool]]]:
    """The voters' scorers by the model they run, in order of first use: lists of (limb, rater or not)."""
    groups: dict[int, list[tuple[int, bool]]] = {}
    for i, v in enumerate(voters):
        groups.setdefault(id(v.scorer.model), []).append((i, False))
        if v.rater is not None:
            groups.setdefault(id(v.rater.scorer.model), []).append((i, True))
    return list(groups.values())


@dataclass(frozen=True, eq=False)
class Voter:
    """One limb's scorer of the rows the segmenter's feature stream gives it; its votes weigh `weight` times
    their own weight.

    `min_extent` (limb lengths, the normalised unit): the segments ending at e vote only if the limb's distal
    point (wrist, ankle) spans at least this much (the diagonal of its bounding box) over the frames they can
    read, [e - max_len - m, e + m] (3.5 s): a limb at rest has no gesture to cut, however confidently its nets
    rate its stillness, while a rest between a moving limb's strokes still votes as in the paper. 0: every
    properly classified segment votes (the paper, which watched one moving arm).

    `rater`: a second model that rates the limb's segments for their Effort (`livelaban.segment.rater`); the
    limb's rows then hold both models' columns, and the limb's Effort is the rater's. None: the vote model
    rates (the paper).
    """

    name: str
    scorer: IncrementalScorer
    weight: float = 1.0
    min_extent: float = 0.0
    rater: Rater | None = None


class Segmenter:
    """Bouchard & Badler's segmentation, one frame at a time.

    `recent_bins()` gives the newest `RECENT_BINS` final histogram bins (for a monitor's live view).

    Args:
        voters: one `Voter` per limb, in the order of the rows of the points `process` takes. Every voter's
            scorer must share `max_len` and `max_shift`.
        features: the feature stream of the voters' limbs, `Stage[points [L, 5, 3], (end, [rows of each
            limb])]` (`FeatureStream(select=[selection of each limb])`), for the scorers' feature lengths
            (`scorer.feature_min_len .. scorer.feature_max_len`).
        scorer: instead of `voters`, one limb: its `IncrementalScorer`, and `features` its feature stream
            (`Stage[points [5, 3], (end, rows)]`, `FeatureStream(select=selection)`).
        picker, provisional_picker: peak pickers (`livelaban.stage.Picker`); the second runs on the
            end-vote histogram and may be None.
        rate_hz: the model rate, to give events their time; `time_origin_s` is the time of model frame 0.
        match_tol: frames between a provisional and the final boundary that confirms it.
        performer: carried by every event.
        start_weight: what a segment's start vote weighs, its end vote weighing 1 (the paper: 1). The
            end-vote histogram of the provisional picker is not affected.
        effort_horizon: frames of ratings kept to report a segment's mean Effort.
        keep_trace: keep every final histogram bin in `trace` (for plots and offline checks; it grows
            with the session, so live runs leave it off).
    """

    def __init__(self, *, voters: Sequence[Voter] | None = None, features: Stage | None = None,
                 scorer: IncrementalScorer | None = None,
                 picker: Picker, provisional_picker: Picker | None = None,
                 rate_hz: float = ResampleConfig.rate_hz, time_origin_s: float = 0.0, match_tol: int = 10,
                 performer: str = "0", effort_horizon: int = 2048, keep_trace: bool = False,
                 start_weight: float = ScorerConfig.start_weight) -> None:
        check_number("rate_hz", rate_hz, low=0.0, strict_low=True)
        self.start_weight = check_number("start_weight", start_weight, low=0.0)
        check_int("match_tol", match_tol, low=0)
        if features is None or (voters is None and scorer is None):
            raise ConfigError("Segmenter needs a feature stream, and voters or a scorer")
        self._one = voters is None  # one limb: its stream gives (end, rows), not (end, [rows])
        if voters is None:
            assert scorer is not None  # checked above
            voters = [Voter("limb", scorer)]
        self.voters = tuple(voters)
        self.features = features
        self._check_voters()
        self._groups = _model_groups(self.voters)
        self._total_weight = sum(v.weight for v in self.voters)
        # the most a rated end lags the frame's newest end (the entries of `_ratings` are in order of the latter)
        self._shift_slack = max(max(v.scorer.max_shift, v.rater.scorer.max_shift if v.rater else 0) for v in self.voters)
        scorer = self.voters[0].scorer
        self.picker, self.provisional_picker = picker, provisional_picker
        self.rate_hz, self.time_origin_s = float(rate_hz), float(time_origin_s)
        self.match_tol, self.performer, self.effort_horizon = match_tol, performer, effort_horizon
        self.keep_trace = keep_trace
        m = scorer.max_shift
        self.final_bin_lag = scorer.max_len + m  # feature-end frames until a bin is final
        self.end_bin_lag = m
        cap = max(512, 2 * (self.final_bin_lag + 1))
        self._hist_capacity = cap
        feature_lag = int(getattr(features, "lag", 0))
        self._ahead = int(getattr(picker, "ahead", 0)) if callable(getattr(picker, "look_ahead", None)) else 0
        # a picker that reports a boundary `shift` frames after its peak bin decides it `shift` frames sooner
        # after the frame it reports
        self.final_lag = (feature_lag + self.final_bin_lag + (0 if self._ahead else int(picker.lag))
                          - int(getattr(picker, "shift", 0)))
        self.provisional_lag = (
            feature_lag + self.end_bin_lag + int(provisional_picker.lag) - int(getattr(provisional_picker, "shift", 0))
            if provisional_picker else None
        )
        self.reset()

    def _check_voters(self) -> None:
        if not self.voters:
            raise ConfigError("Segmenter needs at least one voter")
        first = self.voters[0]
        for v in self.voters:
            check_number(f"weight of {v.name}", v.weight, low=0.0)
            same = (v.scorer.max_len == first.scorer.max_len and v.scorer.max_shift == first.scorer.max_shift
                    and v.scorer.n_lengths == first.scorer.n_lengths)
            if not same:
                raise ConfigError(f"limb {v.name}: its scorer's lengths or boundary shifts differ from "
                                  f"{first.name}'s: the limbs must vote on the same frames")

    @property
    def scorer(self) -> IncrementalScorer:
        """The first limb's scorer."""
        return self.voters[0].scorer

    def reset(self) -> None:
        self.features.reset()
        for v in self.voters:
            v.scorer.reset()
            if v.rater is not None:
                v.rater.reset()
        for stage in (self.picker, self.provisional_picker):
            if stage is not None:
                stage.reset()
        self.histogram = BoundaryHistogram(capacity=self._hist_capacity, final_lag=self.final_bin_lag)
        self.end_histogram = BoundaryHistogram(capacity=self._hist_capacity, final_lag=self.end_bin_lag)
        self._frame = -1
        # every limb's distal point of the newest frames, by frame % capacity, for `Voter.min_extent`
        self._distal = np.full((len(self.voters), self._hist_capacity, 3), np.nan)
        self._flushed = False  # flush() ends the stream: every bin is final after it
        self._rest: dict = {}  # (limb, end, shift) -> at rest, for the frame being rated (`_resting`)
        self._last_end: int | None = None  # newest feature end frame seen
        self._pending: dict[int, Boundary] = {}  # provisional boundaries awaiting a final decision
        self._last_final: int | None = None
        self._ratings: deque = deque()  # (end, starts, effort [n, 4]) of rated segments, for Segment events
        self.trace: list[float] = []  # final histogram bins 0, 1, ... when keep_trace
        self._recent: deque = deque(maxlen=self.RECENT_BINS)  # the newest final bins, for `recent_bins`
        self._recent_next = 0  # one past the newest final bin

    RECENT_BINS = 1024
    """Final bins kept for `recent_bins`: 34 s at 30 Hz, a monitor's 20 s and its thresholds' windows."""

    def recent_bins(self) -> tuple[int, np.ndarray]:
        """The newest final histogram bins kept (at most `RECENT_BINS`): (model frame of the first, a copy)."""
        values = np.fromiter(self._recent, np.float64, len(self._recent))
        return self._recent_next - values.size, values

    def _time(self, frame: int) -> float:
        return self.time_origin_s + frame / self.rate_hz

    @property
    def lag(self) -> int:
        """Model frames between a boundary and its final decision at the earliest (`final_lag`)."""
        return self.final_lag

    def process(self, item: tuple[int, np.ndarray], /) -> list[Event]:
        """Take normalised model frame ``(k, points[L, 5, 3])``, a row per voter (``[5, 3]`` for one), NaN if
        invalid; return the events it decided."""
        frame, points = item
        if points.ndim == 2:
            points = points[None]
        if points.shape[0] != len(self.voters):
            raise InvariantError(f"model frame {frame}: points for {points.shape[0]} limbs, {len(self.voters)} voters")
        if self._flushed:
            raise InvariantError(f"model frame {frame} after flush(): the stream has ended (reset() starts anew)")
        if frame != self._frame + 1:
            raise InvariantError(f"model frames must be consecutive: expected {self._frame + 1}, got {frame}")
        self._frame = frame
        self._distal[:, frame % self._distal.shape[1]] = points[:, 0]
        events: list[Event] = []
        for end, rows in self.features.process(points[0] if self._one else points):
            events += self._rated(frame, end, [rows] if self._one else rows)
        return events

    def _rated(self, frame: int, end: int, rows: list[np.ndarray]) -> list[Event]:
        self._last_end = end
        self._rest.clear()
        scored = self._score(end, rows)
        votes = []
        for i, voter in enumerate(self.voters):
            votes.append(self._vote(i, voter, scored[i, False], rates=voter.rater is None))
            if voter.rater is not None:
                rated = scored[i, True]
                if len(rated.starts) and not self._resting(i, voter, rated.end, voter.rater.scorer.max_shift):
                    self._keep(rated)
        cast = [v for v in votes if v is not None]
        if cast:  # every limb's votes at once: each voting segment's start (times start_weight) and its end
            at, weights = (np.concatenate(a) for a in zip(*cast))
            self.histogram.add_many(np.concatenate((at, np.full(weights.size, end - self.scorer.max_shift))),
                                    np.concatenate((weights * self.start_weight, weights)))
            if self.provisional_picker is not None:
                self.end_histogram.add_many(np.full(weights.size, end - self.scorer.max_shift), weights)
        events: list[Event] = []
        if self.provisional_picker is not None:
            events += self._provisional(*self.end_histogram.advance(end), frame)
        events += self._finals(*self.histogram.advance(end), frame)
        return events

    def _score(self, end: int, rows: list[np.ndarray]) -> dict[tuple[int, bool], ScoredFrame]:
        """Every limb's vote scorer and rater on its rows, those of one model together (`score_together`):
        (limb, rater) → what it scored."""
        out: dict[tuple[int, bool], ScoredFrame] = {}
        for group in self._groups:
            scorers, parts = [], []
            for i, rater in group:
                voter = self.voters[i]
                if rater:
                    assert voter.rater is not None  # grouped so
                    scorers.append(voter.rater.scorer)
                    parts.append(voter.rater.rows(rows[i]))
                else:
                    scorers.append(voter.scorer)
                    parts.append(rows[i] if voter.rater is None else voter.rater.vote_rows(rows[i]))
            out.update(zip(group, score_together(scorers, end, parts)))
        return out

    def _resting(self, i: int, voter: Voter, end: int, m: int) -> bool:
        """Whether limb i was at rest (`Voter.min_extent`) over the frames that the segments ending at `end`
        can read with boundary shifts of ±m: [end - max_len - m, end + m] (all in by now)."""
        if voter.min_extent <= 0.0:
            return False
        key = (i, end, m)  # a rated limb asks twice for the same frames when its two models' shifts are equal
        if key not in self._rest:
            cap = self._distal.shape[1]
            frames = np.arange(max(end - self.scorer.max_len - m, 0), end + m + 1) % cap
            self._rest[key] = at_rest(distal_extent(self._distal[i, frames]), voter.min_extent)
        return self._rest[key]

    def _vote(self, i: int, voter: Voter, scored: ScoredFrame, *,
              rates: bool = True) -> tuple[np.ndarray, np.ndarray] | None:
        """One limb's votes: the starts of its voting segments and their weights (times the limb's weight),
        None when none votes; and its ratings kept (`rates`)."""
        if len(scored.starts) and self._resting(i, voter, scored.end, voter.scorer.max_shift):
            return None  # the limb was at rest over every frame these segments can read: no vote, no Effort
        if rates and len(scored.starts):
            self._keep(scored)
        voted = scored.weights > 0
        if not voted.any():
            return None
        weights = scored.weights[voted]
        return scored.starts[voted], weights * voter.weight if voter.weight != 1.0 else weights

    def _keep(self, scored: ScoredFrame) -> None:
        """Keep rated segments' (condensing − indulging) for the `Segment` events."""
        diff = scored.ratings[:, :, 2] - scored.ratings[:, :, 0]
        self._ratings.append((scored.end, scored.starts, diff))
        while self._ratings and self._ratings[0][0] < scored.end - self.effort_horizon:
            self._ratings.popleft()

    def flush(self) -> list:
        """End of stream: every bin held is final now; what the pickers still hold comes out, and the
        provisional boundaries nothing confirmed are retracted."""
        events: list = []
        if self._flushed:
            return events  # drained already
        self._flushed = True
        if self._last_end is not None:  # no segment will be rated any more
            if self.provisional_picker is not None:
                events += self._provisional(*self.end_histogram.flush(), self._frame)
            events += self._finals(*self.histogram.flush(), self._frame)
        if self.provisional_picker is not None:
            events += self._provisional_peaks(self.provisional_picker.flush(), self._frame)
        for f, h in self.picker.flush():
            events += self._final(f, h, self._frame)
        events += self._retract(None, self._frame)
        return events

    def _provisional(self, first: int, values: np.ndarray, decided_at: int) -> list:
        picker = self.provisional_picker
        assert picker is not None  # called only with a provisional picker
        peaks = [p for i, v in enumerate(values) for p in picker.process(first + i, float(v))]
        return self._provisional_peaks(peaks, decided_at)

    def _provisional_peaks(self, peaks: list, decided_at: int) -> list:
        out = []
        for f, h in peaks:
            b = Boundary(f, self._time(f), float(h), decided_at, "provisional", self.performer)
            self._pending[f] = b
            out.append(b)
        return out

    def _finals(self, first: int, values: np.ndarray, decided_at: int) -> list:
        if self.keep_trace:
            self.trace.extend(values.tolist())
        self._recent.extend(values.tolist())
        self._recent_next = first + values.size
        events: list = []
        for i, v in enumerate(values):
            for f, h in self.picker.process(first + i, float(v)):
                events += self._final(f, h, decided_at)
        looked = self._ahead > 0 and not self._flushed
        if looked:
            for f, h in self._look_ahead():
                events += self._final(f, h, decided_at)
        if values.size or looked:
            events += self._retract(self.picker.settled, decided_at)
        return events

    def _look_ahead(self) -> list:
        """Give the final picker the open bins after the final ones, as they stand, with their bounds."""
        first = self.histogram.n_final
        low = self.histogram.values(first, first + self._ahead)
        # the limbs rate in lockstep, so the segments still to come are the same for each: one count, every weight
        to_come = [self.scorer.votes_to_come(q) for q in range(first, first + self._ahead)]
        w = self._total_weight
        high = low + MAX_VOTE * np.array([w * (self.start_weight * s + e) for s, e in to_come])
        return self.picker.look_ahead(first, low.tolist(), high.tolist())  # type: ignore[attr-defined]

    def _final(self, f: int, h: float, decided_at: int) -> list:
        near = [p for p in self._pending if abs(p - f) <= self.match_tol]
        if near:
            del self._pending[min(near, key=lambda p: (abs(p - f), p))]
        events: list = [Boundary(f, self._time(f), float(h), decided_at, "final", self.performer)]
        if self._last_final is not None:
            events.append(self._segment(self._last_final, f, decided_at))
        self._last_final = f
        return events

    def _retract(self, horizon: int | None, decided_at: int) -> list:
        """Retract provisional boundaries that no final boundary can confirm any more."""
        gone = [p for p in self._pending if horizon is None or p + self.match_tol < horizon]
        out = []
        for p in sorted(gone):
            b = self._pending.pop(p)
            out.append(Boundary(p, b.t_s, b.strength, decided_at, "retracted", self.performer))
        return out

    def _segment(self, start: int, end: int, decided_at: int) -> Segment:
        inside = []  # the rated segments [s, e] with start <= s, e <= end
        for e, starts, diff in reversed(self._ratings):
            if e < start - self._shift_slack:  # so were all before it: kept in order of e, less each model's shift
                break
            if e < start:
                continue
            if e <= end:
                keep = starts >= start
                if keep.any():
                    inside.append(diff[keep])
        rows = np.concatenate(inside) if inside else np.empty((0, 4), np.float32)
        mean = rows.mean(axis=0, dtype=np.float64) if len(rows) else np.full(4, np.nan)
        space, time_, weight, flow = (float(x) for x in mean)
        effort = (space, time_, weight, flow)
        return Segment(start, end, self._time(start), self._time(end), effort, decided_at, self.performer)
