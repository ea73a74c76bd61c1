"""The incremental scorer: every new frame adds the candidate segments that end there and rates those whose
boundary variants have just become complete; properly classified segments vote at their start and end.

Timeline at the model rate, for one new feature frame t (the newest segment end the feature stream has
completed; `FeatureStream.lag` frames behind the newest input)::

    ends held:      t-2m ........ e0 = t-m ........ t        (m = max boundary shift, 5 → 11 ends)
    segment rated:  [s, e0] for e0 - max_len <= s <= e0 - min_len      (81 segments)
    variant k:      [s + ds_k, e0 + de_k]  read from the feature rows of end e0 + de_k, length L + de_k - ds_k

Nothing already rated is rated again: each segment is rated exactly once, when its last variant is in.
With a model that has `prepare` and `rate_prepared` (`livelaban.effort.model.EffortModel`), each new feature row
is prepared once as it enters the cache (for the shipped model: every variant net's first layer on it) and
the rest of the nets runs on gathered prepared rows; any other model gets the gathered feature rows
through `rate`.
A segment with any invalid variant (NaN features: occlusion, a flagged gap, the stream's first frames) is not
rated and is counted in `n_skipped`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from livelaban.config import ScorerConfig as _SC  # the one source of the defaults
from livelaban.errors import ConfigError, InvariantError

VOTES = ("hard", "soft")
MAX_VOTE = 1.0  # the most one vote weighs (before the start-vote weight): a hard vote, or a certain soft one


@dataclass(frozen=True)
class ScoredFrame:
    """What one feature frame produced.

    `end` is the segment end e0 that was rated; `starts` the starts s of the rated segments (ascending);
    `ratings` their mean variant ratings `[n, 4, 3]`; `weights` their vote weights `[n]` (0: no vote); `votes`
    the (frame, weight) votes they cast: at each voting segment's start, then at `end` for each.
    """

    end: int
    starts: np.ndarray
    ratings: np.ndarray
    weights: np.ndarray
    n_skipped: int

    @property
    def votes(self) -> list[tuple[int, float]]:
        w = self.weights
        voted = w > 0
        return ([(int(s), float(x)) for s, x in zip(self.starts[voted], w[voted])]
                + [(self.end, float(x)) for x in w[voted]])


def classify(ratings: np.ndarray, *, vote: str, confidence: float) -> np.ndarray:
    """Vote weight per segment from mean ratings `[n, 4, 3]`.

    A segment is properly classified when, for every factor, its winning class's mean rating is at least
    `confidence`. Hard votes weigh 1 for those and 0 otherwise; soft votes weigh every segment by its least
    confident factor's winning rating (no threshold).
    """
    least = ratings.max(axis=2).min(axis=1)
    if vote == "hard":
        return (least >= confidence).astype(np.float64)
    return np.minimum(least.astype(np.float64), MAX_VOTE)  # a mean of probabilities: 1 but for rounding


class IncrementalScorer:
    """Rates candidate segments as their boundary variants complete; the exhaustive search, one frame at a time.

    Args:
        model: an object with `rate(X [B, N, F] float32) -> [B, 4, 3]` (summed over the N variants) and
            `shifts` `[N, 2]` (ds, de); optionally `prepare(rows [M, F], out=None)` -> `[M, K]`, or
            `[M, N, K]` when `model.per_variant` (variant k reads slice k; with `out` it writes there), with
            `rate_prepared(G [B, N, K]) -> [B, 4, 3]`, used instead of `rate` when both are there.
        min_len, max_len: candidate segment lengths e - s in frames (paper: 20..100 at 30 Hz).
        vote: "hard" or "soft" (see `classify`).
        confidence: the threshold of hard votes.

    `process(end, rows)` takes the feature stream's output: the end frame and the features of the segments
    [end - L, end] for L = min_len - 2m .. max_len + 2m (one row each). Ends must be consecutive.

    Examples:
        >>> import numpy as np
        >>> class Mean:                      # a model rating every segment "neutral" with certainty
        ...     shifts = np.array([(ds, de) for ds in (-1, 0, 1) for de in (-1, 0, 1)])
        ...     def rate(self, X):
        ...         out = np.zeros((len(X), 4, 3), np.float32); out[:, :, 1] = len(self.shifts); return out
        >>> sc = IncrementalScorer(model=Mean(), min_len=3, max_len=4)
        >>> rows = np.zeros((sc.n_lengths, 1), np.float32)
        >>> [len(sc.score(t, rows).votes) for t in range(8)]
        [0, 0, 0, 0, 0, 2, 4, 4]
    """

    def __init__(self, *, model, min_len: int = _SC.min_len, max_len: int = _SC.max_len, vote: str = _SC.vote,
                 confidence: float = _SC.confidence) -> None:
        shifts = np.asarray(model.shifts, dtype=np.int64)
        if shifts.ndim != 2 or shifts.shape[1] != 2 or len(shifts) == 0:
            raise ConfigError(f"model.shifts must be [N, 2], got shape {shifts.shape}")
        m = int(np.abs(shifts).max())
        if not 1 <= min_len <= max_len:
            raise ConfigError(f"need 1 <= min_len <= max_len, got {min_len!r}, {max_len!r}")
        if min_len - 2 * m < 1:
            raise ConfigError(f"min_len {min_len} too short for boundary shifts of ±{m} frames")
        if vote not in VOTES:
            raise ConfigError(f"vote must be one of {VOTES}, got {vote!r}")
        if not 0.0 <= confidence <= 1.0:
            raise ConfigError(f"confidence must be in [0, 1], got {confidence!r}")
        self.model, self.shifts, self.max_shift = model, shifts, m
        self.prepares = _prepares(model)
        self.per_variant = self.prepares and bool(getattr(model, "per_variant", False))
        self.min_len, self.max_len, self.vote, self.confidence = min_len, max_len, vote, confidence
        self.feature_min_len = min_len - 2 * m  # the rows the feature stream must provide
        self.feature_max_len = max_len + 2 * m
        self.n_lengths = self.feature_max_len - self.feature_min_len + 1
        self.n_ends = 2 * m + 1
        self.n_segments = max_len - min_len + 1
        self.lag = m  # frames between the newest feature end and the end it rates
        # Gather tables, one per residue of e0 modulo n_ends: flat row of [slot, length] for (segment, variant).
        lengths = np.arange(max_len, min_len - 1, -1)  # starts ascending: s = e0 - L
        ds, de = shifts[:, 0], shifts[:, 1]
        row = lengths[:, None] + de[None, :] - ds[None, :] - self.feature_min_len
        self._gather_at = np.empty((self.n_ends, self.n_segments, len(shifts)), dtype=np.int64)
        for r in range(self.n_ends):
            slot = (r + de) % self.n_ends
            self._gather_at[r] = slot[None, :] * self.n_lengths + row
        self._rows = self._gather_at.copy()  # the feature row each (segment, variant) reads: its validity
        if self.per_variant:  # rows of the cache hold N slices: variant k of a segment reads slice k
            self._gather_at = self._gather_at * len(shifts) + np.arange(len(shifts))
        self._offsets = -lengths  # s - e0 for the segments in order
        self.reset()

    def reset(self) -> None:
        self._cache: np.ndarray | None = None  # allocated on the first frame
        self._flat: np.ndarray | None = None
        self._joint: dict[tuple[int, ...], np.ndarray] = {}  # score_together's prepared rows of several scorers
        self._valid = np.zeros(self.n_ends * self.n_lengths, dtype=bool)
        self._next_end: int | None = None
        self._held = 0
        self.n_rated = 0
        self.n_skipped = 0

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_flat"] = None  # a view of _cache: pickled, it would come back as a stale copy
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self._cache is not None:
            self._flat = self._cache.reshape(-1, self._cache.shape[-1])

    def votes_to_come(self, frame: int) -> tuple[int, int]:
        """How many segments may still vote at bin `frame` after the ends scored so far: (start votes, end
        votes). Segments [frame, frame + L] not yet rated vote there at their start, [frame − L, frame] at
        their end; each vote weighs at most `MAX_VOTE`. A bound: segments that will be skipped (NaN
        features) or not properly classified never vote."""
        rated = (self._next_end - 1 - self.max_shift) if self._next_end is not None else -1  # newest e0 rated
        starts = self.max_len - max(rated - int(frame), self.min_len - 1)
        ends = self.n_segments if frame > rated else 0
        return min(max(starts, 0), self.n_segments), ends

    def process(self, item: tuple[int, np.ndarray], /) -> list[ScoredFrame]:
        """The stage: `[self.score(end, rows)]` for the feature stream's ``(end, rows)``."""
        return [self.score(*item)]

    def flush(self) -> list[ScoredFrame]:
        """The last `lag` ends need the feature rows of ends after them (the boundary shifts): never rated."""
        return []

    def score(self, end: int, rows: np.ndarray) -> ScoredFrame:
        """Store the features of the segments ending at `end`; rate the segments ending at `end - lag`."""
        return score_together([self], end, [rows])[0]

    def _store(self, end: int, rows: np.ndarray) -> tuple[np.ndarray, bool]:
        """Check one frame's rows and keep them; (rows as float32, whether the model must prepare them into
        their cache slot, which `score_together` then does)."""
        if rows.ndim != 2 or rows.shape[0] != self.n_lengths:
            raise InvariantError(f"rows must be [{self.n_lengths}, F], got shape {rows.shape}")
        if self._next_end is not None and end != self._next_end:
            raise InvariantError(f"feature ends must be consecutive: expected {self._next_end}, got {end}")
        rows = np.asarray(rows, dtype=np.float32)
        slot = end % self.n_ends
        valid = np.isfinite(rows).all(axis=1)
        pending = False
        if self._cache is None:  # [n_ends, n_lengths (, N), K]: one slot of prepared rows per end
            first = self.model.prepare(rows) if self.prepares else rows
            self._cache = np.full((self.n_ends, *first.shape), np.nan, dtype=np.float32)
            self._flat = self._cache.reshape(-1, first.shape[-1])  # per variant: row r's slice k at r * N + k
            self._cache[slot] = first
        elif not valid.any():  # an occluded end: no segment reads its rows (each must be valid), so no model call
            self._cache[slot] = np.nan
        elif self.prepares:
            pending = True
        else:
            self._cache[slot] = rows
        self._valid[slot * self.n_lengths : (slot + 1) * self.n_lengths] = valid
        self._next_end = end + 1
        self._held = min(self._held + 1, self.n_ends)
        return rows, pending

    def _slot(self, end: int) -> np.ndarray:
        """The cache slot of the prepared rows of `end` (the cache exists once a frame was stored)."""
        assert self._cache is not None
        return self._cache[end % self.n_ends]

    def _gather(self, end: int) -> tuple[np.ndarray | None, np.ndarray, int]:
        """The cached rows of the segments ending at `end - lag` that can be rated (None if none is yet),
        which those are among the `n_segments`, and how many were skipped."""
        e0 = end - self.max_shift
        if self._held < self.n_ends:
            return None, np.zeros(self.n_segments, dtype=bool), 0
        idx = self._gather_at[e0 % self.n_ends]
        ok = self._valid[self._rows[e0 % self.n_ends]].all(axis=1) & (e0 + self._offsets - self.max_shift >= 0)
        n_skip = int(self.n_segments - ok.sum())
        self.n_skipped += n_skip
        if not ok.any():
            return None, ok, n_skip
        assert self._flat is not None  # allocated with the cache on the first frame
        return np.take(self._flat, idx[ok], axis=0), ok, n_skip  # [B, N, K] prepared rows (or [B, N, F] rows)

    def _scored(self, end: int, rated: np.ndarray | None, ok: np.ndarray, n_skip: int) -> ScoredFrame:
        """The ScoredFrame of the segments ending at `end - lag`, from the model's summed ratings of the `ok` ones."""
        e0 = end - self.max_shift
        if rated is None:
            return ScoredFrame(e0, np.empty(0, dtype=np.int64), np.empty((0, 4, 3), np.float32), np.empty(0), n_skip)
        ratings = np.asarray(rated, dtype=np.float32) / np.float32(len(self.shifts))
        starts = (e0 + self._offsets[ok]).astype(np.int64)
        weights = classify(ratings, vote=self.vote, confidence=self.confidence)
        self.n_rated += len(starts)
        return ScoredFrame(e0, starts, ratings, weights, n_skip)


def score_together(scorers: Sequence[IncrementalScorer], end: int, rows: Sequence[np.ndarray]) -> list[ScoredFrame]:
    """`[sc.score(end, r) for sc, r in zip(scorers, rows)]` for scorers of one model (the limbs that share
    it), with one model call for every scorer's new rows (`prepare`) and one for every scorer's segments
    (`rate_prepared`, or `rate`) instead of one each: the same numbers (`tests/test_scorer.py`), a fraction
    of the calls' overhead."""
    if not scorers:
        return []
    model = scorers[0].model
    if any(sc.model is not model for sc in scorers):
        raise InvariantError("score_together: the scorers must share one model")
    stored = [sc._store(end, r) for sc, r in zip(scorers, rows)]
    pending = [(sc, r) for sc, (r, wait) in zip(scorers, stored) if wait]
    if len(pending) == 1:
        sc, r = pending[0]
        model.prepare(r, out=sc._slot(end))  # written in place
    elif pending:
        first = scorers[0]
        slot = pending[0][0]._slot(end)
        n = len(slot)
        shape = (len(pending) * n, *slot.shape[1:])
        out = first._joint.get(shape)
        if out is None:
            out = first._joint[shape] = np.empty(shape, dtype=np.float32)
        model.prepare(np.concatenate([r for _, r in pending]), out=out)
        for j, (sc, _) in enumerate(pending):
            sc._slot(end)[...] = out[j * n : (j + 1) * n]
    gathered = [sc._gather(end) for sc in scorers]
    xs = [x for x, _, _ in gathered if x is not None]
    rated = None
    if xs:
        rated = _rate(model, xs[0] if len(xs) == 1 else np.concatenate(xs), scorers[0].prepares)
    out_frames, at = [], 0
    for sc, (x, ok, n_skip) in zip(scorers, gathered):
        part = None
        if x is not None:
            assert rated is not None
            part, at = rated[at : at + len(x)], at + len(x)
        out_frames.append(sc._scored(end, part, ok, n_skip))
    return out_frames


def _rate(model, x: np.ndarray, prepares: bool) -> np.ndarray:
    """The model's summed ratings of the gathered rows `x` [B, N, K] of B segments. One segment is rated beside
    a copy of itself: onnxruntime's kernel for a single row rounds otherwise than the one for several, and a
    segment's rating must not depend on how many others are rated with it (`score_together`)."""
    if len(x) == 1:
        return _rate(model, np.concatenate((x, x)), prepares)[:1]
    return model.rate_prepared(x) if prepares else model.rate(x)


def _prepares(model) -> bool:
    return callable(getattr(model, "prepare", None)) and callable(getattr(model, "rate_prepared", None))


def score_offline(rows_by_end: np.ndarray, model, *, min_len: int = _SC.min_len, max_len: int = _SC.max_len,
                  vote: str = _SC.vote, confidence: float = _SC.confidence, first_end: int = 0):
    """The paper's exhaustive search over every candidate segment of a whole recording.

    `rows_by_end[j]` holds the features of the segments ending at frame `first_end + j`, one row per length
    L = min_len - 2m .. max_len + 2m, as the feature stream gives them. Returns `(votes, ratings)`: every
    (frame, weight) vote, and a dict (s, e) → mean ratings `[4, 3]` of every rated segment. A model with
    `prepare` and `rate_prepared` rates prepared rows (each end's rows prepared as one block).
    """
    shifts = np.asarray(model.shifts, dtype=np.int64)
    m = int(np.abs(shifts).max())
    lo = min_len - 2 * m
    n_end = rows_by_end.shape[0]
    prepares = _prepares(model)
    per_variant = prepares and bool(getattr(model, "per_variant", False))
    valid = np.isfinite(rows_by_end).all(axis=2)  # [n_end, n_len]
    prepared: dict[int, np.ndarray] = {}  # end j -> its rows prepared ([n_len, K] or [n_len, N, K]), j ± m held
    votes: list[tuple[int, float]] = []
    ratings: dict[tuple[int, int], np.ndarray] = {}
    for j in range(m, n_end - m):
        for jj in range(j - m, j + m + 1):
            if jj not in prepared:
                r = np.asarray(rows_by_end[jj], np.float32)
                prepared[jj] = model.prepare(r) if prepares else r
        prepared.pop(j - m - 1, None)
        e = first_end + j
        segs, feats = [], []
        for L in range(max_len, min_len - 1, -1):
            s = e - L
            if s - m < 0:
                continue
            at = [(j + de, (e + de) - (s + ds) - lo) for ds, de in shifts]
            if per_variant:
                X = np.stack([prepared[a][b][k] for k, (a, b) in enumerate(at)])
            else:
                X = np.stack([prepared[a][b] for a, b in at])
            if all(valid[a, b] for a, b in at):
                segs.append(s)
                feats.append(X)
        if not segs:
            continue
        r = np.asarray(_rate(model, np.stack(feats).astype(np.float32), prepares), np.float32) / np.float32(len(shifts))
        w = classify(r, vote=vote, confidence=confidence)
        for s, ws, rs in zip(segs, w, r):
            ratings[(s, e)] = rs
        votes += [(s, float(x)) for s, x in zip(segs, w) if x > 0]
        votes += [(e, float(x)) for x in w if x > 0]
    return votes, ratings
